"""Mapping arithmetic (hand-computed), presets, and malformed configs."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from aopi_hw.teleop.mapping import (
    PRESETS,
    MappingError,
    PadMapping,
    load_mapping,
    load_preset,
    mapping_from_dict,
    preset_text,
    scaled_deadzone,
)

BASE = {"axes": {"linear": 1, "angular": 0, "deadzone": 0.1},
        "scale": {"linear_mps": 0.5, "angular_radps": 0.8},
        "buttons": {"deadman": 4}}


def with_(**tables):
    d = {k: dict(v) for k, v in BASE.items()}
    for t, kv in tables.items():
        if isinstance(kv, dict):
            d.setdefault(t, {}).update(kv)
        else:
            d[t] = kv
    return d


@pytest.mark.parametrize("v, dz, out", [
    (0.0, 0.1, 0.0), (0.1, 0.1, 0.0), (-0.1, 0.1, 0.0), (0.05, 0.1, 0.0),
    (0.55, 0.1, 0.5),            # (0.55 - 0.1) / 0.9
    (-0.325, 0.1, -0.25),        # -(0.325 - 0.1) / 0.9
    (1.0, 0.1, 1.0), (-1.0, 0.1, -1.0), (1.7, 0.1, 1.0),     # clamped first
    (0.3, 0.0, 0.3), (0.6, 0.2, 0.5),                        # (0.6 - 0.2) / 0.8
])
def test_scaled_deadzone_hand_values(v, dz, out):
    assert scaled_deadzone(v, dz) == pytest.approx(out, abs=1e-12)


@given(st.floats(0, 0.9), st.floats(-1, 1), st.floats(-1, 1))
def test_scaled_deadzone_continuous_monotone_bounded(dz, a, b):
    fa, fb = scaled_deadzone(a, dz), scaled_deadzone(b, dz)
    assert -1 <= fa <= 1
    if a <= b:
        assert fa <= fb + 1e-12
    # Lipschitz with constant 1 / (1 - dz): continuous, no jump at the deadzone edge
    assert abs(fa - fb) <= abs(a - b) / (1 - dz) + 1e-9


def test_command_arithmetic_inversion_and_turbo():
    m = mapping_from_dict(with_(axes={"invert_linear": True, "invert_angular": True},
                                scale={"turbo_linear_mps": 1.2, "turbo_angular_radps": 2.0},
                                buttons={"turbo": 5}))
    axes = [0.55, -1.0]           # stick right 0.55, fully up (joydev signs)
    lin, ang = m.command(axes)
    assert lin == pytest.approx(0.5)            # up -> forward at full scale
    assert ang == pytest.approx(-0.5 * 0.8)     # right -> turn right (negative yaw)
    lin, ang = m.command(axes, turbo=True)
    assert lin == pytest.approx(1.2) and ang == pytest.approx(-0.5 * 2.0)
    assert m.command({}) == (0.0, 0.0)          # axes not reported -> 0
    assert m.command([0.05, -0.09]) == (0.0, 0.0)
    assert math.copysign(1, m.command([0.0, 0.0])[0]) == 1  # no -0.0 in the records


def test_turbo_scales_default_to_normal():
    m = mapping_from_dict(with_(buttons={"turbo": 5}))
    assert m.command([0.0, 1.0], turbo=True) == m.command([0.0, 1.0])


@pytest.mark.parametrize("name", PRESETS + ("keyboard",))
def test_presets_load(name):
    m = load_preset(name)
    assert m.name == name and m.deadman_button not in (m.start_button, m.save_button)
    assert "[buttons]" in preset_text(name)


def test_preset_numbers():
    x, p, f = load_preset("xbox"), load_preset("ps4"), load_preset("f710")
    # xpad: A0 B1 X2 Y3 LB4 RB5 Back6 Start7; left stick axes 0 (X), 1 (Y)
    assert (x.deadman_button, x.turbo_button, x.start_button, x.save_button,
            x.discard_button, x.abort_button) == (4, 5, 7, 3, 2, 1)
    assert (x.linear_axis, x.angular_axis, x.invert_linear, x.invert_angular) == (1, 0, True, True)
    # DS4 standard layout: cross0 circle1 triangle2 square3 L1 4 R1 5 ... options9
    assert (p.deadman_button, p.start_button, p.save_button, p.discard_button) == (4, 9, 2, 3)
    assert f.buttons() == x.buttons()          # the F710 in XInput mode is an xpad


def test_file_with_preset_override(tmp_path):
    p = tmp_path / "pad.toml"
    p.write_text('preset = "ps4"\nname = "mine"\n[axes]\nangular = 3\n[scale]\nlinear_mps = 0.3\n')
    m = load_mapping(p)
    assert (m.name, m.angular_axis, m.linear_axis, m.linear_scale_mps, m.deadman_button) == \
        ("mine", 3, 1, 0.3, 4)


@pytest.mark.parametrize("d, msg", [
    (with_(axes={"lineer": 1}), r"unknown key\(s\) 'lineer' in \[axes\]; allowed: angular"),
    ({**BASE, "joystick": 1}, "unknown key.*'joystick' in the top level"),
    (with_(axes={"linear": "1"}), r"\[axes\] linear: expected an integer axis number 0..255, "
                                  r"got '1' \(str\)"),
    (with_(axes={"linear": True}), r"\[axes\] linear: expected an integer axis"),
    (with_(axes={"linear": 300}), r"\[axes\] linear: axis number must be in 0..255, got 300"),
    (with_(axes={"deadzone": 0.95}), r"\[axes\] deadzone: must be 0.0 <= x <= 0.9, got 0.95"),
    (with_(axes={"deadzone": "small"}), r"\[axes\] deadzone: expected a number"),
    (with_(axes={"invert_linear": 1}), r"\[axes\] invert_linear: expected true or false"),
    (with_(scale={"linear_mps": 0}), r"\[scale\] linear_mps: must be 0.0 < x <= 3.54, got 0"),
    (with_(scale={"angular_radps": -1.0}), r"\[scale\] angular_radps: must be 0.0 < x"),
    (with_(scale={"turbo_linear_mps": 9.0}), r"turbo_linear_mps: must be 0.0 < x <= 3.54"),
    (with_(axes={"angular": 1}), r"linear and angular are both axis 1"),
    (with_(buttons={"save": 4}), r"deadman and save are both button 4"),
    (with_(buttons={"abort": -1}), r"\[buttons\] abort: button number must be in 0..255"),
    (with_(buttons={"enable": 4}), r"unknown key.*'enable' in \[buttons\]"),
    (with_(scale="fast"), r"scale must be a table"),
    ({"axes": {"linear": 1, "angular": 0}, "scale": {"linear_mps": 1, "angular_radps": 1}},
     r"\[buttons\] deadman: missing \(required\)"),
    ({**BASE, "preset": "xbox360"}, r"unknown pad preset 'xbox360'; choose one of xbox, ps4"),
])
def test_malformed_mappings(d, msg):
    with pytest.raises(MappingError, match=msg):
        mapping_from_dict(d, "pad.toml")


def test_invalid_toml_and_unreadable(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[axes]\nlinear = \n")
    with pytest.raises(MappingError, match=r"bad.toml: invalid TOML: .*line 2"):
        load_mapping(p)
    with pytest.raises(MappingError, match="cannot read pad config"):
        load_mapping(tmp_path / "missing.toml")
    assert issubclass(MappingError, ValueError)


def test_check_device_counts():
    m = load_preset("ps4")
    m.check_device(8, 13)
    m.check_device(None, None)
    with pytest.raises(MappingError, match=r"start button 9 does not exist on pad \(6 buttons"):
        m.check_device(8, 6, "pad")
    with pytest.raises(MappingError, match=r"linear axis 1 does not exist"):
        m.check_device(1, 13)


def test_mapping_is_a_value():
    assert load_preset("xbox") == load_preset("xbox")
    assert isinstance(load_preset("xbox"), PadMapping)
