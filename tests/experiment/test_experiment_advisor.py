"""The synthetic advisor: only the nine operators, only through the advising core, only
from what the terminal shows, deterministic from its seed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aopi_hw.advise.core import Advising
from aopi_hw.experiment.advisor import RULES, Advice, ExecutionView, SyntheticAdvisor, commit_review
from aopi_hw.learning.observation import observe_batch
from aopi_hw.learning.operators import OPERATORS
from aopi_hw.store.dataset import Dataset

GOAL = np.array([2.0, -1.0, -0.5])


def _view(path: np.ndarray, speeds: np.ndarray, goal: np.ndarray = GOAL, run_id: int = 1) -> ExecutionView:
    n = len(path)
    return ExecutionView(run_id, goal, np.arange(n) / 30.0, path, speeds)


def _drive(end: tuple[float, float, float], n: int = 120, still: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """A straight-ish drive from the origin to ``end``, then ``still`` points standing."""
    s = np.linspace(0.0, 1.0, n)
    path = np.column_stack([end[0] * s, end[1] * s, end[2] * s])
    speeds = np.column_stack([np.full(n, 0.3), np.full(n, 0.1)])
    path = np.vstack([path, np.repeat(path[-1:], still, axis=0)])
    speeds = np.vstack([speeds, np.zeros((still, 2))])
    return path, speeds


def test_good_execution_is_left_as_is() -> None:
    path, speeds = _drive((2.0, -1.0, -0.45))
    r = SyntheticAdvisor().review(_view(path, speeds))
    assert r.rule == "good" and not r.poor and r.advice == ()


def test_wrong_heading_at_the_goal_turns_towards_the_goal_heading() -> None:
    path, speeds = _drive((2.0, -1.0, 1.5))        # arrived pointing 2 rad off
    r = SyntheticAdvisor(jitter_points=0).review(_view(path, speeds))
    assert "wrong_heading" in r.rules and r.poor
    (a,) = [a for a in r.advice if a.rule == "wrong_heading"]
    assert a.op == 2 and a.param == "cw"            # goal heading -0.5 < 1.5: clockwise
    assert a.selection.end == len(path)


def test_went_elsewhere_resets_the_goal_on_the_final_approach_only() -> None:
    path, speeds = _drive((0.0, -3.0, -1.5), n=200)  # a smooth drive somewhere else
    r = SyntheticAdvisor(jitter_points=0).review(_view(path, speeds))
    assert "went_elsewhere" in r.rules
    (a,) = [a for a in r.advice if a.op == 0]
    # the 3 s before the stop and the stop itself: not the whole run
    assert a.param is None and (a.selection.start, a.selection.end) == (200 - 90, len(path))


def test_stopped_short_accelerates_the_last_moving_stretch() -> None:
    path, speeds = _drive((1.0, -0.5, -0.45))       # halfway along the line to the goal
    r = SyntheticAdvisor(jitter_points=0).review(_view(path, speeds))
    assert r.rule == "stopped_short"
    (a,) = r.advice
    assert a.op == 7 and a.param == "ac" and a.selection.end == 120


def test_passing_a_good_pose_says_stop_there() -> None:
    path, speeds = _drive((3.0, -1.5, -0.6), n=150)  # passes (2, -1, -0.4) and goes on
    r = SyntheticAdvisor(jitter_points=0).review(_view(path, speeds))
    assert r.rules[0] == "passed_good_pose"
    a = r.advice[0]
    assert a.op == 8
    assert np.hypot(*(path[a.selection.start, :2] - GOAL[:2])) < 0.3


def test_advice_outside_the_nine_is_refused() -> None:
    from aopi_hw.advise.core import Selection
    with pytest.raises(ValueError):
        Advice(9, None, Selection(0, 1), "x")


def test_rules_table_names_are_unique() -> None:
    assert len({r.name for r in RULES}) == len(RULES)


def test_a_run_no_operator_can_describe_is_poor_without_advice() -> None:
    # wandered far from the goal, never stopped, nothing in the table describes it
    n = 300
    path = np.column_stack([np.linspace(-3, -3.5, n), np.full(n, 3.0), np.full(n, 0.0)])
    speeds = np.column_stack([np.full(n, 0.05), np.zeros(n)])
    r = SyntheticAdvisor().review(_view(path, speeds))
    assert r.poor and r.rule == "no_operator_fits" and r.advice == ()


paths = st.integers(min_value=2, max_value=80).flatmap(lambda n: st.tuples(
    st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-math.pi, math.pi)),
             min_size=n, max_size=n),
    st.lists(st.tuples(st.floats(-1, 1), st.floats(-1.5, 1.5)), min_size=n, max_size=n),
    st.integers(0, 2**31)))


@settings(max_examples=150, deadline=None)
@given(paths)
def test_any_view_gives_only_the_nine_operators_on_valid_segments(case) -> None:
    p, s, seed = case
    view = _view(np.array(p, dtype=float), np.array(s, dtype=float))
    r = SyntheticAdvisor(seed=seed).review(view)
    for a in r.advice:
        assert a.op in OPERATORS and 0 <= a.op <= 8
        assert 0 <= a.selection.start < a.selection.end <= len(view)
    assert r.to_dict() == SyntheticAdvisor(seed=seed).review(view).to_dict()  # same seed, same say


def _dataset_with_execution(path, poses: np.ndarray, actions: np.ndarray) -> int:
    with Dataset.open(path) as ds:
        s = np.linspace(0.0, 1.0, 30)
        demo = np.column_stack([2.0 * s, -1.0 * s, -0.5 * s])
        rec = ds.begin_run("demonstration", "synthetic", tuple(GOAL), demo[0], "rmp200")
        z = observe_batch(demo, GOAL)
        rec.append_many([(k / 30.0, z[k], (0.3, -0.1), demo[k]) for k in range(30)])
        rec.finish("complete")
        rec = ds.begin_run("execution", "policy", tuple(GOAL), poses[0], "rmp200",
                           meta={"purpose": "practice"})
        z = observe_batch(poses, GOAL)
        rec.append_many([(k / 30.0, z[k], actions[k], poses[k]) for k in range(len(poses))])
        rec.finish("complete")
        return rec.run_id


@pytest.mark.parametrize("end", [(2.0, -1.0, 1.5), (0.0, -3.0, -1.5), (1.0, -0.5, -0.45)])
def test_advice_is_committed_through_the_advising_core(tmp_path, end) -> None:
    poses, actions = _drive(end)
    run_id = _dataset_with_execution(tmp_path / "d.db", poses, actions)
    advisor = SyntheticAdvisor(seed=3)
    with Dataset.open(tmp_path / "d.db", create=False) as ds:
        advising = Advising(ds, advisor=advisor.name, sigma_inv=(1.0, 1.0, 1.0))
        ex = advising.load(run_id)
        review = advisor.review(ExecutionView.from_execution(ex))
        ids = commit_review(advising, ex, review)
        recs = ds.advice_list(run_id)
        assert ids and [r.id for r in recs] == ids
        for rec, a in zip(recs, review.advice, strict=True):
            assert rec.op_number == a.op and rec.op_number in range(9)
            assert rec.advisor == advisor.name
            assert (rec.seg_start, rec.seg_end) == (a.selection.start, a.selection.end)
        assert [d.kind for d in advising.decisions] == ["advice"] * len(ids)
        z, _, g = ds.training_set()
        assert np.sum(g < 0) == sum(len(a.selection) for a in review.advice)


def test_view_holds_no_observations_or_policy() -> None:
    fields = set(ExecutionView.__dataclass_fields__)
    assert fields == {"run_id", "goal", "times_s", "path", "speeds"}


# --- every operator, on an execution that calls for it ----------------------------------------

def _integrate(speeds: np.ndarray, start=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The path a unicycle takes under ``speeds`` at 30 Hz (as the odometry records it)."""
    dt = 1.0 / 30.0
    x, y, th = start
    out = []
    for v, w in speeds:
        out.append((x, y, th))
        x += v * math.cos(th) * dt
        y += v * math.sin(th) * dt
        th = math.remainder(th + w * dt, 2 * math.pi)
    return np.array(out)


def _seq(*parts: tuple[int, float, float]) -> np.ndarray:
    """Concatenated stretches of (points, v, w)."""
    return np.vstack([np.tile([v, w], (n, 1)) for n, v, w in parts])


def _case(op: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(path, speeds, goal) of an execution that calls for operator ``op``."""
    if op == 0:    # a smooth drive to somewhere else, and a stop there
        sp = _seq((60, 0.4, 0.5), (120, 0.4, 0.0), (20, 0.0, 0.0))
        return _integrate(sp), sp, np.array([-1.0, -2.0, 0.0])
    if op == 1:    # the goal straight ahead, far; turns hard off the line, then comes back
        sp = _seq((20, 0.4, 0.0), (25, 0.4, 0.9), (25, 0.4, -0.9), (150, 0.4, 0.0), (20, 0.0, 0.0))
        return _integrate(sp), sp, np.array([4.5, 0.0, 0.0])
    if op == 2:    # arrives and stops pointing the wrong way
        sp = _seq((150, 0.4, 0.0), (20, 0.0, 0.0))
        return _integrate(sp), sp, np.array([2.0, 0.0, 1.4])
    if op == 3:    # rotational speed see-sawing on the way
        w = np.tile([0.25, 0.25, -0.25, -0.25], 15)
        sp = np.vstack([_seq((30, 0.4, 0.0)), np.column_stack([np.full(60, 0.4), w]),
                        _seq((100, 0.4, 0.0), (20, 0.0, 0.0))])
        return _integrate(sp), sp, np.array([2.4, 0.0, 0.0])
    if op == 4:    # a wide turn: the goal stays to the side
        sp = _seq((150, 0.4, 0.1))                   # (and the time limit ends it)
        return _integrate(sp), sp, np.array([2.0, 4.0, 1.5])
    if op == 5:    # reaches the goal, then circles near it without settling
        sp = _seq((100, 0.3, 0.0), (300, 0.2, 0.8))
        return _integrate(sp), sp, np.array([1.0, 0.1, -2.0])
    if op == 6:    # translational speed see-sawing on the way
        v = np.tile([0.45, 0.45, 0.3, 0.3], 15)
        sp = np.vstack([_seq((30, 0.4, 0.0)), np.column_stack([v, np.zeros(60)]),
                        _seq((100, 0.4, 0.0), (20, 0.0, 0.0))])
        return _integrate(sp), sp, np.array([2.4, 0.0, 0.0])
    if op == 7:    # stops halfway along the line to the goal
        sp = _seq((90, 0.4, 0.0), (20, 0.0, 0.0))
        return _integrate(sp), sp, np.array([3.5, 0.0, 0.0])
    if op == 8:    # passes through the goal pose and goes on
        sp = _seq((240, 0.4, 0.0), (20, 0.0, 0.0))
        return _integrate(sp), sp, np.array([2.0, 0.0, 0.0])
    raise ValueError(op)


@pytest.mark.parametrize("op", range(9))
def test_the_advisor_uses_each_operator_where_its_situation_occurs(op) -> None:
    path, speeds, goal = _case(op)
    r = SyntheticAdvisor(jitter_points=0).review(_view(path, speeds, goal))
    assert r.poor
    assert op in [a.op for a in r.advice], r.to_dict()


def test_all_nine_are_used_over_the_cases_and_some_runs_get_several() -> None:
    used, counts = set(), []
    for op in range(9):
        path, speeds, goal = _case(op)
        r = SyntheticAdvisor(jitter_points=0).review(_view(path, speeds, goal))
        used |= {a.op for a in r.advice}
        counts.append(len(r.advice))
        sel = [(a.selection.start, a.selection.end) for a in r.advice]
        assert all(e1 <= s2 or e2 <= s1 for i, (s1, e1) in enumerate(sel)
                   for (s2, e2) in sel[i + 1:]), "advice segments overlap"
    assert used == set(range(9))
    assert max(counts) >= 2


def test_more_tightly_and_less_tightly_both_occur() -> None:
    sp = _seq((360, 0.2, 1.0), (20, 0.0, 0.0))      # loops on the spot, far from the goal
    r = SyntheticAdvisor(jitter_points=0).review(_view(_integrate(sp), sp, np.array([3.0, -3.0, 0.0])))
    assert (4, "less") in [(a.op, a.param) for a in r.advice], r.to_dict()
    path, speeds, goal = _case(4)
    r = SyntheticAdvisor(jitter_points=0).review(_view(path, speeds, goal))
    assert (4, "more") in [(a.op, a.param) for a in r.advice]


def test_hesitation_and_wrong_turn_direction() -> None:
    sp = _seq((30, 0.4, 0.0), (45, 0.06, 0.0), (60, 0.4, 0.0), (20, 0.0, 0.0))
    r = SyntheticAdvisor(jitter_points=0).review(_view(_integrate(sp), sp, np.array([4.0, 0.0, 0.0])))
    assert ("hesitation", 7, "ac") in [(a.rule, a.op, a.param) for a in r.advice], r.to_dict()
    # the goal behind on the left, and the robot turns right, the long way round
    sp = _seq((60, 0.1, -0.6), (20, 0.0, 0.0))
    r = SyntheticAdvisor(jitter_points=0).review(_view(_integrate(sp), sp, np.array([-2.0, 3.0, 0.0])))
    assert ("wrong_turn_direction", 2, "ccw") in [(a.rule, a.op, a.param) for a in r.advice], r.to_dict()
