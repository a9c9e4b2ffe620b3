"""The terminal fallback, fed through a pipe (not a tty: no terminal mode changes)."""

import os

import pytest

from aopi_hw.teleop.devices import DeviceLost
from aopi_hw.teleop.keyboard import KEY_BUTTONS, KeyboardDevice
from aopi_hw.teleop.mapping import load_preset
from aopi_hw.teleop.source import TeleopSource

P = 1 / 30


@pytest.fixture
def keys(clock):
    r, w = os.pipe()
    dev = KeyboardDevice(clock=clock, fd=r, first_hold_s=0.5, hold_s=0.25)
    yield dev, (lambda s: os.write(w, s.encode() if isinstance(s, str) else s)), w
    dev.close()
    os.close(r)
    try:
        os.close(w)
    except OSError:
        pass


def state(evs):
    return [(e.kind, e.number, e.value) for e in evs]


def test_motion_key_is_its_own_deadman_and_expires(keys, clock):
    dev, type_, _ = keys
    type_("w")
    assert state(dev.poll()) == [("axis", 1, 1.0), ("button", 0, 1.0)]
    clock.advance(0.45)                    # inside the first-hold window (repeat delay)
    assert dev.poll() == []
    type_("w")                             # the first repeat
    clock.advance(0.01)
    assert dev.poll() == []
    clock.advance(0.2)                     # repeats keep coming ...
    type_("w")
    assert dev.poll() == []
    clock.advance(0.26)                    # ... and stop: released after hold_s
    assert state(dev.poll()) == [("axis", 1, 0.0), ("button", 0, 0.0)]


def test_arrows_split_across_reads_turbo_and_switching_keys(keys, clock):
    dev, type_, _ = keys
    type_(b"\x1b[")
    assert dev.poll() == []
    type_(b"D")                            # left arrow, completed
    assert state(dev.poll()) == [("axis", 0, 1.0), ("button", 0, 1.0)]
    type_("W")                             # shift-w: forward + turbo; left no longer repeats
    assert state(dev.poll()) == [("axis", 0, 0.0), ("axis", 1, 1.0), ("button", 1, 1.0)]
    type_(" ")                             # space: deadman, no motion
    assert state(dev.poll()) == [("axis", 1, 0.0), ("button", 1, 0.0)]


def test_episode_keys_are_taps(keys, clock):
    dev, type_, _ = keys
    type_("r\nxq")
    got = state(dev.poll())
    for role in ("start", "save", "discard", "abort"):
        b = KEY_BUTTONS[role]
        assert ("button", b, 1.0) in got and ("button", b, 0.0) in got


def test_end_of_input_is_device_lost(keys, clock):
    dev, _, w = keys
    os.close(w)
    with pytest.raises(DeviceLost, match="end of input"):
        dev.poll()


def test_source_with_keyboard_stops_when_repeats_stop(keys, clock, tick):
    dev, type_, _ = keys
    src = TeleopSource(dev, load_preset("keyboard"), clock=clock)
    src.start((1.0, 0.0, 0.0), clock.now())
    type_("r")
    clock.advance(P)
    assert src.act(tick(clock)).extra["recording"]
    type_("w")
    clock.advance(P)
    assert src.act(tick(clock)).linear_mps == pytest.approx(0.3)
    # holding w: a repeat every 40 ms for 1 s keeps driving
    for _ in range(25):
        clock.advance(0.04)
        type_("w")
        assert src.act(tick(clock)).linear_mps == pytest.approx(0.3)
    t_last = clock.now()
    while True:                            # the key is let go (or the stream gets stuck)
        clock.advance(P)
        a = src.act(tick(clock))
        if a.linear_mps == 0.0:
            break
    assert clock.now() - t_last <= 0.25 + P + 1e-9
    type_("\n")
    clock.advance(P)
    assert src.act(tick(clock)).done == "save"


def test_terminal_mode_restored_on_close(clock):
    import termios
    master, slave = os.openpty()
    try:
        before = termios.tcgetattr(slave)
        dev = KeyboardDevice(clock=clock, fd=slave)
        during = termios.tcgetattr(slave)
        assert during[3] & termios.ICANON == 0 and during[3] & termios.ECHO == 0
        os.write(master, b"d")
        assert [(e.kind, e.number, e.value) for e in dev.poll()][0] == ("axis", 0, -1.0)
        dev.close()
        dev.close()
        assert termios.tcgetattr(slave) == before
    finally:
        os.close(master)
        os.close(slave)
