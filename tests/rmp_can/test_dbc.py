"""The DBC is what the layout table gives, and agrees with rmp_can.codec on every message,
over whole value ranges."""

import struct
from importlib.resources import files

import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rmp_can import codec, dbcgen, ids
from rmp_can.messages import NAMES
from rmp_can.units import PROFILES, get_profile

DBC = cantools.database.load_file(str(files("rmp_can") / "rmp200.dbc"), strict=True)
payload = st.binary(min_size=8, max_size=8)
close = dict(rel=1e-12, abs=1e-12)


def both(can_id, data):
    return codec.decode(can_id, data), DBC.get_message_by_frame_id(can_id).decode(
        data, decode_choices=False, scaling=True)


def test_strict_load_has_every_message():
    assert {m.frame_id for m in DBC.messages} == set(codec.KNOWN_IDS)
    assert {m.frame_id for m in DBC.messages} == set(NAMES)


@given(payload)
def test_header(data):
    ours, dbc = both(ids.HEADER, data)
    assert (ours.build_id, *ours.words) == (dbc["BuildId"], dbc["Word1"], dbc["Word2"], dbc["Word3"])


@given(payload)
def test_attitude(data):
    ours, dbc = both(ids.ATTITUDE, data)
    assert ours.pitch_rad == pytest.approx(dbc["PitchAngle"], **close)
    assert ours.pitch_rate_radps == pytest.approx(dbc["PitchRate"], **close)
    assert ours.roll_rad == pytest.approx(dbc["RollAngle"], **close)
    assert ours.roll_rate_radps == pytest.approx(dbc["RollRate"], **close)


@given(payload)
def test_wheel_speeds(data):
    ours, dbc = both(ids.WHEEL_SPEEDS, data)
    assert ours.left_wheel_mps == pytest.approx(dbc["LeftWheelVelocity"], **close)
    assert ours.right_wheel_mps == pytest.approx(dbc["RightWheelVelocity"], **close)
    assert ours.yaw_rate_radps == pytest.approx(dbc["YawRate"], **close)
    assert ours.servo_frames == dbc["ServoFrames"]


@given(payload)
def test_wheel_displacement(data):
    ours, dbc = both(ids.WHEEL_DISPLACEMENT, data)
    assert ours.left_wheel_m == pytest.approx(dbc["LeftWheelLo"] + dbc["LeftWheelHi"], rel=1e-12, abs=1e-9)
    assert ours.right_wheel_m == pytest.approx(dbc["RightWheelLo"] + dbc["RightWheelHi"], rel=1e-12, abs=1e-9)


@given(payload)
def test_body_displacement(data):
    ours, dbc = both(ids.BODY_DISPLACEMENT, data)
    assert ours.fore_aft_m == pytest.approx(dbc["ForeAftLo"] + dbc["ForeAftHi"], rel=1e-12, abs=1e-9)
    assert ours.yaw_rad == pytest.approx(dbc["YawLo"] + dbc["YawHi"], rel=1e-12, abs=1e-9)


@given(payload)
def test_motor_torque(data):
    ours, dbc = both(ids.MOTOR_TORQUE, data)
    assert ours.left_torque_nm == pytest.approx(dbc["LeftMotorTorque"], **close)
    assert ours.right_torque_nm == pytest.approx(dbc["RightMotorTorque"], **close)
    assert ours.words == (dbc["Word2"], dbc["Word3"])


@given(st.integers(0, 3), st.integers(0, 2), st.integers(0, 0xFFFF), st.integers(0, 0xFFFF))
def test_power(mode, gain, ui, base):
    data = struct.pack(">HHHH", mode, gain, ui, base)
    ours, dbc = both(ids.POWER, data)
    choices = DBC.get_message_by_frame_id(ids.POWER).decode(data, decode_choices=True)
    assert ours.mode == str(choices["OperationalMode"]) and ours.gain_schedule == str(choices["GainSchedule"])
    assert ours.ui_battery_v == pytest.approx(dbc["UIBatteryVoltage"], **close)
    assert ours.base_battery_v == pytest.approx(dbc["BaseBatteryVoltage"], **close)


@given(payload)
def test_command_echo(data):
    ours, dbc = both(ids.COMMAND_ECHO, data)
    assert (ours.velocity_counts, ours.turn_counts) == (dbc["VelocityCommandEcho"], dbc["TurnCommandEcho"])


@given(st.integers(-1176, 1176), st.integers(-1024, 1024),
       st.sampled_from([(0, 0), (10, 12), (13, 1), (14, 200), (15, 0), (16, 3), (50, 0x0F)]))
def test_command(v, t, cfg):
    cmd = codec.Command(v, t, *cfg)
    data = codec.encode(cmd)
    dbc = DBC.get_message_by_frame_id(ids.COMMAND).decode(data, decode_choices=False)
    assert codec.command_linear_mps(cmd) == pytest.approx(dbc["VelocityCommand"], **close)
    assert codec.command_yaw_rate_radps(cmd) == pytest.approx(dbc["TurnCommand"], **close)
    assert (cmd.config_id, cmd.config_param) == (dbc["ConfigCommand"], dbc["ConfigParameter"])
    names = DBC.get_message_by_frame_id(ids.COMMAND).decode(data, decode_choices=True)
    assert str(names["ConfigCommand"]) == cmd.config_name
    # and cantools' encoder produces our bytes from the SI values
    assert DBC.encode_message(ids.COMMAND, dbc, scaling=True, strict=False) == data


@given(payload)
def test_cu_status_and_raw_messages(data):
    ours, dbc = both(ids.CU_STATUS, data)
    assert (ours.mode_word, ours.status_word_1, ours.status_word_2, ours.word3) == (
        dbc["ModeWord"], dbc["StatusWord1"], dbc["StatusWord2"], dbc["Word3"])
    ours, dbc = both(ids.UI_HEARTBEAT, data)
    assert ours.words == (dbc["Word0"], dbc["Word1"], dbc["UIBatteryWord"], dbc["Word3"])
    ours, dbc = both(ids.SHUTDOWN, data)
    assert ours.words == (dbc["Word0"], dbc["Word1"], dbc["Word2"], dbc["Word3"])


def test_checked_in_dbc_is_what_the_table_gives():
    """Regenerating the DBC from rmp_can.messages.LAYOUTS changes nothing."""
    assert (files("rmp_can") / "rmp200.dbc").read_text(encoding="utf-8") == dbcgen.render("rmp200")
    assert dbcgen.main(["--check"]) == 0


def test_dbcgen_check_refuses_a_stale_file_and_writes_nothing(tmp_path, capsys):
    path = tmp_path / "rmp.dbc"
    stale = dbcgen.render("rmp200").replace("PitchAngle", "Pitch")
    path.write_text(stale, encoding="utf-8")
    assert dbcgen.main(["--check", "--out", str(path)]) == 1
    assert "python -m rmp_can.dbcgen" in capsys.readouterr().err
    assert path.read_text(encoding="utf-8") == stale
    assert dbcgen.main(["--out", str(path)]) == 0
    assert dbcgen.main(["--check", "--out", str(path)]) == 0
    assert dbcgen.main(["--model", "nope", "--out", str(path)]) == 2


_DBS: dict = {}


@pytest.mark.parametrize("model", sorted(PROFILES))
@given(data=payload)
def test_every_profile_dbc_decodes_as_the_codec(model, data):
    p = get_profile(model)
    db = _DBS.get(model) or _DBS.setdefault(
        model, cantools.database.load_string(dbcgen.render(model), strict=True))
    ours = codec.decode(ids.WHEEL_DISPLACEMENT, data, p)
    theirs = db.get_message_by_frame_id(ids.WHEEL_DISPLACEMENT).decode(data, decode_choices=False)
    assert ours.left_wheel_m == pytest.approx(theirs["LeftWheelLo"] + theirs["LeftWheelHi"],
                                              rel=1e-12, abs=1e-9)
    ours = codec.decode(ids.ATTITUDE, data, p)
    theirs = db.get_message_by_frame_id(ids.ATTITUDE).decode(data, decode_choices=False)
    assert ours.pitch_rad == pytest.approx(theirs["PitchAngle"], **close)
