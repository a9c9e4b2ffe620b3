"""The terminal keyboard fallback, for machines without a pad.

A terminal reports key *presses* only — no releases — and repeats just the last key held
(after the repeat delay, typically 250-660 ms, then ~25-30 times a second). So:

- a key counts as held while its repeats keep arriving: ``first_hold_s`` after a new key
  (to bridge the repeat delay), then ``hold_s`` after each repeat (the teleop input
  timeout). When the repeats stop, the key is released: its command drops to zero.
- Two keys cannot be held together, so **every motion key is its own deadman**: while it
  repeats, the virtual deadman button is held; the space bar holds the deadman with no
  motion. After ``start`` the first key press is the press that arms the source.

=========================  =========================================================
``w`` / up arrow            forward (axis 1 = +1)
``s`` / down arrow          backward (axis 1 = -1)
``a`` / left arrow          turn left, CCW (axis 0 = +1)
``d`` / right arrow         turn right (axis 0 = -1)
``W`` ``A`` ``S`` ``D``     the same with turbo (shift)
space                       deadman held, no motion
``r``                       start recording (button 2)
Enter                       save the run (button 3)
``x``                       discard the run (button 4)
``q``                       abort (button 5)
Ctrl-C                      SIGINT, as ever (the loop stops the robot)
=========================  =========================================================

Virtual numbering (the ``keyboard`` preset): axes 0 = yaw, 1 = linear, already in the
robot's sign convention (no inversion); buttons 0 deadman, 1 turbo, 2 start, 3 save,
4 discard, 5 abort.

The terminal is put in cbreak mode (no echo, no line buffering; signals still work) when
the descriptor is a tty, and restored on :meth:`close` (also registered with ``atexit``).
Reads use ``select`` with a zero timeout rather than ``O_NONBLOCK``, because stdin often
shares its open file description with stdout and a non-blocking stdout breaks ``print``.
End of file on the descriptor is :class:`~aopi_hw.teleop.devices.DeviceLost`.
"""

from __future__ import annotations

import atexit
import logging
import os
import select
import sys

from aopi_hw.teleop.devices import DeviceLost, InputEvent
from rmp_can.clock import Clock

log = logging.getLogger(__name__)

__all__ = ["KeyboardDevice", "KEY_AXIS_YAW", "KEY_AXIS_LINEAR", "KEY_BUTTONS", "TerminalKeys"]

KEY_AXIS_YAW, KEY_AXIS_LINEAR = 0, 1
KEY_BUTTONS = {"deadman": 0, "turbo": 1, "start": 2, "save": 3, "discard": 4, "abort": 5}

# key token -> (linear axis, yaw axis, turbo)
_MOTION: dict[str, tuple[float, float, bool]] = {
    "w": (1.0, 0.0, False), "s": (-1.0, 0.0, False),
    "a": (0.0, 1.0, False), "d": (0.0, -1.0, False),
    "W": (1.0, 0.0, True), "S": (-1.0, 0.0, True),
    "A": (0.0, 1.0, True), "D": (0.0, -1.0, True),
    "up": (1.0, 0.0, False), "down": (-1.0, 0.0, False),
    "left": (0.0, 1.0, False), "right": (0.0, -1.0, False),
    " ": (0.0, 0.0, False),
}
_EPISODE: dict[str, str] = {"r": "start", "R": "start", "\n": "save", "\r": "save",
                            "x": "discard", "X": "discard", "q": "abort", "Q": "abort"}
_ARROWS = {"A": "up", "B": "down", "C": "right", "D": "left"}


def _tokenise(buf: str) -> tuple[list[str], str]:
    """Split terminal input into key tokens; return the tokens and an incomplete tail."""
    out: list[str] = []
    i = 0
    while i < len(buf):
        c = buf[i]
        if c == "\x1b":
            if i + 1 >= len(buf) or (buf[i + 1] in "[O" and i + 2 >= len(buf)):
                return out, buf[i:]          # an escape sequence cut in two by the read
            if buf[i + 1] in "[O" and buf[i + 2] in _ARROWS:
                out.append(_ARROWS[buf[i + 2]])
                i += 3
                continue
            i += 1                           # some other escape: drop the ESC
            continue
        out.append(c)
        i += 1
    return out, ""


class TerminalKeys:
    """Keys typed on a terminal descriptor, read without blocking: the one seam to the
    terminal for the keyboard pad and the run's arm/stop keys.

    The descriptor (default stdin) is put in cbreak mode when it is a tty (and
    ``configure_tty``), and restored on :meth:`close` (also registered with ``atexit``).
    :meth:`read` returns the key tokens typed since the last call (arrows as ``up`` ...);
    end of file or a read error raises :class:`~aopi_hw.teleop.devices.DeviceLost`.
    """

    def __init__(self, fd: int | None = None, *, configure_tty: bool = True,
                 name: str = "keyboard") -> None:
        self.fd: int | None = sys.stdin.fileno() if fd is None else fd
        self.name = name
        self._saved_tty: list[int | list[bytes | int]] | None = None  # termios attributes
        self._tail = ""
        self._lost: DeviceLost | None = None
        if configure_tty and os.isatty(self.fd):
            import termios
            import tty
            self._saved_tty = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)
            atexit.register(self.close)
            log.info("%s: terminal in cbreak mode (restored on exit)", name)

    @staticmethod
    def available(fd: int | None = None) -> bool:
        """Whether ``fd`` (default stdin) is a terminal a person can type in."""
        try:
            return os.isatty(sys.stdin.fileno() if fd is None else fd)
        except (OSError, ValueError):
            return False

    def _lose(self, why: str, exc: BaseException | None = None) -> DeviceLost:
        self._lost = DeviceLost(f"{self.name} lost: {why}")
        if exc is not None:
            self._lost.__cause__ = exc
        log.warning("%s", self._lost)
        self.close()
        return self._lost

    def _read_available(self) -> str:
        if self._lost is not None:
            raise self._lost
        if self.fd is None:
            raise DeviceLost(f"{self.name} is closed")
        chunks: list[bytes] = []
        for _ in range(64):
            try:
                ready, _, _ = select.select([self.fd], [], [], 0)
            except (OSError, ValueError) as exc:
                raise self._lose(str(exc), exc) from exc
            if not ready:
                break
            try:
                data = os.read(self.fd, 1024)
            except BlockingIOError:
                break
            except OSError as exc:
                raise self._lose(str(exc), exc) from exc
            if not data:
                raise self._lose("end of input")
            chunks.append(data)
        return b"".join(chunks).decode("utf-8", errors="ignore")

    def read(self) -> list[str]:
        """The key tokens typed since the last read (never blocks)."""
        tokens, self._tail = _tokenise(self._tail + self._read_available())
        return tokens

    def close(self) -> None:
        """Restore the terminal (idempotent). The descriptor itself is not closed."""
        if self._saved_tty is not None and self.fd is not None:
            import termios
            try:
                termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved_tty)
            except (OSError, termios.error):
                log.debug("could not restore the terminal", exc_info=True)
            self._saved_tty = None
            atexit.unregister(self.close)
        self.fd = None


class KeyboardDevice:
    """Keys of the terminal on ``fd`` (default stdin) as a virtual pad (module docstring).

    ``first_hold_s``: how long a new key counts as held without a repeat (bridges the
    terminal's repeat delay; set your repeat delay below it, e.g. ``xset r rate 250 30``).
    ``hold_s``: how long after each repeat (the teleop input timeout, default 0.25 s).
    ``configure_tty``: put a tty in cbreak mode (tests pass a pipe, which is not a tty).
    """

    num_axes: int | None = 2
    num_buttons: int | None = len(KEY_BUTTONS)

    def __init__(self, *, clock: Clock, fd: int | None = None, first_hold_s: float = 0.5,
                 hold_s: float = 0.25, configure_tty: bool = True) -> None:
        if not (hold_s > 0 and first_hold_s >= hold_s):
            raise ValueError(f"need 0 < hold_s <= first_hold_s, got {hold_s}, {first_hold_s}")
        self._clock = clock
        self._keys = TerminalKeys(fd, configure_tty=configure_tty)
        self.path: str | None = None
        self.name = "keyboard"
        self.first_hold_s, self.hold_s = float(first_hold_s), float(hold_s)
        self._key: str | None = None
        self._deadline_s = 0.0
        self._axes = [0.0, 0.0]             # yaw, linear
        self._deadman = False
        self._turbo = False
        self.last_alive_s: float | None = clock.now()

    # --- state -> events -------------------------------------------------------------------

    def _set(self, out: list[InputEvent], now: float, yaw: float, linear: float,
             deadman: bool, turbo: bool) -> None:
        for idx, v in ((KEY_AXIS_YAW, yaw), (KEY_AXIS_LINEAR, linear)):
            if self._axes[idx] != v:
                self._axes[idx] = v
                out.append(InputEvent("axis", idx, v, now))
        if deadman != self._deadman:
            self._deadman = deadman
            out.append(InputEvent("button", KEY_BUTTONS["deadman"], float(deadman), now))
        if turbo != self._turbo:
            self._turbo = turbo
            out.append(InputEvent("button", KEY_BUTTONS["turbo"], float(turbo), now))

    def poll(self) -> list[InputEvent]:
        """Read the keys typed since the last poll and expire a key whose repeats stopped."""
        tokens = self._keys.read()
        now = self._clock.now()
        self.last_alive_s = now
        out: list[InputEvent] = []
        for tok in tokens:
            if tok in _MOTION:
                linear, yaw, turbo = _MOTION[tok]
                repeat = tok == self._key and self._deadman
                self._deadline_s = now + (self.hold_s if repeat else self.first_hold_s)
                self._key = tok
                self._set(out, now, yaw, linear, True, turbo)
            elif tok in _EPISODE:
                b = KEY_BUTTONS[_EPISODE[tok]]
                out.append(InputEvent("button", b, 1.0, now))
                out.append(InputEvent("button", b, 0.0, now))
            else:
                log.debug("keyboard: ignoring key %r", tok)
        if self._deadman and now > self._deadline_s:
            self._key = None
            self._set(out, now, 0.0, 0.0, False, False)
        return out

    def close(self) -> None:
        """Restore the terminal (idempotent). The descriptor itself is not closed."""
        self._keys.close()

    def __enter__(self) -> KeyboardDevice:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
