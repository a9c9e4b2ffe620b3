"""The live status line (pure formatting) and its in-place redraw."""

import io
import math
from types import SimpleNamespace

import numpy as np

from aopi_hw.loop import LoopHealth, TickRecord
from aopi_hw.teleop.status_line import StatusLine, format_status


def rec(**kw):
    base = dict(index=3, t_s=12.34, lateness_s=0.0, work_s=0.001, missed=0,
                observation=np.array([2.25, 0.1, math.radians(-12.0)]), pose=(0.0, 0.0, 0.0),
                source_action=(0.4, 0.0), commanded=(0.4, 0.0), measured=(0.42, -0.1),
                safety_reason=None, stale=False,
                extra={"enabled": True, "deadman": True, "recording": True, "turbo": False,
                       "stale": False, "device_lost": False})
    base.update(kw)
    return TickRecord(**base)


def test_fields():
    line = format_status(rec(), LoopHealth(), points_recorded=120)
    assert line == ("t   12.3 s | v +0.42 m/s  w -0.10 rad/s | goal 1.50 m  heading  -12.0 deg"
                    " | 120 pts | DRIVE REC | loop ok missed 0")


def test_flags_and_health():
    h = LoopHealth(missed_ticks=4, stale_ticks=2)
    line = format_status(rec(stale=True, safety_reason="stale_state",
                             extra={"enabled": False, "deadman": True, "recording": False,
                                    "stale": True, "device_lost": False}), h)
    assert "INPUT STALE deadman: re-press not recording (start)" in line
    assert line.endswith("loop missed 4, stale 2, ROBOT STATE STALE, safety: stale_state")
    assert "PAD LOST" in format_status(rec(extra={"device_lost": True}))


def test_without_teleop_extra_or_health():
    line = format_status(SimpleNamespace(t_s=1.0, observation=[0.0, 0.0, 0.0],
                                         measured=(0.0, 0.0), missed=2))
    assert "goal 0.00 m" in line and line.endswith("loop missed 2")


def test_redraw_in_place():
    out = io.StringIO()
    s = StatusLine(out, points=lambda: 7)
    s(rec(), LoopHealth())
    s(rec(extra={}), LoopHealth())
    s.finish()
    first, second = out.getvalue().split("\r")[1:]
    assert "7 pts" in first and second.endswith(" \n")
    assert len(second.rstrip("\n")) == len(first)      # padded over the longer old line
