"""The strict success rule on constructed runs, in the records and through the emulator.

Strict: the run *ended at rest* by its source (stopped / goal_reached) with e_xy < 1 m and
e_theta < pi/2. A run still moving at the time limit fails wherever it is; the end-pose rule
(bounds only) is reported beside it as ``end_pose_success``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aopi_hw.control.episode import EpisodeResult
from aopi_hw.control.loop import RunResult, TerminationRules
from aopi_hw.control.session import open_sim
from aopi_hw.experiment.evaluation import EXECUTION_RULES, Evaluation, evaluate_policy
from aopi_hw.store.ending import EndReason, RunEnd

GOAL = (2.0, -1.0, 0.5)


def _episode(reason: EndReason, final: tuple[float, float, float]) -> EpisodeResult:
    res = RunResult(RunEnd(reason), 300, 10.0, final, GOAL, {})
    return EpisodeResult(1, "complete", res, final, final, "policy")


INSIDE = (2.5, -1.2, 0.5 + 1.2)      # 0.54 m and 1.2 rad off: inside the bounds
OUTSIDE = (3.2, -1.0, 0.5)           # 1.2 m off


@pytest.mark.parametrize("reason, final, strict, pose", [
    (EndReason.STOPPED, INSIDE, True, True),
    (EndReason.GOAL_REACHED, INSIDE, True, True),
    (EndReason.STOPPED, OUTSIDE, False, False),
    (EndReason.TIMEOUT, INSIDE, False, True),           # still moving at the limit: failed
    (EndReason.SAFETY_STOP, INSIDE, False, True),       # the safety layer stopped it
    (EndReason.STOP_REQUESTED, INSIDE, False, True),
    (EndReason.STOPPED, (2.0, -1.0, 0.5 + 1.6), False, False),   # heading 1.6 > pi/2
])
def test_strict_rule_on_constructed_runs(reason, final, strict, pose) -> None:
    ep = _episode(reason, final)
    assert ep.success is strict and ep.end_pose_success is pose
    d = ep.to_dict()
    assert d["success"] is strict and d["end_pose_success"] is pose


def test_evaluation_reports_both_rules_side_by_side() -> None:
    ev = Evaluation([_episode(EndReason.STOPPED, INSIDE), _episode(EndReason.STOPPED, OUTSIDE),
                     _episode(EndReason.TIMEOUT, INSIDE)])
    d = ev.to_dict()
    assert d["success_rate"] == pytest.approx(1 / 3)
    assert d["end_pose_success_rate"] == pytest.approx(2 / 3)
    table = ev.table()
    assert "success 33%" in table and "end-pose rule 67%" in table
    assert [g["success"] for g in d["goals"]] == [True, False, False]


class _Scripted:
    """A policy stand-in (``predict_flagged``) driven by the observation and a tick count."""

    def __init__(self, fn) -> None:
        self.fn, self.k = fn, 0

    def predict_flagged(self, z):
        self.k += 1
        return np.asarray(self.fn(np.asarray(z), self.k), dtype=float), False


def _toward_then(after):
    """Drive towards the goal at 0.25 m/s until within 0.25 m, then ``after(k)``."""
    def fn(z, k):
        if z[0] > 0.25 ** 2:
            return (0.25 * math.cos(z[1]), 1.2 * z[1])
        return after(k)
    return fn


def _run(policy, goal, timeout_s=EXECUTION_RULES.timeout_s):
    rules = TerminationRules(timeout_s=timeout_s, stopped_ticks=EXECUTION_RULES.stopped_ticks,
                             start_grace_s=EXECUTION_RULES.start_grace_s)
    ev = evaluate_policy(policy, np.array([goal]), lambda i: open_sim(seed=5 + i), rules=rules)
    return ev.episodes[0]


def test_through_the_emulator_stopped_inside_succeeds() -> None:
    ep = _run(_Scripted(_toward_then(lambda k: (0.0, 0.0))), (1.5, 0.0, 0.0))
    assert ep.result.end.reason is EndReason.STOPPED
    assert ep.success and ep.end_pose_success


def test_through_the_emulator_stopped_outside_fails() -> None:
    ep = _run(_Scripted(lambda z, k: (0.0, 0.0)), (2.0, 0.0, 0.0))  # never moves
    assert ep.result.end.reason is EndReason.STOPPED
    assert not ep.success and not ep.end_pose_success


def test_through_the_emulator_timeout_inside_the_bounds_fails() -> None:
    # arrives, then wiggles on the spot (never at rest) until the time limit
    wiggle = _Scripted(_toward_then(lambda k: (0.0, 0.3 if (k // 10) % 2 else -0.3)))
    ep = _run(wiggle, (1.5, 0.0, 0.0), timeout_s=15.0)
    assert ep.result.end.reason is EndReason.TIMEOUT
    assert ep.end_pose_success, "the pose was inside the bounds at the limit"
    assert not ep.success, "a run still moving at the time limit must fail"


def test_creeping_is_not_at_rest() -> None:
    # 3 cm/s is above the at-rest threshold (2 cm/s): the run is still moving at the limit
    ep = _run(_Scripted(_toward_then(lambda k: (0.03, 0.0))), (1.5, 0.0, 0.0), timeout_s=12.0)
    assert ep.result.end.reason is EndReason.TIMEOUT and not ep.success
