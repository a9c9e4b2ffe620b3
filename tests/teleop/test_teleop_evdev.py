"""The evdev backend with a hand-written fake of python-evdev's device surface."""

import errno

import pytest

from aopi_hw.teleop.devices import BackendUnavailable, DeviceLost, NoDeviceError
from aopi_hw.teleop.evdev_dev import (
    EV_ABS,
    EV_KEY,
    EV_SYN,
    SYN_DROPPED,
    SYN_REPORT,
    EvdevDevice,
    joydev_button_order,
    load_evdev,
    normalise_abs,
)
from aopi_hw.teleop.mapping import load_preset
from aopi_hw.teleop.source import TeleopSource


@pytest.mark.parametrize("value, lo, hi, flat, out", [
    (0, -32768, 32767, 128, 0.0),            # centre -0.5: inside flat
    (128, -32768, 32767, 128, 0.0),          # d = 128.5 > 128 -> just outside: ~0
    (32767, -32768, 32767, 128, 1.0),
    (-32768, -32768, 32767, 128, -1.0),
    (16447.5 - 0.5, -32768, 32767, 128, 0.5),  # d = 16447.5, (16447.5-128)/(32767.5-128)
    (0, 0, 255, 0, -1.0),                    # a released xpad trigger
    (255, 0, 255, 0, 1.0),
    (191.25, 0, 255, 0, 0.5),
    (1, -1, 1, 0, 1.0), (-1, -1, 1, 0, -1.0), (0, -1, 1, 0, 0.0),  # hat
    (5, 3, 3, 0, 0.0),                       # degenerate range
    (300, 0, 255, 0, 1.0),                   # out of range: clamped
])
def test_normalise_abs_hand_values(value, lo, hi, flat, out):
    assert normalise_abs(value, lo, hi, flat) == pytest.approx(out, abs=1e-4)


def test_joydev_button_order():
    # BTN_JOYSTICK.. first (ascending), then BTN_MISC..; keyboard keys ignored
    assert joydev_button_order([0x13B, 0x101, 0x130, 0x1E, 0x2C0, 0x120]) == \
        [0x120, 0x130, 0x13B, 0x2C0, 0x101]


def test_numbering_matches_the_js_preset(evdev_fakes, clock):
    fake = evdev_fakes.Device(held={0x136})               # LB held at open
    dev = EvdevDevice(fake, clock=clock)
    assert (dev.num_axes, dev.num_buttons) == (8, 11)
    evs = dev.poll()
    assert all(e.init for e in evs) and len(evs) == 19
    buttons = [e.value for e in evs if e.kind == "button"]
    assert buttons[4] == 1.0 and sum(buttons) == 1.0      # BTN_TL is js button 4 (LB)
    axes = [e.value for e in evs if e.kind == "axis"]
    assert axes[2] == -1.0 and axes[5] == -1.0            # released triggers, as on js
    fake.events += [evdev_fakes.ev(EV_ABS, 0x01, -32768), evdev_fakes.ev(EV_SYN, SYN_REPORT, 0),
                    evdev_fakes.ev(EV_KEY, 0x13B, 1, sec=3, usec=250000),
                    evdev_fakes.ev(EV_KEY, 0x13B, 2),         # autorepeat: no new event
                    evdev_fakes.ev(EV_KEY, 0x1E, 1)]          # a keyboard key: ignored
    evs = dev.poll()
    assert [(e.kind, e.number, e.value, e.init) for e in evs] == [
        ("axis", 1, -1.0, False), ("button", 7, 1.0, False)]
    assert evs[1].device_time_ms == 3250


def test_syn_dropped_resyncs_with_init_events(evdev_fakes, clock):
    fake = evdev_fakes.Device()
    dev = EvdevDevice(fake, clock=clock)
    dev.poll()
    fake.held = {0x130}
    fake.abs[0x01] = evdev_fakes.absinfo(value=-32768)
    fake.events += [evdev_fakes.ev(EV_SYN, SYN_DROPPED, 0),
                    evdev_fakes.ev(EV_ABS, 0x00, 999),        # discarded until SYN_REPORT
                    evdev_fakes.ev(EV_SYN, SYN_REPORT, 0)]
    evs = dev.poll()
    assert evs and all(e.init for e in evs)
    assert [e.value for e in evs if e.kind == "axis"][1] == -1.0
    assert [e.value for e in evs if e.kind == "button"][0] == 1.0


def test_unplug_is_device_lost(evdev_fakes, clock):
    fake = evdev_fakes.Device()
    dev = EvdevDevice(fake, clock=clock)
    dev.poll()
    fake.fail_with = OSError(errno.ENODEV, "No such device")
    with pytest.raises(DeviceLost, match="lost"):
        dev.poll()
    with pytest.raises(DeviceLost):
        dev.poll()
    assert fake.closed == 1


def test_held_at_open_does_not_arm_and_drives_after_a_press(evdev_fakes, clock, tick):
    fake = evdev_fakes.Device(held={0x136})
    fake.abs[0x01] = evdev_fakes.absinfo(value=-32768)    # stick up at open
    src = TeleopSource(EvdevDevice(fake, clock=clock), load_preset("xbox"), clock=clock)
    src.start((1.0, 0.0, 0.0), clock.now())
    clock.advance(1 / 30)
    assert src.act(tick(clock)).linear_mps == 0.0
    fake.events += [evdev_fakes.ev(EV_KEY, 0x136, 0), evdev_fakes.ev(EV_KEY, 0x136, 1)]
    clock.advance(1 / 30)
    assert src.act(tick(clock)).linear_mps == pytest.approx(0.5)
    fake.events += [evdev_fakes.ev(EV_KEY, 0x136, 0)]
    clock.advance(1 / 30)
    assert src.act(tick(clock)).linear_mps == 0.0


def test_open_through_a_module(evdev_fakes, clock):
    mod = evdev_fakes.Module([evdev_fakes.Device(path="/dev/input/event3")])
    dev = EvdevDevice.open("/dev/input/event3", clock=clock, evdev_module=mod)
    assert dev.name == "Microsoft X-Box 360 pad" and dev.path == "/dev/input/event3"
    with pytest.raises(NoDeviceError):
        EvdevDevice.open("/dev/input/event9", clock=clock, evdev_module=mod)


def test_missing_python_evdev_says_how_to_install():
    try:
        import evdev  # noqa: F401
    except ImportError:
        with pytest.raises(BackendUnavailable, match="pip install evdev"):
            load_evdev()
        assert issubclass(BackendUnavailable, ImportError)
    else:
        pytest.skip("python-evdev is installed here")
