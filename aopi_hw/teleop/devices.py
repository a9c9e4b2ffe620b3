"""The seam to the outside input device: one small protocol, one event type, one error tree.

Every backend (:mod:`~aopi_hw.teleop.js` for ``/dev/input/js*``,
:mod:`~aopi_hw.teleop.evdev_dev` for python-evdev, :mod:`~aopi_hw.teleop.keyboard` for the
terminal) implements :class:`InputDevice`; everything else — the mapping, the teleop
source, discovery's callers — depends only on this module.

Numbering
---------
Axes and buttons are numbered the way the kernel's ``joydev`` numbers them for
``/dev/input/js*`` (axes in ascending ``ABS_*`` code order, buttons in ascending key code
from ``BTN_JOYSTICK`` up, then ``BTN_MISC``..``BTN_JOYSTICK-1``). The evdev backend
reproduces that order, so one mapping preset serves both backends.

Values are normalised: an axis in ``[-1, 1]`` (the kernel's sign: stick right / down is
positive), a button ``0.0`` or ``1.0``.

Liveness
--------
A joystick device sends events only when something changes: a stick held perfectly still
and a held button are silent. The "newest input" a teleop source may rely on is therefore
the newer of the newest event and :attr:`InputDevice.last_alive_s`, the last time the
device *confirmed it is still there* (for a character device: a non-blocking read on a
valid descriptor that either returned data or would block). A device that can only
confirm by events (one that streams) simply sets ``last_alive_s`` to its newest event.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

from aopi_hw.errors import DeviceError, DeviceLost, NoDeviceError, TeleopError

__all__ = [
    "EventKind",
    "InputEvent",
    "InputDevice",
    "TeleopError",
    "DeviceError",
    "DeviceLost",
    "NoDeviceError",
    "BackendUnavailable",
]

EventKind = Literal["axis", "button"]


@dataclass(frozen=True, slots=True)
class InputEvent:
    """One change of one control.

    ``value``: an axis in ``[-1, 1]``, a button ``0.0`` (released) or ``1.0`` (pressed).
    ``t_s``: the injected clock's time when the event was read (not the device's own
    timestamp, which is on another time line; that one is kept in ``device_time_ms``).
    ``init``: a synthetic initial-state report (``JS_EVENT_INIT`` on open or after a kernel
    buffer overrun; the evdev backend's resync after ``SYN_DROPPED``), not a user action.
    """

    kind: EventKind
    number: int
    value: float
    t_s: float
    init: bool = False
    device_time_ms: int | None = None


@runtime_checkable
class InputDevice(Protocol):
    """A gamepad-like input, read without blocking.

    - :meth:`poll` returns the events that arrived since the last call (possibly none) and
      never blocks; it raises :class:`DeviceLost` when the device disappeared (unplugged,
      ``ENODEV``, end of stream, any other OS error), and keeps raising it afterwards.
    - :attr:`last_alive_s`: clock time of the last confirmation that the device is still
      there (see the module docstring); ``None`` before the first one.
    - :attr:`num_axes` / :attr:`num_buttons`: counts when known, else ``None``.
    - :meth:`close` is idempotent.
    """

    name: str
    path: str | None
    last_alive_s: float | None
    num_axes: int | None
    num_buttons: int | None

    def poll(self) -> list[InputEvent]: ...

    def close(self) -> None: ...


class BackendUnavailable(TeleopError, ImportError):
    """An optional backend's library is not installed (e.g. ``pip install evdev``)."""
