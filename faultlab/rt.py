"""The far side's scheduling on a shared machine.

The pty rigs emulate the robot on the same (often loaded, 2-core) machine as the host. A
real robot has its own processor: its status stream never pauses because the host's
machine is busy. So the robot's side (the emulator process, the relay thread, a
hand-written robot thread) runs SCHED_FIFO where permitted, and a run in which the robot's
side still paused (its recorded stream shows a gap the real robot cannot have) is void:
:func:`stream_gap_s` measures it from the far side's own timestamps. The host runs at the
priority a user gives it.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence

log = logging.getLogger(__name__)

#: SCHED_FIFO priority of the far side (below the host's ``--rt`` default of 50).
FAR_SIDE_PRIORITY = 20
#: A gap in the far side's own status stream longer than this voids a real-time run: the
#: host latches once a message is 100 ms old and a cycle waits up to 43 ms to be read.
VOID_GAP_S = 0.05


def promote_thread(priority: int = FAR_SIDE_PRIORITY) -> bool:
    """SCHED_FIFO for the calling thread, if permitted. Returns whether it was applied."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (AttributeError, OSError) as exc:
        log.debug("far side stays SCHED_OTHER: %s", exc)
        return False


def promote_process(pid: int, priority: int = FAR_SIDE_PRIORITY) -> bool:
    """SCHED_FIFO for every thread of process ``pid``, if permitted."""
    ok = True
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        tids = [pid]
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except (AttributeError, OSError) as exc:
            log.debug("thread %d stays SCHED_OTHER: %s", tid, exc)
            ok = False
    return ok


def stream_gap_s(times: Sequence[float], t_from: float, t_to: float) -> float:
    """The longest pause (s) between consecutive far-side timestamps within
    ``[t_from, t_to]`` (including from ``t_from`` to the first one)."""
    prev = t_from
    worst = 0.0
    for t in times:
        if t < t_from:
            continue
        if t > t_to:
            break
        worst = max(worst, t - prev)
        prev = t
    return worst
