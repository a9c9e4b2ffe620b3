"""One episode: a source drives the robot to a goal through the control loop, and every tick
is recorded in the dataset as the paper records it.

What is stored per tick (``points``): the observation relative to the goal (from the
robot's own odometry), the *learning target* action, the pose, the commanded action (after
the safety layer) and the action measured from the wheel encoders, plus an audit record.
The learning target is, as in the paper:

- for a demonstration: the action sampled from the wheel encoders (section IV-A: "The robot
  samples these values from wheel encoders at 30 Hz");
- for a policy execution: the action the policy chose, a_t = pi(z_t) (Fig. 2, line 06),
  which advice-operators later correct.

A run ends as ``complete`` unless the source discarded it (``discarded``), a latched safety
stop ended it (``safety_stop``: E-stop, motors off, stale, stalled or implausible data), or
it was aborted (teacher abort, stop request, overrun, source error, lost pad or bus:
``aborted``).

Success (the paper, section IV-C: "the learner executes until achieving goal state", and
then e_xy < 1 m, e_theta < pi/2) is judged strictly: :attr:`EpisodeResult.success` needs
the run to have *ended at rest by its source* (``stopped`` or ``goal_reached``) inside the
bounds; a run still moving at the time limit fails wherever it happens to be.
:attr:`EpisodeResult.end_pose_success` is the lenient end-pose-only rule, reported beside it.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

from aopi_hw.control.loop import (
    ActionSource,
    ControlLoop,
    LoopHealth,
    RunResult,
    TerminationRules,
    TickRecord,
)
from aopi_hw.control.session import Session
from aopi_hw.learning.observation import pose_errors
from aopi_hw.store.dataset import Dataset, RunRecorder
from aopi_hw.store.ending import EndReason, RunEnd, RunStatus
from aopi_hw.store.records import RunKind, Teacher
from rmp_can.limits import MotionLimits

log = logging.getLogger(__name__)

#: Ticks per commit of a lockstep simulated run (one simulated second at 30 Hz). A robot's
#: run commits every tick (a crash loses nothing); a crashed simulation is re-run from its
#: seed, and one commit per tick was a third of a simulated execution's cost.
LOCKSTEP_COMMIT_TICKS = 30

#: The paper's success rule (section IV-C): e_xy < 1.0 m and e_theta < pi/2.
SUCCESS_POSITION_M = 1.0
SUCCESS_HEADING_RAD = math.pi / 2


@dataclass(frozen=True, slots=True)
class EpisodeResult:
    run_id: int | None
    status: RunStatus
    result: RunResult
    final_pose: tuple[float, float, float]      # ground truth in simulation, else odometry
    odometry_pose: tuple[float, float, float]
    source: str
    points_stored: int | None = None            # points the dataset holds for the run

    @property
    def position_error_m(self) -> float:
        return pose_errors(self.result.goal, self.final_pose)[0]

    @property
    def heading_error_rad(self) -> float:
        return pose_errors(self.result.goal, self.final_pose)[1]

    @property
    def end(self) -> RunEnd:
        return self.result.end

    @property
    def end_pose_success(self) -> bool:
        """The lenient rule: the final pose is inside the bounds, however the run ended."""
        return (self.position_error_m < SUCCESS_POSITION_M
                and self.heading_error_rad < SUCCESS_HEADING_RAD)

    @property
    def success(self) -> bool:
        """The strict rule: ended at rest by its source, and the final pose inside the bounds."""
        return self.result.end.at_rest and self.end_pose_success

    def to_dict(self) -> dict[str, object]:
        return {
            "run_id": self.run_id, "status": self.status, "source": self.source,
            "reason": self.result.reason, "end_reason": self.result.end.reason.value,
            "end_detail": self.result.end.detail, "ticks": self.result.ticks,
            "duration_s": round(self.result.duration_s, 4),
            "goal": list(self.result.goal), "final_pose": list(self.final_pose),
            "odometry_pose": list(self.odometry_pose),
            "position_error_m": self.position_error_m, "heading_error_rad": self.heading_error_rad,
            "success": self.success, "end_pose_success": self.end_pose_success,
            "points_stored": self.points_stored,
            "loop": self.result.health,
        }


#: Source-done details that abort a run (anything else the source ends is complete).
_ABORTING_DETAILS = frozenset({"abort", "device_lost"})
_ABORTING_REASONS = frozenset({EndReason.STOP_REQUESTED, EndReason.OVERRUN,
                               EndReason.SOURCE_ERROR, EndReason.TRANSPORT_ERROR})


def status_for(end: RunEnd) -> RunStatus:
    """The dataset status of a run that ended so."""
    if end.reason is EndReason.SAFETY_STOP:
        return RunStatus.SAFETY_STOP
    if end.reason is EndReason.SOURCE_DONE:
        if end.detail == "discard":
            return RunStatus.DISCARDED
        return RunStatus.ABORTED if end.detail in _ABORTING_DETAILS else RunStatus.COMPLETE
    return RunStatus.ABORTED if end.reason in _ABORTING_REASONS else RunStatus.COMPLETE


def run_episode(session: Session, source: ActionSource, goal: tuple[float, float, float], *,
                dataset: Dataset | None = None, teacher: Teacher | None = None,
                rules: TerminationRules | None = None, limits: MotionLimits | None = None,
                period_s: float = 1.0 / 30.0, meta: dict[str, object] | None = None,
                on_status: Callable[[TickRecord, LoopHealth], None] | None = None,
                on_loop: Callable[[ControlLoop], None] | None = None,
                on_recorder: Callable[[RunRecorder], None] | None = None,
                record_if: Callable[[TickRecord], bool] | None = None,
                on_tick: Callable[[TickRecord], None] | None = None,
                commit_every: int | str | None = "auto") -> EpisodeResult:
    """Run ``source`` to ``goal`` on ``session``; record into ``dataset`` when given.
    ``record_if``: store only the ticks it accepts (teleop: from the pad's start button).
    ``on_tick``: called with every tick after it was recorded (a live path, a plot).
    ``commit_every``: ticks per commit; ``"auto"``: every tick, except
    :data:`LOCKSTEP_COMMIT_TICKS` in a lockstep simulation; None: once, at the run's end."""
    if commit_every == "auto":
        commit_every = LOCKSTEP_COMMIT_TICKS if session.lockstep else 1
    elif commit_every is not None and not isinstance(commit_every, int):
        raise ValueError(f"commit_every must be 'auto', an int or None, got {commit_every!r}")
    kind = cast(RunKind, getattr(source, "kind", "execution"))  # teleop, teacher: demonstration
    state = session.driver.poll()
    start = (float(state.x_m), float(state.y_m), float(state.theta_rad))
    recorder: RunRecorder | None = None
    if dataset is not None:
        meta = dict(meta or {})
        # where the raw frames of this run are, and the clock time its t_s = 0 is at, so an
        # export can put the raw CAN log on the run's time line
        meta.setdefault("clock_start_s", float(session.clock.now()))
        meta.setdefault("wall_start_s", time.time())
        if session.can_log:
            meta.setdefault("can_log", os.path.abspath(session.can_log))
            # lockstep logs carry the emulator's time line; every other log the wall clock
            meta.setdefault("can_log_timebase", "clock" if session.lockstep else "wall")
        # the policy and the synthetic teacher are named as teachers; other sources pass one
        recorder = dataset.begin_run(kind, teacher or cast(Teacher, source.name), goal,
                                     start, session.model, meta=meta, commit_every=commit_every)
    demo = kind == "demonstration"
    if recorder is not None and on_recorder is not None:
        on_recorder(recorder)

    def record(rec: TickRecord) -> None:
        if on_tick is not None:
            on_tick(rec)
        if recorder is None or (record_if is not None and not record_if(rec)):
            return
        action = rec.measured if demo else rec.source_action
        extra: dict[str, object] = {"late_ms": round(rec.lateness_s * 1e3, 3), "missed": rec.missed,
                 "safety": rec.safety_reason, "stale": rec.stale}
        if rec.extra:
            extra.update(rec.extra)
        if session.ground_truth is not None:
            extra["true_pose"] = [round(v, 6) for v in session.ground_truth()]
        recorder.append(rec.t_s, rec.observation, action, rec.pose, rec.commanded,
                        rec.measured, extra)

    loop = ControlLoop(session.driver, source, goal, clock=session.clock, period_s=period_s,
                       limits=limits if limits is not None else session.limits,
                       termination=rules, on_tick=record, on_status=on_status,
                       track_m=session.track_m)
    keys = session.keys
    if keys is not None:  # the operator's stop key, read each tick
        from aopi_hw.control.arming import KeyStop
        loop.source = KeyStop(loop.source, keys, loop.request_stop)
    if on_loop is not None:
        on_loop(loop)
    status = RunStatus.ABORTED
    ep: EpisodeResult | None = None
    try:
        result = loop.run()
        status = status_for(result.end)
        odo = result.final_pose
        final = session.ground_truth() if session.ground_truth is not None else odo
        ep = EpisodeResult(recorder.run_id if recorder else None, status, result, final, odo,
                           getattr(source, "name", "?"), getattr(recorder, "n_points", None))
    finally:
        if recorder is not None:
            if ep is None:
                recorder.finish(status)
            else:
                recorder.finish(status, end=result.end, final_pose=ep.final_pose,
                                final_pose_source="odometry" if session.ground_truth is None
                                else "ground_truth", position_error_m=ep.position_error_m,
                                heading_error_rad=ep.heading_error_rad, success=ep.success,
                                end_pose_success=ep.end_pose_success)
    log.info("episode %s: %s, %s", ep.run_id if ep.run_id is not None else "-", status,
             result.reason)
    return ep
