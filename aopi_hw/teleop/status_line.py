"""The one-line live status of a run or a demonstration: time, pose, speeds, distance and
heading error to the goal, safety state, points stored, loop health, and the keys.

:func:`format_status` is pure (a :class:`~aopi_hw.control.loop.TickRecord`-like object in, a string
out) and fits the line to a width (80 columns works): fields are dropped from the least
important up, never cut mid-way. :class:`StatusLine` is the ``on_status`` callback that
redraws it in place on a terminal stream (``\\r``, padded to the previous width), sized to
the terminal.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable
from typing import TYPE_CHECKING, TextIO

from rmp_can.angles import wrap

if TYPE_CHECKING:
    from _typeshed import ConvertibleToFloat

__all__ = ["format_status", "safety_text", "StatusLine"]

#: The deadman/teleop stop reasons of a source that was never armed.
_IDLE_REASONS = {"stop_requested:source:deadman_released", "stop_requested:source:not_armed"}


def _f(x: ConvertibleToFloat, default: float = math.nan) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return default


def safety_text(rec: object, *, armed_seen: bool = True) -> str:
    """The safety state in a few words: ``ok``, ``not armed``, ``STOP estop`` ..."""
    reason: str | None = getattr(rec, "safety_reason", None)
    if not reason or reason == "limited":
        return "ok"
    if reason in _IDLE_REASONS and not armed_seen:
        return "not armed"
    if reason.startswith("stop_requested:source:"):
        return "stop: " + reason.rsplit(":", 1)[1].replace("_", " ")
    if reason.startswith("stop_requested:"):
        return "stop: " + reason.split(":", 1)[1].replace("_", " ")
    return "STOP " + reason


def format_status(rec: object, health: object = None, *, points_stored: int | None = None,
                  width: int = 80, keys: str | None = None, armed_seen: bool = True,
                  banner: str | None = None) -> str:
    """The status line for one tick record, at most ``width`` characters.

    ``rec`` needs ``t_s``, ``observation`` (z0 = squared distance m^2, z1 = bearing rad,
    z2 = heading error rad), ``measured`` (m/s, rad/s), and optionally ``pose``, ``missed``,
    ``stale``, ``safety_reason``, ``extra`` (the teleop source's ``deadman``, ``enabled``,
    ``recording``, ``stale``, ``device_lost``, ``turbo``). ``health``: a
    :class:`~aopi_hw.control.loop.LoopHealth`-like object. ``points_stored``: the run's stored point
    count. ``keys``: the key help (kept whenever it fits). ``banner``: a leading word such as
    ``ARMED`` or ``NOT ARMED``. Reading: ``12.3s | (x,y,theta) m,m,rad | v m/s w rad/s |
    d= distance to the goal, h= heading error | safety | ...``. ``armed_seen``: False while a
    teleop source was never enabled (its deadman stop then reads "not armed").
    """
    z = getattr(rec, "observation", None)
    dist_m = math.sqrt(max(_f(z[0]), 0.0)) if z is not None and len(z) > 0 else math.nan
    head_deg = math.degrees(_f(z[2])) if z is not None and len(z) > 2 else math.nan
    v, w = (getattr(rec, "measured", None) or (math.nan, math.nan))[:2]
    pose = getattr(rec, "pose", None)
    extra = getattr(rec, "extra", None) or {}
    flags = []
    if extra.get("device_lost"):
        flags.append("PAD LOST")
    elif extra.get("stale"):
        flags.append("INPUT STALE")
    if "enabled" in extra:
        flags.append("DRIVE" + ("+TURBO" if extra.get("turbo") else "") if extra["enabled"]
                     else ("deadman: re-press" if extra.get("deadman") else "deadman off"))
    if "recording" in extra:
        flags.append("REC" if extra["recording"] else "not rec")
    missed = getattr(health, "missed_ticks", None)
    if missed is None:
        missed = getattr(rec, "missed", 0)
    stale_ticks = getattr(health, "stale_ticks", 0) or 0
    healthy = not (missed or stale_ticks or getattr(rec, "stale", False))
    loop = "loop ok" if healthy else (
        f"loop missed {missed}" + (f" stale {stale_ticks}" if stale_ticks else ""))
    # (priority, text): lower numbers survive a narrow terminal
    fields: list[tuple[int, str]] = []
    if banner:
        fields.append((0, banner))
    fields.append((1, f"{_f(getattr(rec, 't_s', 0.0)):5.1f}s"))
    if pose is not None and len(pose) >= 3:
        fields.append((5, f"({_f(pose[0]):.2f},{_f(pose[1]):.2f},{wrap(_f(pose[2])):.2f})"))
    fields.append((3, f"v{_f(v):+.2f} w{_f(w):+.2f}"))
    fields.append((2, f"d={dist_m:.2f}m h={head_deg:+.0f}deg"))
    fields.append((0, safety_text(rec, armed_seen=armed_seen)))
    if flags:
        fields.append((1, " ".join(flags)))
    if points_stored is not None:
        fields.append((4, f"{points_stored} pts"))
    fields.append((7 if healthy else 3, loop))
    if keys:
        fields.append((2, keys))
    sep = " | "
    kept = list(fields)
    while kept and len(sep.join(t for _, t in kept)) > width:
        worst = max(range(len(kept)), key=lambda i: (kept[i][0], i))
        if kept[worst][0] == 0 and all(p == 0 for p, _ in kept):
            break
        del kept[worst]
    line = sep.join(t for _, t in kept)
    return line if len(line) <= width else line[:width - 1] + "~"


class StatusLine:
    """``on_status`` callback: redraw :func:`format_status` in place on ``stream``.

    ``points``: returns the number of points stored so far (the recorder's count).
    ``keys``/``banner``: passed to :func:`format_status` (a callable is called each time).
    ``width``: fixed width, default the terminal's (80 when unknown). Call :meth:`finish`
    at the end to move to a fresh line.
    """

    def __init__(self, stream: TextIO, points: Callable[[], int | None] | None = None, *,
                 keys: str | None = None, banner: Callable[[], str | None] | str | None = None,
                 width: int | None = None) -> None:
        self.stream, self.points = stream, points
        self.keys, self.banner, self.fixed_width = keys, banner, width
        self._width = 0
        self.armed_seen = False
        self.last: str = ""

    def _columns(self) -> int:
        if self.fixed_width is not None:
            return self.fixed_width
        return max(20, shutil.get_terminal_size((80, 24)).columns - 1)

    def __call__(self, rec: object, health: object = None) -> None:
        extra = getattr(rec, "extra", None) or {}
        if extra.get("enabled"):
            self.armed_seen = True
        banner = self.banner() if callable(self.banner) else self.banner
        line = format_status(rec, health,
                             points_stored=self.points() if self.points else None,
                             width=self._columns(), keys=self.keys,
                             armed_seen=self.armed_seen or "enabled" not in extra,
                             banner=banner)
        self.last = line
        pad = max(0, self._width - len(line))
        self._width = len(line)
        self.stream.write("\r" + line + " " * pad)
        self.stream.flush()

    def message(self, text: str) -> None:
        """Print a line of its own (e.g. a safety stop) without garbling the status line."""
        if self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self._width = 0
        self.stream.write(text + "\n")
        self.stream.flush()

    def finish(self) -> None:
        if self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0
