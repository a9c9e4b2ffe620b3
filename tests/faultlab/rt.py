"""The far side's scheduling on a shared machine.

The pty rigs emulate the robot on the same (often loaded, 2-core) machine as the host. A
real robot has its own processor: its status stream never falls behind because the host's
machine is busy. So the robot's side (the emulator process, the relay thread, a
hand-written robot thread) runs SCHED_FIFO where permitted, each in a process apart from
the host's, and a failed run in which the
robot's side still fell behind its own clock (which a real robot cannot) is void:
:func:`stream_lag_s` measures it from the far side's own timestamps. The host runs at the
priority a user gives it.
"""

from __future__ import annotations

import bisect
import contextlib
import logging
import os
from collections.abc import Iterator, Sequence

log = logging.getLogger(__name__)

#: SCHED_FIFO priority of the far side, and of the host's loop in the rig (below the 50 of
#: ``aopi run --rt``, which the rig's host stands for).
FAR_SIDE_PRIORITY = 20
HOST_PRIORITY = 20
#: A far side this late behind its own clock voids a failed real-time run: the host
#: latches once the newest data are 100 ms old by the robot's clock, and a cycle waits up
#: to 10 ms for the next one plus up to a control period (33 ms) to be read.
VOID_LAG_S = 0.05


def promote_thread(priority: int = FAR_SIDE_PRIORITY) -> bool:
    """SCHED_FIFO for the calling thread, if permitted. Returns whether it was applied."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (AttributeError, OSError) as exc:
        log.debug("far side stays SCHED_OTHER: %s", exc)
        return False


@contextlib.contextmanager
def host_thread_priority(priority: int = HOST_PRIORITY) -> Iterator[bool]:
    """SCHED_FIFO for the calling thread (the host's loop) while the block runs, as
    ``aopi run --rt`` sets it on a robot, then SCHED_OTHER again. The 0.25 s windows are a
    real-time property: on a machine this loaded, no host without real-time scheduling
    keeps them (its ticks wake 200 ms late), and the campaign judges the stack, not the
    load. Refused (no permission): the host runs as it is."""
    applied = promote_thread(priority)
    try:
        yield applied
    finally:
        if applied:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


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


def stream_lag_s(stream: Sequence[tuple[float, int]], t_from: float, t_to: float,
                 frame_s: float = 0.01) -> float:
    """How far (s) the far side fell behind its own clock within ``[t_from, t_to]``.

    ``stream``: ``(time, servo-frame counter)`` of each status cycle as the far side sent it
    (or the cable saw it). The counter is the robot's clock (10 ms a frame); ``time -
    counter * frame_s`` is constant for a punctual robot, so its excess over the minimum
    is how late the robot produced that cycle. A pause (no cycle at all) shows as the lag
    of the cycles that follow it; a robot that keeps producing late, catching up in bursts,
    shows too (its gaps alone would not)."""
    unwrapped: list[tuple[float, float]] = []
    prev: int | None = None
    acc = 0
    for t, servo in stream:
        if prev is not None:
            acc += (servo - prev) & 0xFFFF
        prev = servo
        unwrapped.append((t, t - acc * frame_s))
    offsets = [o for t, o in unwrapped if t <= t_to]
    if not offsets:
        return 0.0
    base = min(offsets)
    return max((o - base for t, o in unwrapped if t_from <= t <= t_to), default=0.0)


def delivery_lag_s(written: Sequence[tuple[float, int]], read: Sequence[tuple[float, int]],
                   t_from: float, t_to: float) -> float:
    """How late (s) the link between the far side and the host delivered bytes: the longest
    time by which bytes the far side had written were still not read at a host poll.

    ``written``: ``(time, bytes written to the host so far)`` on the far side; ``read``:
    ``(time, bytes read so far)`` at the end of each host poll. Content-blind (garbage is
    bytes too), so a fault that makes what arrives unusable does not look like a late link;
    only the kernel (or whatever carries the bytes) holding them back does. Counts are
    aligned at the first poll in ``[t_from, t_to]`` (what was in flight then is forgiven)."""
    polls = [(t, n) for t, n in read if t_from <= t <= t_to]
    if not polls or not written:
        return 0.0
    times = [t for t, _ in written]

    def written_by(t: float) -> int:
        i = bisect.bisect_right(times, t)
        return written[i - 1][1] if i else 0

    counts = [w for _, w in written]
    t0, n0 = polls[0]
    offset = written_by(t0) - n0
    worst = 0.0
    for t, n in polls[1:]:
        # the oldest write not yet read at this poll
        i = bisect.bisect_left(counts, n + offset + 1)
        if i < len(written) and written[i][0] < t:
            worst = max(worst, t - written[i][0])
    return worst
