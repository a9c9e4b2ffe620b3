"""The protocol keeps test, validation and practice goals apart, gives every strategy the
same budget and checkpoint schedule, chooses on validation only; a tiny run of all three."""

from __future__ import annotations

import json

import numpy as np
import pytest

from aopi_hw.errors import AopiError
from aopi_hw.experiment import protocol
from aopi_hw.experiment.protocol import (
    ProtocolConfig,
    TestBench,
    ValidationBench,
    _Runner,
    _StrategyState,
    baseline_goals,
    evaluation_goals,
    practice_goals,
    run_baseline,
    validation_goals,
    validation_score,
)
from aopi_hw.learning.observation import PAPER_GOAL_BOUNDS
from aopi_hw.store.dataset import Dataset

from .conftest import DATASETS, tiny_config


def _rows(a: np.ndarray) -> set[tuple[float, ...]]:
    return {tuple(np.round(r, 12)) for r in a}


@pytest.mark.parametrize("seed", [1, 2, 7])
def test_goal_sets_are_disjoint_and_within_the_bounds(seed: int) -> None:
    sets = {"demo": baseline_goals(seed, 9), "test": evaluation_goals(seed, 25),
            "validation": validation_goals(seed, 15), "practice": practice_goals(seed, 60)}
    names = list(sets)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert not (_rows(sets[a]) & _rows(sets[b])), (a, b)
    lo, hi = np.array(PAPER_GOAL_BOUNDS).T
    for g in sets.values():
        assert np.all(g >= lo) and np.all(g <= hi)
    cfg = ProtocolConfig()
    for bench, held in ((TestBench(seed, cfg), sets["test"]), (ValidationBench(seed, cfg), sets["validation"])):
        bench.assert_disjoint(sets["practice"])
        with pytest.raises(AopiError):
            bench.assert_disjoint(held[3:4])


def test_the_default_protocol_is_the_papers_size() -> None:
    cfg = ProtocolConfig()
    assert cfg.n_demos == 9 and cfg.n_test_goals == 25 and cfg.hybrid_demos == 14
    assert cfg.budget == 60 and cfg.patience == 0                  # equal budgets, all spent
    assert cfg.schedule == [0, 15, 30, 45, 60]
    assert cfg.slip_noise > 0 and cfg.yaw_drift_sd_radps > 0       # odometry drifts
    assert not cfg.realism.ideal
    assert ProtocolConfig(budget=25, eval_every=10).schedule == [0, 10, 20, 25]


def _cp(val: float, test: float, points: int = 100) -> dict:
    rec = {"success_rate": val, "mean_position_error_m": 0.5, "mean_heading_error_rad": 0.5}
    return {"validation": rec, "test": dict(rec, success_rate=test), "n_points": points}


def test_the_final_policy_is_chosen_on_validation_never_on_test() -> None:
    st = _StrategyState("x", None, (1.0, 1.0, 1.0), [_cp(0.2, 0.9)])  # type: ignore[arg-type]
    for cp in (_cp(0.6, 0.1), _cp(0.4, 1.0), _cp(0.6, 0.0, points=200)):
        _Runner._add_checkpoint(st, cp)
    assert st.best == 1                     # best validation (ties: fewer points), not best test
    assert st.since_best == 2
    assert validation_score(_cp(0.5, 0.0)) > validation_score(_cp(0.4, 1.0))


@pytest.fixture(scope="module")
def tiny_run(tiny_experiment):
    """Seed 1 of the session's tiny experiment: its datasets, baseline and strategy records."""
    res = json.loads((tiny_experiment / "results.json").read_text())
    seed = next(s for s in res["per_seed"] if s["seed"] == 1)
    strategies = {k: seed[k] for k in ("advised", "hybrid", "teleoperation")}
    return tiny_experiment / "seed1", seed["baseline"], strategies


@pytest.mark.xdist_group("tiny_experiment")
def test_tiny_run_keeps_held_out_goals_out_of_practice_and_advice(tiny_run) -> None:
    out, _, res = tiny_run
    seed, cfg = 1, tiny_config()
    test, val = TestBench(seed, cfg), ValidationBench(seed, cfg)
    # the goals the advisor was shown (every practice execution's)
    shown = [np.array(x["goal"]) for r in res.values() for x in r["practice"]]
    assert shown and not any(test.is_test_goal(g) or val.holds(g) for g in shown)
    assert _rows(np.array(shown)) <= _rows(practice_goals(seed, cfg.budget))
    advised = 0
    for name in DATASETS:
        with Dataset.open(out / f"{name}.db", create=False) as ds:
            for run in ds.runs():
                assert not test.is_test_goal(run.goal) and not val.holds(run.goal)
                if run.kind == "execution":
                    assert run.meta["purpose"] == "practice"
            for rec in ds.advice_list():
                assert 0 <= rec.op_number <= 8
                assert ds.run(rec.run_id).meta["purpose"] == "practice"
                advised += 1
    assert advised > 0


@pytest.mark.xdist_group("tiny_experiment")
def test_tiny_run_same_budget_same_schedule_validation_selection(tiny_run) -> None:
    _, base, res = tiny_run
    cfg = tiny_config()
    for name, r in res.items():
        assert r["practice_runs"] == cfg.budget, name              # every strategy: all of it
        assert [c["practice_runs"] for c in r["checkpoints"]] == cfg.schedule, name
        for c in r["checkpoints"]:
            assert c["test"]["n_goals"] == cfg.n_test_goals
            assert c["validation"]["n_goals"] == cfg.n_validation_goals
            for rec in (c["test"], c["validation"]):
                assert 0.0 <= rec["success_rate"] <= rec["end_pose_success_rate"] <= 1.0
        scores = [validation_score(c) for c in r["checkpoints"]]
        assert r["final"] == r["checkpoints"][max(range(len(scores)), key=scores.__getitem__)]
        assert r["last"] == r["checkpoints"][-1]
        assert r["checkpoints"][0] == base["checkpoint"]
    # the practice goals of cycle j are the same in every strategy (paired)
    goals = {name: [tuple(x["goal"]) for x in r["practice"]] for name, r in res.items()}
    assert goals["advised"] == goals["teleoperation"] == goals["hybrid"]
    fork = res["hybrid"]["fork"]
    assert fork["demonstrations"] <= cfg.hybrid_demos
    shared = fork["checkpoints_shared"]
    assert res["hybrid"]["checkpoints"][:shared] == res["teleoperation"]["checkpoints"][:shared]
    assert res["advised"]["effort"]["teleop_demos"] == 0
    assert res["teleoperation"]["effort"]["operator_applications"] == 0
    # advice never moves the bandwidths: the advised strategy keeps the baseline's
    for c in res["advised"]["checkpoints"]:
        assert c["sigma_inv"] == base["checkpoint"]["sigma_inv"]


def test_the_held_out_benches_record_nothing(monkeypatch, tmp_path) -> None:
    """Evaluations record nothing: no dataset is passed to evaluate_policy."""
    seen = []
    real = protocol.evaluate_policy

    def spy(policy, goals, session_for, **kw):
        seen.append(kw.get("dataset"))
        return real(policy, goals, session_for, **kw)

    monkeypatch.setattr(protocol, "evaluate_policy", spy)
    run_baseline(3, ProtocolConfig(n_demos=2, n_test_goals=1, n_validation_goals=1, budget=1),
                 tmp_path)
    assert seen == [None, None]  # validation, test


def test_batched_recording_stores_the_same_run(tmp_path) -> None:
    """Lockstep runs commit every LOCKSTEP_COMMIT_TICKS ticks (or once, at the end): the
    stored run is the same as with a robot's commit per tick."""
    from aopi_hw.control.episode import run_episode
    from aopi_hw.control.session import open_sim
    from aopi_hw.control.sources import SyntheticTeacher
    from aopi_hw.experiment.evaluation import TEACH_RULES

    stored = []
    for name, every in (("tick", 1), ("auto", "auto"), ("end", None), ("seven", 7)):
        with Dataset.open(tmp_path / f"{name}.db") as ds, open_sim(seed=4) as s:
            ep = run_episode(s, SyntheticTeacher(seed=4, pose_provider=s.ground_truth),
                             (1.5, -1.0, -0.5), dataset=ds, teacher="synthetic",
                             rules=TEACH_RULES, commit_every=every)
            assert ep.points_stored == ds.run(ep.run_id).n_points > 30
            stored.append((ds.run(ep.run_id).status, ds.points(ep.run_id), ds.training_set()))
    (st_a, a, ta) = stored[0]
    for st_b, b, tb in stored[1:]:
        assert st_a == st_b == "complete"
        for field in ("t_s", "observations", "actions", "poses", "commanded", "measured"):
            assert np.array_equal(getattr(a, field), getattr(b, field)), field
        assert a.extra == b.extra
        for x, y in zip(ta, tb, strict=True):
            assert np.array_equal(x, y)


def test_auto_commits_every_tick_off_lockstep_and_every_second_in_it(tmp_path) -> None:
    """The data claim behind the lockstep batching: a session that is not lockstep (a robot,
    the real-time simulation) commits every tick; only a lockstep one batches. Checked at the
    file, from a second connection, at every tick."""
    import sqlite3

    from aopi_hw.control.episode import LOCKSTEP_COMMIT_TICKS, run_episode
    from aopi_hw.control.session import open_sim
    from aopi_hw.control.sources import SyntheticTeacher
    from aopi_hw.experiment.evaluation import TEACH_RULES

    for lockstep in (False, True):
        path = tmp_path / f"lockstep-{lockstep}.db"
        seen: list[tuple[int, int]] = []   # (points appended before this tick, on disk)
        holder: list = []

        def on_tick(rec, path=path, seen=seen, holder=holder) -> None:
            if holder:
                con = sqlite3.connect(path)
                try:
                    on_disk = con.execute("SELECT count(*) FROM points").fetchone()[0]
                finally:
                    con.close()
                seen.append((holder[0].n_points, on_disk))

        with Dataset.open(path) as ds, open_sim(seed=4) as s:
            s.lockstep = lockstep          # as a robot's session says of itself
            ep = run_episode(s, SyntheticTeacher(seed=4, pose_provider=s.ground_truth),
                             (1.5, -1.0, -0.5), dataset=ds, teacher="synthetic",
                             rules=TEACH_RULES, on_recorder=holder.append, on_tick=on_tick)
            assert ds.run(ep.run_id).n_points == ep.points_stored > 2 * LOCKSTEP_COMMIT_TICKS
        assert len(seen) > 2 * LOCKSTEP_COMMIT_TICKS
        if lockstep:
            assert holder[0].commit_every == LOCKSTEP_COMMIT_TICKS
            assert all(d == n - n % LOCKSTEP_COMMIT_TICKS for n, d in seen)
            assert any(d < n for n, d in seen)
        else:
            assert holder[0].commit_every == 1
            assert all(d == n for n, d in seen)   # every tick already on disk
