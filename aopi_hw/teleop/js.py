"""The Linux joystick API backend: ``/dev/input/js*`` (``Documentation/input/joydev``).

Each read yields 8-byte little-endian records::

    struct js_event { __u32 time;  /* ms, the driver's own time line */
                      __s16 value; /* axis -32767..32767, button 0/1 */
                      __u8  type;  /* JS_EVENT_BUTTON 0x01, JS_EVENT_AXIS 0x02,
                                      | JS_EVENT_INIT 0x80 */
                      __u8  number; };

On open (and again after the kernel's 64-event client buffer overflowed) the driver sends
one ``JS_EVENT_INIT`` event per axis and per button with the current state; they are
passed on with ``init=True``. Axis values are divided by 32767 (the kernel's own default
correction already applied the device's ``flat``), clamped to ``[-1, 1]``.

Reads never block (``O_NONBLOCK``). What a read result means:

==========================  ===============================================================
read returns data            events; the device is alive
``EAGAIN``                   nothing new; the device is alive (the kernel answers ``ENODEV``
                             for a device that is gone, so a read that would block is a
                             confirmation that it is still there)
``EINTR``                    nothing new, *not* a confirmation (retried at the next poll)
``b""`` (end of file)        a FIFO whose writer closed, a char device that went away:
                             :class:`DeviceLost`. On a *regular file* (a script of
                             records that a test or tool appends to) end of file only
                             means "no more events yet".
any other ``OSError``        :class:`DeviceLost` (``ENODEV``, ``EBADF``, ``EIO``, ...)
==========================  ===============================================================

The name comes from the ``JSIOCGNAME`` ioctl, the counts from ``JSIOCGAXES`` /
``JSIOCGBUTTONS``; where they fail (a FIFO or a regular file) the name is the path and the
counts are learnt from the INIT events.
"""

from __future__ import annotations

import errno
import fcntl
import logging
import os
import stat
import struct

from aopi_hw.teleop.devices import DeviceError, DeviceLost, InputEvent, NoDeviceError
from rmp_can.clock import Clock

log = logging.getLogger(__name__)

__all__ = [
    "JS_EVENT_BUTTON",
    "JS_EVENT_AXIS",
    "JS_EVENT_INIT",
    "JS_AXIS_MAX",
    "JS_EVENT",
    "encode_js_event",
    "decode_js_events",
    "JoystickDevice",
    "read_js_name",
]

JS_EVENT_BUTTON = 0x01
JS_EVENT_AXIS = 0x02
JS_EVENT_INIT = 0x80
JS_AXIS_MAX = 32767
JS_EVENT = struct.Struct("<IhBB")   # time_ms, value, type, number
_READ_CHUNK = JS_EVENT.size * 64    # one kernel client buffer's worth
_MAX_READS_PER_POLL = 64            # bound a poll even if a writer floods the file


def _ioc(direction: int, type_: int, nr: int, size: int) -> int:
    return (direction << 30) | (size << 16) | (type_ << 8) | nr


_IOC_READ = 2
JSIOCGAXES = _ioc(_IOC_READ, ord("j"), 0x11, 1)
JSIOCGBUTTONS = _ioc(_IOC_READ, ord("j"), 0x12, 1)
_NAME_LEN = 128
JSIOCGNAME = _ioc(_IOC_READ, ord("j"), 0x13, _NAME_LEN)


def encode_js_event(type_: int, number: int, value: int, time_ms: int = 0) -> bytes:
    """One ``js_event`` record (for scripted devices and tests)."""
    return JS_EVENT.pack(time_ms & 0xFFFFFFFF, value, type_, number)


def decode_js_events(data: bytes, t_s: float) -> tuple[list[InputEvent], bytes]:
    """Decode whole records from ``data``; return the events and the incomplete tail.

    Records of an unknown type are skipped (logged at debug level)."""
    n = len(data) - len(data) % JS_EVENT.size
    events: list[InputEvent] = []
    for time_ms, value, type_, number in JS_EVENT.iter_unpack(data[:n]):
        init = bool(type_ & JS_EVENT_INIT)
        kind = type_ & ~JS_EVENT_INIT
        if kind == JS_EVENT_AXIS:
            v = max(-1.0, min(1.0, value / JS_AXIS_MAX))
            events.append(InputEvent("axis", number, v, t_s, init, time_ms))
        elif kind == JS_EVENT_BUTTON:
            events.append(InputEvent("button", number, 1.0 if value else 0.0, t_s, init,
                                     time_ms))
        else:
            log.debug("skipping js_event of unknown type 0x%02x", type_)
    return events, data[n:]


def _ioctl_u8(fd: int, request: int) -> int | None:
    buf = bytearray(1)
    try:
        fcntl.ioctl(fd, request, buf, True)
    except OSError:
        return None
    return buf[0]


def read_js_name(fd: int) -> str | None:
    """The device name from ``JSIOCGNAME``, or ``None`` when the ioctl fails (not a
    joystick: a FIFO, a regular file)."""
    buf = bytearray(_NAME_LEN)
    try:
        n = fcntl.ioctl(fd, JSIOCGNAME, buf, True)
    except OSError:
        return None
    raw = bytes(buf[: n if 0 < n <= _NAME_LEN else _NAME_LEN])
    return raw.split(b"\0", 1)[0].decode("utf-8", errors="replace") or None


class JoystickDevice:
    """A ``/dev/input/js*`` device (or a FIFO / file of ``js_event`` records).

    ``clock``: stamps events and :attr:`last_alive_s` (anything with ``now()``).
    Raises :class:`NoDeviceError` when the path does not exist, :class:`DeviceError` when
    it cannot be opened (e.g. permissions: add the user to the ``input`` group).
    """

    def __init__(self, path: str, *, clock: Clock) -> None:
        self.path: str | None = path
        self._clock = clock
        try:
            self._fd: int | None = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
        except FileNotFoundError as exc:
            raise NoDeviceError(f"no joystick device at {path}") from exc
        except PermissionError as exc:
            raise DeviceError(f"permission denied opening {path}: add your user to the "
                              f"'input' group (or fix the udev rule) and log in again") from exc
        except OSError as exc:
            raise DeviceError(f"cannot open {path}: {exc}") from exc
        mode = os.fstat(self._fd).st_mode
        self._eof_is_loss = not stat.S_ISREG(mode)
        self.name: str = read_js_name(self._fd) or path
        self.num_axes: int | None = _ioctl_u8(self._fd, JSIOCGAXES)
        self.num_buttons: int | None = _ioctl_u8(self._fd, JSIOCGBUTTONS)
        self._axes_from_ioctl = self.num_axes is not None
        self._buttons_from_ioctl = self.num_buttons is not None
        self.last_alive_s: float | None = clock.now()
        self._tail = b""
        self._lost: DeviceLost | None = None
        log.info("opened joystick %s (%s): %s axes, %s buttons", path, self.name,
                 self.num_axes, self.num_buttons)

    def _lose(self, why: str, exc: BaseException | None = None) -> DeviceLost:
        self._lost = DeviceLost(f"joystick {self.name} ({self.path}) lost: {why}")
        log.warning("%s", self._lost)
        self._close_fd()
        if exc is not None:
            self._lost.__cause__ = exc
        return self._lost

    def poll(self) -> list[InputEvent]:
        """Drain every complete record available now; never blocks."""
        if self._lost is not None:
            raise self._lost
        if self._fd is None:
            raise DeviceLost(f"joystick {self.path} is closed")
        data = bytearray(self._tail)
        confirmed = False
        for _ in range(_MAX_READS_PER_POLL):
            try:
                chunk = os.read(self._fd, _READ_CHUNK)
            except BlockingIOError:
                confirmed = True
                break
            except InterruptedError:
                break
            except OSError as exc:
                name = errno.errorcode.get(exc.errno or 0, str(exc.errno))
                raise self._lose(name, exc) from exc
            if not chunk:
                if self._eof_is_loss:
                    raise self._lose("end of stream")
                confirmed = True
                break
            data += chunk
            confirmed = True
        now = self._clock.now()
        if confirmed:
            self.last_alive_s = now
        events, self._tail = decode_js_events(bytes(data), now)
        self._learn_counts(events)
        return events

    def _learn_counts(self, events: list[InputEvent]) -> None:
        # counts from the ioctls are authoritative; without them, learn from INIT events
        for ev in events:
            if not ev.init:
                continue
            if ev.kind == "axis" and not self._axes_from_ioctl:
                self.num_axes = max(self.num_axes or 0, ev.number + 1)
            elif ev.kind == "button" and not self._buttons_from_ioctl:
                self.num_buttons = max(self.num_buttons or 0, ev.number + 1)

    def _close_fd(self) -> None:
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None

    def close(self) -> None:
        """Close the descriptor (idempotent)."""
        self._close_fd()

    def __enter__(self) -> JoystickDevice:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"JoystickDevice({self.path!r}, name={self.name!r})"
