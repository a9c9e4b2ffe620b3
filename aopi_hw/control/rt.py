"""Optional real-time setup for the control process, each step applied or refused, logged,
never fatal: SCHED_FIFO priority, mlockall, gc.freeze (and a higher gen-0 threshold),
CPU affinity. On a robot laptop, give the user rtprio and memlock limits
(``deploy/limits.d-aopi.conf``); without them every step is refused politely."""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import logging
import os
from dataclasses import dataclass

log = logging.getLogger(__name__)

MCL_CURRENT, MCL_FUTURE = 1, 2


@dataclass(frozen=True, slots=True)
class RTStep:
    name: str
    applied: bool
    detail: str


def _fifo(priority: int) -> RTStep:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return RTStep("sched_fifo", True, f"SCHED_FIFO priority {priority}")
    except (AttributeError, OSError) as exc:
        return RTStep("sched_fifo", False, f"refused ({exc}); raise `ulimit -r` / rtprio")


def _mlockall() -> RTStep:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            return RTStep("mlockall", False, f"refused ({os.strerror(err)}); raise memlock limit")
        return RTStep("mlockall", True, "memory locked (current and future)")
    except (OSError, AttributeError) as exc:
        return RTStep("mlockall", False, f"unavailable ({exc})")


def _gc() -> RTStep:
    gc.collect()
    gc.freeze()
    gen0, g1, g2 = gc.get_threshold()
    gc.set_threshold(max(gen0, 50_000), g1, g2)
    return RTStep("gc_freeze", True, "existing objects frozen; gen-0 threshold 50000")


def _affinity(cpus: set[int]) -> RTStep:
    try:
        os.sched_setaffinity(0, cpus)
        return RTStep("cpu_affinity", True, f"pinned to CPUs {sorted(cpus)}")
    except (AttributeError, OSError, ValueError) as exc:
        return RTStep("cpu_affinity", False, f"refused ({exc})")


def apply_realtime(*, priority: int | None = 50, lock_memory: bool = True,
                   freeze_gc: bool = True, cpus: set[int] | None = None) -> list[RTStep]:
    """Apply what is permitted; returns (and logs) each step's outcome."""
    steps: list[RTStep] = []
    if freeze_gc:
        steps.append(_gc())
    if lock_memory:
        steps.append(_mlockall())
    if cpus:
        steps.append(_affinity(cpus))
    if priority is not None:
        steps.append(_fifo(priority))
    for s in steps:
        (log.info if s.applied else log.warning)("real-time %s: %s", s.name, s.detail)
    return steps
