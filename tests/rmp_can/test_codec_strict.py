"""Round trips (hypothesis over whole value ranges) and the codec's strictness."""

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rmp_can import codec, ids
from rmp_can.errors import (
    CodecError,
    CommandRangeError,
    FrameLengthError,
    RMPError,
    UnknownMessageError,
)
from rmp_can.messages import LAYOUT_BY_ID, Command, WheelSpeeds
from rmp_can.units import PROFILES, get_profile

payload = st.binary(min_size=8, max_size=8)
profiles = st.sampled_from(sorted(PROFILES))
FREE_IDS = [i for i in LAYOUT_BY_ID if i not in (ids.POWER, ids.COMMAND)]


@given(st.sampled_from(FREE_IDS), payload, profiles)
def test_encode_decode_is_identity_on_the_wire(can_id, data, model):
    p = get_profile(model)
    assert codec.encode(codec.decode(can_id, data, p), p) == data


@given(st.integers(0, 3), st.integers(0, 2), st.integers(0, 0xFFFF), st.integers(0, 0xFFFF), profiles)
def test_power_round_trip(mode, gain, ui, base, model):
    p = get_profile(model)
    data = struct.pack(">HHHH", mode, gain, ui, base)
    assert codec.encode(codec.decode(ids.POWER, data, p), p) == data


@given(st.integers(4, 0xFFFF))
def test_power_unknown_mode_is_an_error_not_a_guess(mode):
    with pytest.raises(CodecError, match="unknown operational mode"):
        codec.decode(ids.POWER, struct.pack(">HHHH", mode, 0, 0, 0))


@given(st.integers(-1176, 1176), st.integers(-1024, 1024),
       st.sampled_from([(0, 0), (10, 16), (11, 8), (12, 0), (13, 2), (14, 256), (15, 1),
                        (16, 2), (50, 0x0F)]))
def test_command_round_trip(v, t, cfg):
    cmd = Command(v, t, *cfg)
    data = codec.encode(cmd)
    assert codec.decode(ids.COMMAND, data) == cmd
    assert data[:2] == struct.pack(">h", v)


@given(st.floats(-3.5, 3.5), st.floats(-2.29, 2.29))
def test_velocity_builder_quantises_within_half_a_count(v, w):
    p = get_profile("rmp200")
    cmd = codec.make_velocity_command(v, w, p)
    assert abs(codec.command_linear_mps(cmd, p) - v) <= 0.5 / 332 + 1e-12
    assert abs(codec.command_yaw_rate_radps(cmd, p) - w) <= 0.5 / p.turn_cmd_counts_per_radps + 1e-12


@given(st.floats(-50, 50), st.floats(-50, 50), st.floats(-50, 50), st.integers(0, 0xFFFF))
def test_status_decode_of_encode_within_a_count(lw, rw, yaw, frames):
    p = get_profile("rmp200")
    msg = WheelSpeeds(lw, rw, yaw, frames)
    back = codec.decode(ids.WHEEL_SPEEDS, codec.encode(msg, p), p)
    assert back.left_wheel_mps == pytest.approx(lw, abs=0.5 / 332 + 1e-9)
    assert back.yaw_rate_radps == pytest.approx(yaw, abs=0.5 / p.angle_counts_per_rad + 1e-9)
    assert back.servo_frames == frames


@pytest.mark.parametrize("n", [0, 1, 7, 9, 64])
def test_wrong_length_raises(n):
    with pytest.raises(FrameLengthError, match="payload is"):
        codec.decode(ids.ATTITUDE, bytes(n))


@pytest.mark.parametrize("can_id", [0x000, 0x408, 0x414, 0x7FF, 0x681])
def test_unknown_id_is_reported_as_such(can_id):
    with pytest.raises(UnknownMessageError) as info:
        codec.decode(can_id, bytes(8))
    assert info.value.can_id == can_id and isinstance(info.value, RMPError)


def test_extended_frames_are_not_rmp():
    class Frame:
        arbitration_id, data, is_extended_id = 0x401, bytes(8), True
    with pytest.raises(UnknownMessageError, match="extended"):
        codec.decode_message(Frame())


@pytest.mark.parametrize("cmd", [
    Command(1177, 0), Command(-1177, 0), Command(0, 1025), Command(0, -1025),
    Command(0, 0, 10, 17), Command(0, 0, 13, 3), Command(0, 0, 14, 257), Command(0, 0, 16, 0),
    Command(0, 0, 50, 0x10), Command(0, 0, 7, 0), Command(0.5, 0),
])
def test_command_out_of_range_raises_on_encode_and_strict_decode(cmd):
    with pytest.raises(CommandRangeError):
        codec.encode(cmd)
    if isinstance(cmd.velocity_counts, int):
        raw = struct.pack(">hhHH", cmd.velocity_counts, cmd.turn_counts, cmd.config_id, cmd.config_param)
        with pytest.raises(CommandRangeError):
            codec.decode(ids.COMMAND, raw)
        assert codec.decode(ids.COMMAND, raw, strict=False) == cmd


@pytest.mark.parametrize("v,w", [(math.nan, 0), (0, math.inf), (-math.inf, 0), (3.6, 0), (0, 2.4)])
def test_velocity_builder_refuses_non_finite_and_out_of_range(v, w):
    with pytest.raises(CommandRangeError):
        codec.make_velocity_command(v, w)


def test_status_value_that_does_not_fit_raises():
    with pytest.raises(CodecError, match="outside"):
        codec.encode(WheelSpeeds(200.0, 0.0, 0.0, 0))
    with pytest.raises(CodecError, match="finite"):
        codec.encode(WheelSpeeds(math.nan, 0.0, 0.0, 0))


def test_config_builder_by_name():
    cmd = codec.make_config_command("reset_integrators", 0x0F)
    assert codec.encode(cmd) == bytes.fromhex("000000000032000F")
    with pytest.raises(CommandRangeError, match="unknown configuration"):
        codec.make_config_command("warp_drive", 1)


def test_to_dict_has_contract_fields():
    d = codec.to_dict(Command(166, -447, 0, 0))
    assert d["linear_mps"] == pytest.approx(0.5) and d["yaw_rate_radps"] == pytest.approx(-1.0, abs=2e-3)
    assert {"velocity_counts", "turn_counts", "config_id", "config_param"} <= set(d)
