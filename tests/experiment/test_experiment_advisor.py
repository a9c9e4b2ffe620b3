"""The synthetic advisor: only the nine operators, only through the advising core, only
from what the terminal shows, deterministic from its seed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aopi_hw.advise.core import Advising
from aopi_hw.dataset import Dataset
from aopi_hw.experiment.advisor import (RULES, Advice, ExecutionView, SyntheticAdvisor,
                                        commit_review)
from aopi_hw.observation import observe_batch
from aopi_hw.operators import OPERATORS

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
    assert r.rule == "wrong_heading" and r.poor
    (a,) = r.advice
    assert a.op == 2 and a.param == "cw"            # goal heading -0.5 < 1.5: clockwise
    assert a.selection.end == len(path)


def test_went_elsewhere_resets_the_goal_to_the_final_pose() -> None:
    path, speeds = _drive((0.0, -3.0, -1.5))        # a smooth drive somewhere else
    r = SyntheticAdvisor(jitter_points=0).review(_view(path, speeds))
    assert r.rule == "went_elsewhere"
    (a,) = r.advice
    assert a.op == 0 and a.param is None and (a.selection.start, a.selection.end) == (0, len(path))


def test_stopped_short_accelerates_the_last_moving_stretch() -> None:
    path, speeds = _drive((1.0, -0.5, -0.45))       # halfway along the line to the goal
    r = SyntheticAdvisor(jitter_points=0).review(_view(path, speeds))
    assert r.rule == "stopped_short"
    (a,) = r.advice
    assert a.op == 7 and a.param == "ac" and a.selection.end == 120


def test_passing_a_good_pose_says_stop_there() -> None:
    path, speeds = _drive((3.0, -1.5, -0.6), n=150)  # passes (2, -1, -0.4) and goes on
    r = SyntheticAdvisor(jitter_points=0).review(_view(path, speeds))
    assert r.rule == "passed_good_pose"
    (a,) = r.advice
    assert a.op == 8
    assert np.hypot(*(path[a.selection.start, :2] - GOAL[:2])) < 0.3


def test_advice_outside_the_nine_is_refused() -> None:
    from aopi_hw.advise.core import Selection
    with pytest.raises(ValueError):
        Advice(9, None, Selection(0, 1), "x")


def test_rules_table_names_are_unique_and_last_rule_always_applies() -> None:
    assert len({r.name for r in RULES}) == len(RULES)
    path, speeds = _drive((2.0, -1.0, 1.5))
    assert RULES[-1].advise(_view(path, speeds), None, None) == []  # type: ignore[arg-type]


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
        for rec, a in zip(recs, review.advice):
            assert rec.op_number == a.op and rec.op_number in range(9)
            assert rec.advisor == advisor.name
            assert (rec.seg_start, rec.seg_end) == (a.selection.start, a.selection.end)
        assert [d.kind for d in advising.decisions] == ["advice"] * len(ids)
        z, _, g = ds.training_set()
        assert np.sum(g < 0) == sum(len(a.selection) for a in review.advice)


def test_view_holds_no_observations_or_policy() -> None:
    fields = set(ExecutionView.__dataclass_fields__)
    assert fields == {"run_id", "goal", "times_s", "path", "speeds"}
