"""Hand-written fakes for the teleop tests, all on a FakeClock:

- (the kinematic ``FakeDriver`` and the ``clock``/``driver`` fixtures are in tests/conftest.py;)
- ``FakePad``: an InputDevice with scripted events and failure injection (lose, hang);
- ``JsScript``: a FIFO of real ``js_event`` records read by the real JoystickDevice;
- ``FakeEvdevDevice`` / ``FakeEvdevModule``: python-evdev's small surface.
"""

from __future__ import annotations

import errno
import os
from types import SimpleNamespace

import pytest

from aopi_hw.teleop.devices import DeviceLost, InputEvent
from aopi_hw.teleop.js import (
    JS_AXIS_MAX,
    JS_EVENT_AXIS,
    JS_EVENT_BUTTON,
    JS_EVENT_INIT,
    JoystickDevice,
    encode_js_event,
)


def tick_input(clock, k=0):
    """A minimal TickInput stand-in (TeleopSource only reads the clock)."""
    return SimpleNamespace(index=k, t_s=clock.now(), pose=(0.0, 0.0, 0.0),
                           goal=(1.0, 0.0, 0.0), observation=None, measured=(0.0, 0.0),
                           state=None)


@pytest.fixture
def tick():
    return tick_input


# --- a scripted pad ------------------------------------------------------------------------


class FakePad:
    """An InputDevice whose events the test queues; stamps them at poll time like a real
    backend. ``lose()``: the next poll raises DeviceLost (and every one after). ``hang()``:
    polls still return but no longer confirm liveness (a stuck input path)."""

    def __init__(self, clock, *, num_axes=8, num_buttons=11, name="fake pad"):
        self.clock, self.name, self.path = clock, name, None
        self.num_axes, self.num_buttons = num_axes, num_buttons
        self.last_alive_s = clock.now()
        self.queue: list[tuple] = []
        self.lost = False
        self.hung = False
        self.closed = 0
        self.polls = 0

    def axis(self, n, v, init=False):
        self.queue.append(("axis", n, float(v), init))
        return self

    def button(self, n, pressed=True, init=False):
        self.queue.append(("button", n, 1.0 if pressed else 0.0, init))
        return self

    def lose(self):
        self.lost = True

    def hang(self):
        self.hung = True

    def poll(self):
        self.polls += 1
        if self.lost:
            raise DeviceLost("fake pad unplugged")
        now = self.clock.now()
        evs = [InputEvent(k, n, v, now, init) for k, n, v, init in self.queue]
        self.queue.clear()
        if not self.hung:
            self.last_alive_s = now
        return evs

    def close(self):
        self.closed += 1


@pytest.fixture
def pad(clock):
    return FakePad(clock)


# --- a FIFO of js_event records ------------------------------------------------------------


class JsScript:
    """Writes js_event records into a FIFO that a real JoystickDevice reads."""

    def __init__(self, path):
        self.path = str(path)
        os.mkfifo(self.path)
        self.wfd = None
        self.t_ms = 0

    def open(self, clock) -> JoystickDevice:
        dev = JoystickDevice(self.path, clock=clock)        # the reader first (O_NONBLOCK)
        self.wfd = os.open(self.path, os.O_WRONLY | os.O_NONBLOCK)
        return dev

    def write(self, type_, number, value):
        self.t_ms += 10
        os.write(self.wfd, encode_js_event(type_, number, value, self.t_ms))

    def axis(self, n, frac, init=False):
        self.write(JS_EVENT_AXIS | (JS_EVENT_INIT if init else 0), n, int(frac * JS_AXIS_MAX))

    def button(self, n, pressed=True, init=False):
        self.write(JS_EVENT_BUTTON | (JS_EVENT_INIT if init else 0), n, 1 if pressed else 0)

    def init_state(self, axes=(0.0,) * 8, buttons=(0,) * 11):
        """What the kernel sends on open: every button, then every axis, with INIT."""
        for i, b in enumerate(buttons):
            self.button(i, bool(b), init=True)
        for i, a in enumerate(axes):
            self.axis(i, a, init=True)

    def unplug(self):
        if self.wfd is not None:
            os.close(self.wfd)
            self.wfd = None


@pytest.fixture
def js_script(tmp_path):
    s = JsScript(tmp_path / "js0")
    yield s
    s.unplug()


# --- python-evdev's surface ----------------------------------------------------------------


AbsInfo = SimpleNamespace  # value, min, max, fuzz, flat, resolution


def absinfo(value=0, min=-32768, max=32767, flat=128, fuzz=16, resolution=0):
    return AbsInfo(value=value, min=min, max=max, fuzz=fuzz, flat=flat, resolution=resolution)


def ev(type_, code, value, sec=1, usec=0):
    return SimpleNamespace(type=type_, code=code, value=value, sec=sec, usec=usec)


class FakeEvdevDevice:
    """python-evdev's InputDevice surface: read_one, capabilities(absinfo=True), absinfo,
    active_keys, name, path, close. ``fail_with``: the next read_one raises it."""

    def __init__(self, path="/dev/input/event7", name="Microsoft X-Box 360 pad",
                 abs_axes=None, keys=None, held=()):
        self.path, self.name = path, name
        # an xpad: ABS_X, ABS_Y, ABS_Z, ABS_RX, ABS_RY, ABS_RZ, ABS_HAT0X, ABS_HAT0Y
        self.abs = abs_axes if abs_axes is not None else {
            0x00: absinfo(), 0x01: absinfo(), 0x02: absinfo(min=0, max=255, flat=0, fuzz=0),
            0x03: absinfo(), 0x04: absinfo(), 0x05: absinfo(min=0, max=255, flat=0, fuzz=0),
            0x10: absinfo(min=-1, max=1, flat=0, fuzz=0),
            0x11: absinfo(min=-1, max=1, flat=0, fuzz=0)}
        # BTN_A B X Y TL TR SELECT START MODE THUMBL THUMBR, listed out of order on purpose
        self.keys = keys if keys is not None else [0x13E, 0x130, 0x131, 0x133, 0x134, 0x136,
                                                    0x137, 0x13A, 0x13B, 0x13C, 0x13D]
        self.held = set(held)
        self.events: list = []
        self.fail_with: BaseException | None = None
        self.closed = 0

    def capabilities(self, verbose=False, absinfo=True):
        caps = {0: [0, 1, 3], 1: list(self.keys)}
        caps[3] = [(c, i) for c, i in self.abs.items()] if absinfo else list(self.abs)
        return caps

    def absinfo(self, code):
        return self.abs[code]

    def active_keys(self, verbose=False):
        return sorted(self.held)

    def read_one(self):
        if self.fail_with is not None:
            raise self.fail_with
        return self.events.pop(0) if self.events else None

    def close(self):
        self.closed += 1


class FakeEvdevModule:
    """The bits of the ``evdev`` module discovery and EvdevDevice.open use."""

    def __init__(self, devices):
        self.devices = {d.path: d for d in devices}

    def list_devices(self):
        return list(self.devices)

    def InputDevice(self, path):
        if path not in self.devices:
            raise FileNotFoundError(errno.ENOENT, "No such file", path)
        return self.devices[path]


@pytest.fixture
def evdev_fakes():
    return SimpleNamespace(Device=FakeEvdevDevice, Module=FakeEvdevModule, absinfo=absinfo,
                           ev=ev)
