"""The protocol keeps test and practice goals apart; a tiny run of all three strategies."""

from __future__ import annotations

import numpy as np
import pytest

from aopi_hw.dataset import Dataset
from aopi_hw.errors import AopiError
from aopi_hw.experiment import protocol
from aopi_hw.experiment.advisor import SyntheticAdvisor
from aopi_hw.experiment.protocol import (ProtocolConfig, TestBench, baseline_goals, practice_goals,
                                         run_baseline, run_chain, evaluation_goals)
from aopi_hw.observation import PAPER_GOAL_BOUNDS

TINY = ProtocolConfig(n_demos=3, n_test_goals=3, budget=2, eval_every=1, patience=1,
                      min_improvements=1, hybrid_demos=1)


def _rows(a: np.ndarray) -> set[tuple[float, ...]]:
    return {tuple(np.round(r, 12)) for r in a}


@pytest.mark.parametrize("seed", [1, 2, 7])
def test_goal_sets_are_disjoint_and_within_the_bounds(seed: int) -> None:
    demo, test, prac = baseline_goals(seed, 9), evaluation_goals(seed, 25), practice_goals(seed, 60)
    assert not (_rows(test) & _rows(prac)) and not (_rows(test) & _rows(demo))
    assert not (_rows(prac) & _rows(demo))
    lo, hi = np.array(PAPER_GOAL_BOUNDS).T
    for g in (test, prac):
        assert np.all(g >= lo) and np.all(g <= hi)
    bench = TestBench(seed, ProtocolConfig())
    bench.assert_disjoint(prac)
    with pytest.raises(AopiError):
        bench.assert_disjoint(test[3:4])


class SpyAdvisor:
    """Records every view it is shown; advises like the synthetic advisor."""

    def __init__(self) -> None:
        self.inner = SyntheticAdvisor(seed=1)
        self.name = "spy"
        self.goals: list[np.ndarray] = []

    def review(self, view):
        self.goals.append(np.array(view.goal))
        return self.inner.review(view)


def test_tiny_run_keeps_test_goals_out_of_practice_and_advice(tmp_path) -> None:
    seed = 1
    base = run_baseline(seed, TINY, tmp_path)
    spy = SpyAdvisor()
    res = {}
    for chain in ("advised", "teleoperation"):
        res.update(run_chain(seed, chain, TINY, tmp_path, base, advisor=spy))
    assert set(res) == {"advised", "hybrid", "teleoperation"}
    bench = TestBench(seed, TINY)
    assert spy.goals and not any(bench.is_test_goal(g) for g in spy.goals)
    assert _rows(np.array(spy.goals)) <= _rows(practice_goals(seed, TINY.n_practice))
    for name in ("baseline", "advised", "hybrid", "teleoperation"):
        with Dataset.open(tmp_path / f"{name}.db", create=False) as ds:
            for run in ds.runs():
                assert not bench.is_test_goal(run.goal), "a test-goal execution was recorded"
                if run.kind == "execution":
                    assert run.meta["purpose"] == "practice"
            for rec in ds.advice_list():
                assert 0 <= rec.op_number <= 8 and rec.advisor == "spy"
                assert ds.run(rec.run_id).meta["purpose"] == "practice"
    for name, r in res.items():
        assert r["practice_runs"] <= TINY.budget
        assert [c["n_goals"] if "n_goals" in c else len(c["success"]) for c in r["curve"]] == \
            [TINY.n_test_goals] * len(r["curve"])
        assert r["final"] in r["curve"]
    assert res["hybrid"]["fork"]["demonstrations"] <= TINY.hybrid_demos
    assert res["advised"]["effort"]["teleop_demos"] == 0
    assert res["teleoperation"]["effort"]["operator_applications"] == 0


def test_the_advisor_never_sees_the_test_bench(monkeypatch, tmp_path) -> None:
    """Evaluations record nothing: no dataset is passed to evaluate_policy."""
    seen = []
    real = protocol.evaluate_policy

    def spy(policy, goals, session_for, **kw):
        seen.append(kw.get("dataset"))
        return real(policy, goals, session_for, **kw)

    monkeypatch.setattr(protocol, "evaluate_policy", spy)
    run_baseline(3, ProtocolConfig(n_demos=2, n_test_goals=1, budget=1), tmp_path)
    assert seen == [None]
