"""A one-line live status for teaching: speed, distance and heading error to the goal,
points recorded, teleop state and loop health.

:func:`format_status` is pure (a :class:`~aopi_hw.loop.TickRecord`-like object in, a string
out); :class:`StatusLine` is the ``on_status`` callback that redraws it in place on a
terminal stream (``\\r``, padded to the previous width).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TextIO

__all__ = ["format_status", "StatusLine"]


def _f(x: Any, default: float = math.nan) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return default


def format_status(rec: Any, health: Any = None, *, points_recorded: int | None = None) -> str:
    """The status line for one tick record.

    ``rec`` needs ``t_s``, ``observation`` (z0 = squared distance m^2, z1 = bearing rad,
    z2 = heading error rad), ``measured`` (m/s, rad/s) and optionally ``missed``, ``stale``,
    ``safety_reason``, ``extra`` (the teleop source's: ``deadman``, ``enabled``,
    ``recording``, ``stale``, ``device_lost``, ``turbo``). ``health``: a
    :class:`~aopi_hw.loop.LoopHealth`-like object (``missed_ticks``, ``stale_ticks``).
    """
    z = getattr(rec, "observation", None)
    dist_m = math.sqrt(max(_f(z[0]), 0.0)) if z is not None and len(z) > 0 else math.nan
    head_deg = math.degrees(_f(z[2])) if z is not None and len(z) > 2 else math.nan
    v, w = (getattr(rec, "measured", None) or (math.nan, math.nan))[:2]
    parts = [f"t {_f(getattr(rec, 't_s', 0.0)):6.1f} s",
             f"v {_f(v):+.2f} m/s  w {_f(w):+.2f} rad/s",
             f"goal {dist_m:.2f} m  heading {head_deg:+6.1f} deg"]
    if points_recorded is not None:
        parts.append(f"{points_recorded} pts")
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
        flags.append("REC" if extra["recording"] else "not recording (start)")
    if flags:
        parts.append(" ".join(flags))
    missed = getattr(health, "missed_ticks", None)
    if missed is None:
        missed = getattr(rec, "missed", 0)
    stale_ticks = getattr(health, "stale_ticks", None)
    health_bits = [f"missed {missed}"]
    if stale_ticks:
        health_bits.append(f"stale {stale_ticks}")
    if getattr(rec, "stale", False):
        health_bits.append("ROBOT STATE STALE")
    reason = getattr(rec, "safety_reason", None)
    if reason and reason != "limited":
        health_bits.append(f"safety: {reason}")
    parts.append("loop " + ("ok " if not (missed or getattr(rec, "stale", False)) else "")
                 + ", ".join(health_bits))
    return " | ".join(parts)


class StatusLine:
    """``on_status`` callback: redraw :func:`format_status` in place on ``stream``.

    ``points``: returns the number of points recorded so far (e.g. the recorder's count).
    Call :meth:`finish` at the end to move to a fresh line.
    """

    def __init__(self, stream: TextIO, points: Callable[[], int] | None = None) -> None:
        self.stream, self.points = stream, points
        self._width = 0

    def __call__(self, rec: Any, health: Any = None) -> None:
        line = format_status(rec, health,
                             points_recorded=self.points() if self.points else None)
        pad = max(0, self._width - len(line))
        self._width = len(line)
        self.stream.write("\r" + line + " " * pad)
        self.stream.flush()

    def finish(self) -> None:
        if self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0
