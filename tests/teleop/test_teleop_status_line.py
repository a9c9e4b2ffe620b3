"""The live status line (pure formatting) and its in-place redraw."""

import io
import math
from types import SimpleNamespace

import numpy as np

from aopi_hw.control.loop import LoopHealth, TickRecord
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
    line = format_status(rec(pose=(1.234, -0.5, -8.5)), LoopHealth(), points_stored=120,
                         width=200, keys="space=stop")
    assert line == (" 12.3s | (1.23,-0.50,-2.22) | v+0.42 w-0.10 | d=1.50m h=-12deg | ok"
                    " | DRIVE REC | 120 pts | loop ok | space=stop")   # heading wrapped


def test_fits_80_columns_and_keeps_what_matters():
    h = LoopHealth(missed_ticks=4, stale_ticks=2)
    long = rec(pose=(12.345, -10.5, 3.0), safety_reason="sensor_fault",
               extra={"enabled": True, "deadman": True, "recording": True, "turbo": True,
                      "stale": False, "device_lost": False})
    for width in (80, 60, 40):
        line = format_status(long, h, points_stored=12345, width=width,
                             keys="[space] stop [q] quit", banner="ARMED")
        assert len(line) <= width, (width, line)
        assert line.startswith("ARMED") and "STOP sensor_fault" in line
    line80 = format_status(long, h, points_stored=12345, width=80, keys="[space] stop")
    assert "[space] stop" in line80 and "d=" in line80


def test_flags_and_health():
    h = LoopHealth(missed_ticks=4, stale_ticks=2)
    line = format_status(rec(stale=True, safety_reason="stale_state",
                             extra={"enabled": False, "deadman": True, "recording": False,
                                    "stale": True, "device_lost": False}), h, width=200)
    assert "INPUT STALE deadman: re-press not rec" in line
    assert "STOP stale_state" in line and line.endswith("loop missed 4 stale 2")
    assert "PAD LOST" in format_status(rec(extra={"device_lost": True}))


def test_not_armed_before_the_deadman_was_ever_pressed():
    out = io.StringIO()
    s = StatusLine(out, width=100)
    idle = dict(safety_reason="stop_requested:source:deadman_released",
                extra={"enabled": False, "deadman": False, "recording": False})
    s(rec(**idle))
    fields = [f.strip() for f in s.last.split("|")]
    assert "not armed" in fields and not any("stop" in f for f in fields)
    s(rec())                                             # the deadman pressed: driving
    s(rec(**idle))                                       # released after driving
    assert "stop: deadman released" in s.last


def test_without_teleop_extra_or_health():
    line = format_status(SimpleNamespace(t_s=1.0, observation=[0.0, 0.0, 0.0],
                                         measured=(0.0, 0.0), missed=2))
    assert "d=0.00m" in line and line.endswith("loop missed 2")


def test_redraw_in_place():
    out = io.StringIO()
    s = StatusLine(out, points=lambda: 7, width=200)
    s(rec(), LoopHealth())
    s(rec(extra={}), LoopHealth())
    s.finish()
    first, second = out.getvalue().split("\r")[1:]
    assert "7 pts" in first and second.endswith(" \n")
    assert len(second.rstrip("\n")) == len(first)      # padded over the longer old line
