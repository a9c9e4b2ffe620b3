"""Discovery by path / name / first, and the CLI glue (add_teleop_arguments,
open_teleop_source)."""

import argparse
import os

import pytest

from aopi_hw.teleop.cli_support import (
    add_teleop_arguments,
    guess_preset,
    mapping_for,
    open_teleop_source,
    teleop_requested,
)
from aopi_hw.teleop.devices import NoDeviceError, TeleopError
from aopi_hw.teleop.discovery import find_device, list_devices
from aopi_hw.teleop.evdev_dev import EvdevDevice
from aopi_hw.teleop.js import JoystickDevice
from aopi_hw.teleop.keyboard import KeyboardDevice
from aopi_hw.teleop.mapping import MappingError
from aopi_hw.teleop.source import TeleopSource


@pytest.fixture
def jsdir(tmp_path):
    for n in ("js10", "js2", "js0"):
        (tmp_path / n).write_bytes(b"")
    return tmp_path


def test_natural_order_and_first(jsdir):
    found = list_devices(js_glob=str(jsdir / "js*"), include_evdev=False)
    assert [os.path.basename(d.path) for d in found] == ["js0", "js2", "js10"]
    assert found[0].name == found[0].path and found[0].backend == "js"
    assert find_device("auto", js_glob=str(jsdir / "js*"), include_evdev=False) == found[0]


def test_by_name_among_js_and_evdev(jsdir, evdev_fakes):
    mod = evdev_fakes.Module([
        evdev_fakes.Device(path="/dev/input/event3", name="AT Translated Set 2 keyboard",
                           abs_axes={}, keys=[0x1E, 0x1F]),
        evdev_fakes.Device(path="/dev/input/event12", name="Sony Interactive Entertainment "
                                                          "Wireless Controller")])
    found = list_devices(js_glob=str(jsdir / "js*"), evdev_module=mod)
    assert [d.backend for d in found] == ["js", "js", "js", "evdev"]   # the keyboard is not a pad
    d = find_device("wireless CONTROLLER", js_glob=str(jsdir / "js*"), evdev_module=mod)
    assert (d.path, d.backend) == ("/dev/input/event12", "evdev")
    assert find_device("js2", js_glob=str(jsdir / "js*"), evdev_module=mod).path.endswith("js2")


def test_nothing_matches_lists_what_was_found(jsdir, tmp_path):
    with pytest.raises(NoDeviceError) as e:
        find_device("xbox", js_glob=str(jsdir / "js*"), include_evdev=False)
    msg = str(e.value)
    assert "no input device named like 'xbox'" in msg and "js0" in msg and "js10" in msg
    with pytest.raises(NoDeviceError, match="no joystick found .*--keyboard"):
        find_device("auto", js_glob=str(tmp_path / "none*"), include_evdev=False)
    with pytest.raises(NoDeviceError, match="no input device at /nonexistent/js0"):
        find_device("/nonexistent/js0", js_glob=str(tmp_path / "none*"), include_evdev=False)


def test_path_picks_the_backend(jsdir):
    assert find_device(str(jsdir / "js2")).backend == "js"
    ev = jsdir / "event5"
    ev.write_bytes(b"")
    assert find_device(str(ev)).backend == "evdev"


def parse(*argv):
    p = argparse.ArgumentParser()
    add_teleop_arguments(p)
    return p.parse_args(list(argv))


def test_arguments():
    a = parse()
    assert (a.joystick, a.keyboard, a.pad_config, a.pad_preset, a.input_timeout,
            a.event_timeout) == (None, False, None, None, 0.25, None)
    assert not teleop_requested(a)
    assert parse("--joystick").joystick == "auto"
    assert parse("--joystick", "/dev/input/js1").joystick == "/dev/input/js1"
    a = parse("--keyboard", "--pad-preset", "ps4", "--input-timeout", "0.5")
    assert a.keyboard and a.pad_preset == "ps4" and a.input_timeout == 0.5 and teleop_requested(a)
    with pytest.raises(SystemExit):
        parse("--input-timeout", "0")
    with pytest.raises(SystemExit):
        parse("--pad-preset", "gamecube")


def test_guess_preset():
    assert guess_preset("Microsoft X-Box 360 pad") == "xbox"
    assert guess_preset("Sony Interactive Entertainment Wireless Controller") == "ps4"
    assert guess_preset("Logitech Gamepad F710") == "f710"
    assert guess_preset("Generic USB Joystick") is None


def test_open_joystick_by_path(js_script, clock):
    js_script.open(clock).close()          # the FIFO exists; a writer keeps it alive below
    args = parse("--joystick", js_script.path, "--pad-preset", "xbox", "--input-timeout", "0.3")
    src = open_teleop_source(args, clock)
    try:
        assert isinstance(src, TeleopSource) and isinstance(src.device, JoystickDevice)
        assert src.input_timeout_s == 0.3 and src.mapping.name == "xbox"
    finally:
        src.close()


def test_open_evdev_by_name_guesses_the_preset(clock, evdev_fakes, tmp_path):
    mod = evdev_fakes.Module([evdev_fakes.Device(path="/dev/input/event12",
                                                 name="Sony Wireless Controller",
                                                 keys=list(range(0x130, 0x13F)))])
    src = open_teleop_source(parse("--joystick", "sony"), clock,
                             js_glob=str(tmp_path / "none*"), evdev_module=mod)
    assert isinstance(src.device, EvdevDevice) and src.mapping.name == "ps4"


def test_open_keyboard(clock):
    r, w = os.pipe()
    try:
        src = open_teleop_source(parse("--keyboard"), clock, keyboard_fd=r)
        assert isinstance(src.device, KeyboardDevice) and src.mapping.name == "keyboard"
        assert src.device.hold_s == 0.25
        src.close()
    finally:
        os.close(r)
        os.close(w)


def test_open_errors(clock, js_script, tmp_path):
    with pytest.raises(TeleopError, match="give --joystick \\[PATH\\|NAME\\] or --keyboard"):
        open_teleop_source(parse(), clock)
    with pytest.raises(TeleopError, match="not both"):
        open_teleop_source(parse("--keyboard", "--joystick"), clock)
    bad = tmp_path / "bad.toml"
    bad.write_text("[axes]\nlinear = 1\n")
    js_script.open(clock).close()
    with pytest.raises(MappingError, match="missing"):
        open_teleop_source(parse("--joystick", js_script.path, "--pad-config", str(bad)), clock)
    with pytest.raises(TeleopError, match="not both"):
        mapping_for(parse("--pad-config", str(bad), "--pad-preset", "xbox"))
