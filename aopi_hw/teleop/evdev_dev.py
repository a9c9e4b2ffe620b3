"""The evdev backend (``/dev/input/event*``, via the optional ``python-evdev`` package).

python-evdev is imported lazily (:func:`load_evdev`): without it this backend raises
:class:`~aopi_hw.teleop.devices.BackendUnavailable` telling the user to ``pip install
evdev``; the js backend and the keyboard need nothing.

The device object is used through a small surface only — ``read_one()``,
``capabilities(absinfo=True)``, ``absinfo(code)`` (optional), ``active_keys()``
(optional), ``name``, ``path``, ``close()`` — so tests pass a hand-written fake.

Numbering and normalisation follow the kernel's ``joydev`` (which makes ``/dev/input/js*``
out of the same device), so a pad's js preset works unchanged here:

- axes are numbered in ascending ``ABS_*`` code order;
- buttons in ascending key code from ``BTN_JOYSTICK`` (0x120) up to ``KEY_MAX``, then
  ``BTN_MISC`` (0x100) .. 0x11f; keyboard keys below ``BTN_MISC`` are ignored;
- an axis value is centred on ``(min + max) / 2``; within ``flat`` of the centre it is 0;
  outside it is rescaled so that it rises continuously from 0 at the flat edge to +-1 at
  ``min``/``max`` (joydev's default correction does the same, dividing by
  ``half_range - 2 * flat``, i.e. it saturates a little early; here the scaling is exact).

Initial state: evdev sends no INIT events, so on open (and after ``SYN_DROPPED``, the
kernel's buffer-overrun marker, once the next ``SYN_REPORT`` arrives) the current axis
values and held buttons are reported as events with ``init=True``, exactly as js does.
Liveness: ``read_one()`` returning ``None`` on an open device confirms it is there; an
``OSError`` (``ENODEV`` when unplugged) is :class:`~aopi_hw.teleop.devices.DeviceLost`.
"""

from __future__ import annotations

import importlib
import logging
from collections.abc import Iterable, Mapping, Sequence
from types import ModuleType
from typing import Any, Protocol, TypeAlias, cast

from aopi_hw.teleop.devices import (
    BackendUnavailable,
    DeviceError,
    DeviceLost,
    InputEvent,
    NoDeviceError,
)
from rmp_can.clock import Clock

log = logging.getLogger(__name__)

__all__ = ["EV_SYN", "EV_KEY", "EV_ABS", "SYN_REPORT", "SYN_DROPPED", "BTN_MISC",
           "BTN_JOYSTICK", "KEY_MAX", "load_evdev", "normalise_abs", "joydev_button_order",
           "EvdevDevice"]

EV_SYN, EV_KEY, EV_ABS = 0x00, 0x01, 0x03
SYN_REPORT, SYN_DROPPED = 0, 3
BTN_MISC, BTN_JOYSTICK, KEY_MAX = 0x100, 0x120, 0x2FF
_MAX_EVENTS_PER_POLL = 4096

#: A device's ``capabilities()``: by event type, its key codes (``EV_KEY``) or its
#: ``(code, AbsInfo)`` pairs (``EV_ABS``).
Capabilities: TypeAlias = "Mapping[int, Sequence[Any]]"  # Any: codes or pairs by type


class AbsInfo(Protocol):
    """What is read of an axis's ``AbsInfo``: its range (and ``value``, ``flat`` when there)."""

    @property
    def min(self) -> float: ...

    @property
    def max(self) -> float: ...


class EvdevEvent(Protocol):
    """One event of ``read_one()`` (and ``sec``, ``usec`` when there)."""

    @property
    def type(self) -> int: ...

    @property
    def code(self) -> int: ...

    @property
    def value(self) -> int: ...


class EvdevInputDevice(Protocol):
    """The surface of python-evdev's ``InputDevice`` this backend uses (see the module doc;
    ``absinfo(code)`` and ``active_keys()`` are used when there)."""

    @property
    def name(self) -> str: ...

    def capabilities(self, *, absinfo: bool = ...) -> Capabilities: ...

    def read_one(self) -> EvdevEvent | None: ...

    def close(self) -> None: ...


class EvdevModule(Protocol):
    """What is used of the ``evdev`` module (python-evdev, or a fake in tests)."""

    def list_devices(self) -> list[str]: ...

    def InputDevice(self, path: str) -> EvdevInputDevice: ...


INSTALL_HINT = ("python-evdev is not installed: `pip install evdev` (needs a C compiler and "
                "the kernel headers), or use the js backend (/dev/input/js*) or --keyboard")


def load_evdev() -> ModuleType:
    """Import python-evdev, or raise :class:`BackendUnavailable` with the install hint."""
    try:
        return importlib.import_module("evdev")
    except ImportError as exc:
        raise BackendUnavailable(INSTALL_HINT) from exc


def normalise_abs(value: float, minimum: float, maximum: float, flat: float = 0.0) -> float:
    """An ``EV_ABS`` value -> ``[-1, 1]`` (see the module docstring). Degenerate ranges
    (``max <= min``) give 0; a ``flat`` covering the whole half-range gives -1/0/+1."""
    half = (maximum - minimum) / 2.0
    if half <= 0:
        return 0.0
    d = value - (maximum + minimum) / 2.0
    mag = abs(d)
    flat = max(0.0, float(flat))
    if mag <= flat:
        return 0.0
    span = half - flat
    out = 1.0 if span <= 0 else (mag - flat) / span
    out = min(out, 1.0)
    return out if d > 0 else -out


def joydev_button_order(codes: Iterable[int]) -> list[int]:
    """Key codes in joydev's button order (``BTN_JOYSTICK``.. first, then ``BTN_MISC``..)."""
    cs = sorted(set(int(c) for c in codes))
    return ([c for c in cs if BTN_JOYSTICK <= c <= KEY_MAX]
            + [c for c in cs if BTN_MISC <= c < BTN_JOYSTICK])


def _abs_fields(info: AbsInfo) -> tuple[float, float, float, float]:
    """(value, min, max, flat) of an AbsInfo-like object."""
    return (float(getattr(info, "value", 0)), float(info.min), float(info.max),
            float(getattr(info, "flat", 0)))


class EvdevDevice:
    """A gamepad read through evdev. Use :meth:`open` for a path; the constructor wraps an
    already-open device object (python-evdev's ``InputDevice`` or a fake)."""

    def __init__(self, dev: EvdevInputDevice, *, clock: Clock) -> None:
        self._dev: EvdevInputDevice | None = dev
        self._clock = clock
        self.name: str = str(getattr(dev, "name", "") or getattr(dev, "path", "evdev"))
        self.path: str | None = getattr(dev, "path", None)
        caps = dev.capabilities(absinfo=True)
        abs_caps = sorted(((int(c), info) for c, info in caps.get(EV_ABS, [])),
                          key=lambda ci: ci[0])
        self._absinfo: dict[int, AbsInfo] = {c: info for c, info in abs_caps}
        self._axis_of: dict[int, int] = {c: i for i, (c, _) in enumerate(abs_caps)}
        self._button_of: dict[int, int] = {
            c: i for i, c in enumerate(joydev_button_order(caps.get(EV_KEY, [])))}
        self.num_axes: int | None = len(self._axis_of)
        self.num_buttons: int | None = len(self._button_of)
        self._pressed: dict[int, bool] = {}
        self._dropping = False
        self._lost: DeviceLost | None = None
        self.last_alive_s: float | None = clock.now()
        self._pending: list[InputEvent] = self._snapshot(initial=True)
        log.info("opened evdev %s (%s): %d axes, %d buttons", self.path, self.name,
                 self.num_axes, self.num_buttons)

    @classmethod
    def open(cls, path: str, *, clock: Clock,
             evdev_module: EvdevModule | None = None) -> EvdevDevice:
        """Open ``/dev/input/eventN`` with python-evdev (or an injected module)."""
        mod: EvdevModule = evdev_module if evdev_module is not None else load_evdev()
        try:
            dev = mod.InputDevice(path)
        except FileNotFoundError as exc:
            raise NoDeviceError(f"no evdev device at {path}") from exc
        except PermissionError as exc:
            raise DeviceError(f"permission denied opening {path}: add your user to the "
                              f"'input' group and log in again") from exc
        except OSError as exc:
            raise DeviceError(f"cannot open {path}: {exc}") from exc
        return cls(dev, clock=clock)

    # --- state snapshots (open, and resync after SYN_DROPPED) ------------------------------

    def _open_dev(self) -> EvdevInputDevice:
        """The device object (the snapshots run only while it is open: :meth:`poll` checks)."""
        if self._dev is None:
            raise DeviceLost(f"evdev device {self.path} is closed")
        return self._dev

    def _current_absinfo(self, code: int) -> AbsInfo:
        dev = self._open_dev()
        if hasattr(dev, "absinfo"):
            try:
                return cast(AbsInfo, dev.absinfo(code))
            except Exception:  # an older python-evdev: fall back to the capabilities
                pass
        for c, info in dev.capabilities(absinfo=True).get(EV_ABS, []):
            if int(c) == code:
                return cast(AbsInfo, info)  # an EV_ABS capability: (code, AbsInfo)
        return self._absinfo[code]

    def _snapshot(self, *, initial: bool) -> list[InputEvent]:
        now = self._clock.now()
        events: list[InputEvent] = []
        for code, idx in self._axis_of.items():
            info = self._current_absinfo(code) if not initial else self._absinfo[code]
            value, lo, hi, flat = _abs_fields(info)
            events.append(InputEvent("axis", idx, normalise_abs(value, lo, hi, flat), now, True))
        held: set[int] = set()
        dev = self._open_dev()
        if hasattr(dev, "active_keys"):
            try:
                held = {int(k) for k in dev.active_keys()}
            except OSError as exc:
                raise self._lose(str(exc), exc) from exc
        for code, idx in self._button_of.items():
            pressed = code in held
            self._pressed[code] = pressed
            events.append(InputEvent("button", idx, 1.0 if pressed else 0.0, now, True))
        return events

    # --- the InputDevice protocol ----------------------------------------------------------

    def _lose(self, why: str, exc: BaseException | None = None) -> DeviceLost:
        self._lost = DeviceLost(f"evdev device {self.name} ({self.path}) lost: {why}")
        if exc is not None:
            self._lost.__cause__ = exc
        log.warning("%s", self._lost)
        self.close()
        return self._lost

    def poll(self) -> list[InputEvent]:
        """Drain the events available now; never blocks."""
        if self._lost is not None:
            raise self._lost
        if self._dev is None:
            raise DeviceLost(f"evdev device {self.path} is closed")
        out, self._pending = self._pending, []
        for _ in range(_MAX_EVENTS_PER_POLL):
            try:
                ev = self._dev.read_one()
            except BlockingIOError:
                ev = None
            except OSError as exc:
                raise self._lose(f"{type(exc).__name__}: {exc}", exc) from exc
            if ev is None:
                break
            out.extend(self._translate(ev))
        self.last_alive_s = self._clock.now()
        return out

    def _translate(self, ev: EvdevEvent) -> list[InputEvent]:
        type_, code, value = int(ev.type), int(ev.code), int(ev.value)
        if type_ == EV_SYN:
            if code == SYN_DROPPED:
                log.warning("evdev %s: kernel buffer overrun (SYN_DROPPED), resyncing", self.name)
                self._dropping = True
            elif code == SYN_REPORT and self._dropping:
                self._dropping = False
                return self._snapshot(initial=False)
            return []
        if self._dropping:
            return []
        now = self._clock.now()
        t_ms = None
        if hasattr(ev, "sec") and hasattr(ev, "usec"):
            t_ms = int(ev.sec) * 1000 + int(ev.usec) // 1000
        if type_ == EV_ABS and code in self._axis_of:
            _, lo, hi, flat = _abs_fields(self._absinfo[code])
            return [InputEvent("axis", self._axis_of[code], normalise_abs(value, lo, hi, flat),
                               now, False, t_ms)]
        if type_ == EV_KEY and code in self._button_of:
            pressed = value != 0          # 2 is autorepeat: still pressed
            if self._pressed.get(code) == pressed:
                return []
            self._pressed[code] = pressed
            return [InputEvent("button", self._button_of[code], 1.0 if pressed else 0.0,
                               now, False, t_ms)]
        return []

    def close(self) -> None:
        """Close the device (idempotent)."""
        dev, self._dev = self._dev, None
        if dev is not None:
            try:
                dev.close()
            except OSError:
                pass

    def __enter__(self) -> EvdevDevice:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"EvdevDevice({self.path!r}, name={self.name!r})"
