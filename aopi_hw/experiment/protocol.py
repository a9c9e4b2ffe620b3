"""The paper's experiment (section IV) on the emulated robot, deterministic from a seed.

For one seed:

1. **Baseline.** 9 synthetic demonstrations (the teleoperating teacher,
   :class:`~aopi_hw.sources.SyntheticTeacher`) to goals drawn within the paper's bounds,
   exactly as ``aopi demo --seed S`` records them; the LWL policy derived from them
   (Sigma^-1 by leave-one-execution-out CV) is the Baseline Policy.
2. **Goal sets.** A practice set drawn uniformly within the bounds of the demonstration set
   (the paper's [-0.33, 4.5] m, [-4.0, 0.17] m, [-3.1, 1.1] rad) and used *without
   replacement*; a separate test set of 25 goals (the ``aopi demo`` test set). The test set
   lives only inside :class:`TestBench`: its executions are never recorded in a dataset, so
   nothing can advise them, and every reviewed execution is checked not to be a test goal.
3. **Improvement strategies**, each in its own dataset file seeded with a copy of the
   baseline. A practice cycle draws the next practice goal, re-derives the policy
   (:class:`aopi_hw.advise.practice.PracticeLoop`), executes it on a fresh emulated robot and
   shows the execution to the advisor (:mod:`aopi_hw.experiment.advisor`), who judges it:

   - ``advised``: advice-operators only, committed through the advising core;
   - ``teleoperation``: when the execution is judged poor, the teacher demonstrates that
     goal (a new synthetic demonstration); no advice;
   - ``hybrid``: seeded with the intermediate teleoperation dataset after
     ``hybrid_demos`` more demonstrations (the paper's 23-demonstration Teleoperation
     Policy), then advice only on the practice goals teleoperation had not used.

   An *improvement* is a practice cycle that added data to D. Every ``eval_every``
   improvements the policy is re-derived with Sigma^-1 re-tuned by CV and evaluated on the
   test set (between evaluations Sigma^-1 is kept: the paper tunes at derivation and
   "possibly" at re-derivations). A strategy stops when ``patience`` evaluations in a row
   did not beat its best (after at least ``min_improvements``), or its practice budget is
   spent. Its **final policy** is the best evaluated one -- the policy at which "performance
   on the test set no longer improved" (section V) -- and its dataset size is counted there.

Metrics per evaluation: success rate (e_xy < 1 m and e_theta < pi/2), mean e_xy and
e_theta, the per-goal errors; dataset size (points, executions contributing); teacher
effort (operator applications and advised points, teleoperation demonstrations and seconds).
"Better" compares success first, then the normalised error sum e_xy / 1 m + e_theta / (pi/2).
"""

from __future__ import annotations

import logging
import math
import sqlite3
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from aopi_hw.advise.core import Advising
from aopi_hw.advise.practice import ExecutionRequest, PracticeLoop
from aopi_hw.dataset import Dataset
from aopi_hw.errors import AopiError
from aopi_hw.evaluation import (EXECUTION_RULES, TEACH_RULES, demonstration_goals, derive_policy,
                                evaluate_policy, record_synthetic_demonstrations,
                                test_session_seed)
from aopi_hw.evaluation import test_goals as seeded_test_goals
from aopi_hw.experiment.advisor import AdvisorLike, ExecutionView, SyntheticAdvisor, commit_review
from aopi_hw.observation import PAPER_GOAL_BOUNDS, sample_goals

__all__ = [
    "PAPER",
    "STRATEGIES",
    "ProtocolConfig",
    "TestBench",
    "baseline_goals",
    "practice_goals",
    "run_baseline",
    "run_chain",
    "run_seed",
    "evaluation_goals",
]

log = logging.getLogger(__name__)

STRATEGIES = ("advised", "hybrid", "teleoperation")

#: The paper's numbers (section V and Fig. 5): test-set success and the
#: executions contributing to the final datasets (9 baseline demonstrations included).
PAPER: dict[str, dict[str, Any]] = {
    "baseline": {"success": 0.32, "executions": 9},
    "advised": {"success": 0.88, "executions": 69},
    "hybrid": {"success": 0.92, "executions": 68, "teleop_phase_demos": 23},
    "teleoperation": {"success": 0.80, "executions": 60},
}


@dataclass(frozen=True)
class ProtocolConfig:
    """Sizes and budgets of one experiment (per seed).

    ``budget``: practice cycles (executions) at most per strategy, the hybrid's
    teleoperation phase included; ``practice_set``: goals drawn for practice (>= budget);
    ``eval_every``: test-set evaluation every this many improvements; ``patience``:
    evaluations without a new best before stopping; ``min_improvements``: no patience stop
    before this many; ``hybrid_demos``: demonstrations added before the hybrid advises.
    """

    n_demos: int = 9
    n_test_goals: int = 25
    budget: int = 40
    practice_set: int | None = None
    eval_every: int = 5
    patience: int = 3
    min_improvements: int = 14
    hybrid_demos: int = 14
    model: str = "rmp200"
    jitter_points: int = 2

    def __post_init__(self) -> None:
        for name in ("n_demos", "n_test_goals", "budget", "eval_every", "patience", "hybrid_demos"):
            if getattr(self, name) < 1:
                raise AopiError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.practice_set is not None and self.practice_set < self.budget:
            raise AopiError(f"practice_set ({self.practice_set}) must hold >= budget ({self.budget}) goals")

    @property
    def n_practice(self) -> int:
        return self.practice_set if self.practice_set is not None else self.budget

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# ----------------------------------------------------------------------------- goals, seeds
#: The demonstration goals and the test set: the streams `aopi demo`, `aopi teach --demos`
#: and `aopi evaluate --random` use (aopi_hw.evaluation).
baseline_goals = demonstration_goals
evaluation_goals = seeded_test_goals


#: Practice goals are drawn "within the bounds of the demonstration dataset"; the paper's
#: demonstration set spans these bounds, and ours does too (its goals are drawn within them).
PRACTICE_BOUNDS = PAPER_GOAL_BOUNDS


def practice_goals(seed: int, n: int) -> np.ndarray:
    """The practice set: its own random stream, disjoint from demonstration and test goals."""
    return sample_goals(np.random.default_rng([seed, 0x9AC7]), n, PRACTICE_BOUNDS)


def _practice_session_seed(seed: int, j: int) -> int:
    return 10_000_000 + seed * 10_000 + j     # same emulator for cycle j in every strategy


def _teleop_session_seed(seed: int, j: int) -> int:
    return 20_000_000 + seed * 10_000 + j


def _open_sim(seed: int, model: str) -> Any:
    from aopi_hw.session import open_sim
    return open_sim(seed=seed, model=model)


# ----------------------------------------------------------------------------- test bench
class TestBench:
    """The only holder of the test goals: evaluates policies on them, records nothing."""

    __test__ = False  # not a pytest class

    def __init__(self, seed: int, cfg: ProtocolConfig) -> None:
        self.seed, self.cfg = seed, cfg
        self._goals = evaluation_goals(seed, cfg.n_test_goals)
        self._goals.setflags(write=False)

    def is_test_goal(self, goal: Any) -> bool:
        g = np.asarray(goal, dtype=float).reshape(1, 3)
        return bool(np.any(np.all(np.isclose(self._goals, g, rtol=0, atol=1e-9), axis=1)))

    def assert_disjoint(self, goals: np.ndarray) -> None:
        for g in np.asarray(goals, dtype=float).reshape(-1, 3):
            if self.is_test_goal(g):
                raise AopiError(f"goal {g.tolist()} is in the test set and may not be practised")

    def evaluate(self, ds_path: Path) -> tuple[dict[str, Any], tuple[float, ...]]:
        """Re-derive (Sigma^-1 re-tuned by CV) and evaluate on the test set; the record and
        the tuned Sigma^-1. Executions go to no dataset (``dataset=None``)."""
        with Dataset.open(ds_path, create=False) as ds:
            derived = derive_policy(ds)
            size = _dataset_size(ds)
        ev = evaluate_policy(derived.policy, self._goals,
                             lambda i: _open_sim(test_session_seed(self.seed, i), self.cfg.model),
                             dataset=None)
        rec = {
            "success_rate": ev.success_rate,
            "mean_position_error_m": ev.mean_position_error_m,
            "mean_heading_error_rad": ev.mean_heading_error_rad,
            "position_error_m": [e.position_error_m for e in ev.episodes],
            "heading_error_rad": [e.heading_error_rad for e in ev.episodes],
            "success": [bool(e.success) for e in ev.episodes],
            "end": [e.result.reason for e in ev.episodes],
            "policy": derived.describe(), **size,
        }
        return rec, tuple(float(s) for s in derived.policy.sigma_inv)


def _dataset_size(ds: Dataset) -> dict[str, Any]:
    z, _, groups = ds.training_set()
    demos = [r for r in ds.runs(kind="demonstration", status="complete")]
    advice = ds.advice_list(include_retracted=False)
    advised_runs = {a.run_id for a in advice}
    return {"n_points": int(len(z)), "n_demonstrations": len(demos),
            "n_advised_executions": len(advised_runs), "n_advice": len(advice),
            "n_executions_in_D": len(demos) + len(advised_runs),
            "demo_points": int(np.sum(groups > 0)), "advice_points": int(np.sum(groups < 0))}


def _score(rec: dict[str, Any]) -> tuple[float, float]:
    """Bigger is better: success, then minus the normalised error sum."""
    return (round(rec["success_rate"], 9),
            -(rec["mean_position_error_m"] / 1.0 + rec["mean_heading_error_rad"] / (math.pi / 2)))


def _copy_db(src: Path, dst: Path) -> None:
    """A consistent copy of a dataset file (SQLite's online backup; WAL content included)."""
    if dst.exists():
        raise AopiError(f"{dst} exists; the experiment writes fresh datasets")
    s = sqlite3.connect(str(src))
    d = sqlite3.connect(str(dst))
    try:
        s.backup(d)
    finally:
        d.close()
        s.close()


# ----------------------------------------------------------------------------- baseline
def run_baseline(seed: int, cfg: ProtocolConfig, out: Path) -> dict[str, Any]:
    """Record the 9 demonstrations into ``out/baseline.db`` and evaluate the baseline."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "baseline.db"
    if path.exists():
        raise AopiError(f"{path} exists; give an empty output directory")
    demos = []
    with Dataset.open(path) as ds:
        for ep in record_synthetic_demonstrations(ds, baseline_goals(seed, cfg.n_demos), seed,
                                                  model=cfg.model, meta={"purpose": "baseline"}):
            demos.append({"goal": [float(x) for x in ep.result.goal], "points": ep.result.ticks,
                          "duration_s": ep.result.duration_s, "status": ep.status})
    bench = TestBench(seed, cfg)
    rec, sigma = bench.evaluate(path)
    rec.update(improvements=0, practice_runs=0, effort=_Effort().to_dict(demos))
    return {"seed": seed, "demonstrations": demos, "evaluation": rec, "sigma_inv": list(sigma),
            "dataset": path.name}


# ----------------------------------------------------------------------------- strategies
@dataclass
class _Effort:
    operator_applications: int = 0
    advised_points: int = 0
    advised_executions: int = 0
    teleop_demos: int = 0
    teleop_s: float = 0.0
    ops: dict[str, int] = field(default_factory=dict)

    def to_dict(self, baseline_demos: list[dict[str, Any]] | None = None) -> dict[str, Any]:
        d = {"operator_applications": self.operator_applications,
             "advised_points": self.advised_points, "advised_executions": self.advised_executions,
             "teleop_demos": self.teleop_demos, "teleop_s": self.teleop_s,
             "ops": dict(sorted(self.ops.items()))}
        if baseline_demos is not None:
            d["baseline_teleop_s"] = float(sum(x["duration_s"] for x in baseline_demos))
        return d


@dataclass
class _StrategyState:
    """Everything a strategy has done so far (copied when the hybrid forks)."""

    name: str
    path: Path
    sigma_inv: tuple[float, ...]
    curve: list[dict[str, Any]]
    improvements: int = 0
    practice_runs: int = 0
    effort: _Effort = field(default_factory=_Effort)
    log: list[dict[str, Any]] = field(default_factory=list)
    best: int = 0                 # index into curve
    since_best: int = 0
    stop_reason: str = ""

    def fork(self, name: str, path: Path) -> "_StrategyState":
        return _StrategyState(name, path, self.sigma_inv, [dict(c) for c in self.curve],
                              self.improvements, self.practice_runs,
                              replace(self.effort, ops=dict(self.effort.ops)),
                              [dict(x) for x in self.log], self.best, self.since_best)

    def result(self) -> dict[str, Any]:
        return {"strategy": self.name, "dataset": self.path.name, "stop_reason": self.stop_reason,
                "improvements": self.improvements, "practice_runs": self.practice_runs,
                "final": self.curve[self.best], "last": self.curve[-1], "curve": self.curve,
                "effort": self.effort.to_dict(), "practice": self.log}


class _Runner:
    """Runs practice cycles of one strategy over its dataset file."""

    def __init__(self, seed: int, cfg: ProtocolConfig, bench: TestBench, advisor: AdvisorLike,
                 on_progress: Callable[[str], None] | None = None) -> None:
        self.seed, self.cfg, self.bench, self.advisor = seed, cfg, bench, advisor
        self.on_progress = on_progress or (lambda msg: None)

    def cycles(self, st: _StrategyState, goals: np.ndarray, mode: str, *, first_index: int,
               until_demos: int | None = None) -> np.ndarray:
        """Practice ``goals`` (in the loop's without-replacement order) with ``mode``
        ('advice' or 'teleop') until the budget, patience, or ``until_demos`` demonstrations;
        returns the goals not used, in order."""
        self.bench.assert_disjoint(goals)
        n_runs = min(len(goals), self.cfg.budget - st.practice_runs)
        if n_runs <= 0:
            st.stop_reason = st.stop_reason or "budget"
            return goals
        index = [first_index]

        def execute(req: ExecutionRequest) -> int:
            return self._execute(st, req, index[0] + req.index)

        loop = PracticeLoop(st.path, goals, execute, runs=n_runs,
                            seed=self.seed * 7919 + first_index,
                            derive=lambda ds: derive_policy(ds, sigma_inv=st.sigma_inv))
        while loop.remaining:
            if until_demos is not None and st.effort.teleop_demos >= until_demos:
                break
            step = loop.next_execution()
            st.practice_runs += 1
            contributed = self._improve(st, step.run_id, step.goal, mode, index[0] + step.index)
            if contributed:
                st.improvements += 1
                if st.improvements % self.cfg.eval_every == 0:
                    self.evaluate(st)
                    if self._should_stop(st):
                        st.stop_reason = "patience"
                        break
        else:
            if st.practice_runs >= self.cfg.budget:
                st.stop_reason = "budget"
            elif until_demos is None:
                st.stop_reason = "practice set exhausted"
        used = set(loop.order[: len(loop.steps)])
        return np.asarray([goals[i] for i in range(len(goals)) if i not in used], dtype=float)

    def _execute(self, st: _StrategyState, req: ExecutionRequest, j: int) -> int:
        from aopi_hw.episode import run_episode
        from aopi_hw.sources import PolicySource

        if self.bench.is_test_goal(req.goal):  # structurally impossible; kept as a guard
            raise AopiError("a test goal reached the practice loop")
        with _open_sim(_practice_session_seed(self.seed, j), self.cfg.model) as s:
            ep = run_episode(s, PolicySource(req.policy), req.goal, dataset=req.dataset,
                             teacher="policy", rules=EXECUTION_RULES, on_loop=req.on_loop,
                             meta={"purpose": "practice", "strategy": st.name, "practice_index": j,
                                   "seed": self.seed})
        if ep.run_id is None:
            raise AopiError("the practice execution was not recorded")
        return ep.run_id

    def _improve(self, st: _StrategyState, run_id: int, goal: tuple[float, float, float],
                 mode: str, j: int) -> bool:
        """Show the execution to the advisor; advise it, or teleoperate its goal."""
        with Dataset.open(st.path, create=False) as ds:
            advising = Advising(ds, advisor=self.advisor.name, sigma_inv=st.sigma_inv)
            ex = advising.load(run_id)
            if ex.info.meta.get("purpose") != "practice" or self.bench.is_test_goal(ex.info.goal):
                raise AopiError(f"run {run_id} is not a practice execution; it may not be advised")
            review = self.advisor.review(ExecutionView.from_execution(ex))
            entry = {"index": j, "run_id": run_id, "goal": list(goal), **review.to_dict()}
            contributed = False
            if mode == "advice":
                ids = commit_review(advising, ex, review)
                for a in review.advice:
                    st.effort.operator_applications += 1
                    st.effort.advised_points += len(a.selection)
                    st.effort.ops[str(a.op)] = st.effort.ops.get(str(a.op), 0) + 1
                if ids:
                    st.effort.advised_executions += 1
                    contributed = True
                entry["advice_ids"] = ids
            elif mode == "teleop":
                entry["advice"] = []  # a teleoperating teacher gives no advice
                if review.poor:
                    demo = self._demonstrate(ds, goal, j, st.name)
                    entry["demonstration"] = demo
                    if demo["status"] == "complete":
                        st.effort.teleop_demos += 1
                        st.effort.teleop_s += demo["duration_s"]
                        contributed = True
            else:  # pragma: no cover - programming error
                raise ValueError(mode)
        entry["contributed"] = contributed
        st.log.append(entry)
        self.on_progress(f"{st.name} run {st.practice_runs}: {review.rule}")
        return contributed

    def _demonstrate(self, ds: Dataset, goal: tuple[float, float, float], j: int,
                     strategy: str) -> dict[str, Any]:
        from aopi_hw.episode import run_episode
        from aopi_hw.sources import SyntheticTeacher

        sseed = _teleop_session_seed(self.seed, j)
        with _open_sim(sseed, self.cfg.model) as s:
            ep = run_episode(s, SyntheticTeacher(seed=sseed, pose_provider=s.ground_truth), goal,
                             dataset=ds, teacher="synthetic", rules=TEACH_RULES,
                             meta={"purpose": "teleoperation", "strategy": strategy,
                                   "practice_index": j, "seed": self.seed})
        return {"run_id": ep.run_id, "status": ep.status, "points": ep.result.ticks,
                "duration_s": ep.result.duration_s}

    def evaluate(self, st: _StrategyState) -> None:
        rec, sigma = self.bench.evaluate(st.path)
        st.sigma_inv = sigma
        rec.update(improvements=st.improvements, practice_runs=st.practice_runs,
                   effort=st.effort.to_dict())
        st.curve.append(rec)
        if _score(rec) > _score(st.curve[st.best]):
            st.best, st.since_best = len(st.curve) - 1, 0
        else:
            st.since_best += 1
        self.on_progress(f"{st.name} eval @{st.improvements}: {100 * rec['success_rate']:.0f}%")

    def _should_stop(self, st: _StrategyState) -> bool:
        return st.since_best >= self.cfg.patience and st.improvements >= self.cfg.min_improvements

    def finish(self, st: _StrategyState) -> dict[str, Any]:
        """Evaluate the last state if it was not, and return the strategy's result."""
        if st.curve[-1]["improvements"] != st.improvements:
            self.evaluate(st)
        st.stop_reason = st.stop_reason or "budget"
        return st.result()


def _initial_state(name: str, baseline: dict[str, Any], out: Path) -> _StrategyState:
    path = out / f"{name}.db"
    _copy_db(out / baseline["dataset"], path)
    return _StrategyState(name, path, tuple(baseline["sigma_inv"]), [dict(baseline["evaluation"])])


def run_chain(seed: int, chain: str, cfg: ProtocolConfig, out: Path, baseline: dict[str, Any],
              advisor: AdvisorLike | None = None,
              on_progress: Callable[[str], None] | None = None) -> dict[str, dict[str, Any]]:
    """Run one chain of strategies for a seed: ``"advised"``, or ``"teleoperation"`` (which
    also forks and runs ``"hybrid"``). Returns {strategy: result}."""
    advisor = advisor or SyntheticAdvisor(seed=seed, jitter_points=cfg.jitter_points)
    bench = TestBench(seed, cfg)
    runner = _Runner(seed, cfg, bench, advisor, on_progress)
    goals = practice_goals(seed, cfg.n_practice)
    bench.assert_disjoint(goals)
    if chain == "advised":
        st = _initial_state("advised", baseline, out)
        runner.cycles(st, goals, "advice", first_index=0)
        return {"advised": runner.finish(st)}
    if chain != "teleoperation":
        raise AopiError(f"unknown chain {chain!r}: advised or teleoperation")
    st = _initial_state("teleoperation", baseline, out)
    # phase 1: teleoperation up to the hybrid's fork (no patience stop before it)
    rest = runner.cycles(st, goals, "teleop", first_index=0, until_demos=cfg.hybrid_demos)
    hybrid_path = out / "hybrid.db"
    _copy_db(st.path, hybrid_path)
    hy = st.fork("hybrid", hybrid_path)
    hy.log = [dict(x, phase="teleoperation") for x in hy.log]
    fork = {"practice_runs": st.practice_runs, "demonstrations": st.effort.teleop_demos,
            "executions_in_D": cfg.n_demos + st.effort.teleop_demos}
    if st.stop_reason != "patience":
        st.stop_reason = ""
        runner.cycles(st, rest, "teleop", first_index=st.practice_runs)
    teleop = runner.finish(st)
    # the hybrid: re-tune and evaluate at the fork (its curve's turning point), then advise
    if hy.curve[-1]["improvements"] != hy.improvements:
        runner.evaluate(hy)
    hy.since_best = 0
    runner.cycles(hy, rest, "advice", first_index=hy.practice_runs)
    hybrid = runner.finish(hy)
    hybrid["fork"] = fork
    return {"teleoperation": teleop, "hybrid": hybrid}


def run_seed(seed: int, cfg: ProtocolConfig, out: Path,
             on_progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The whole experiment for one seed, sequentially (the CLI runs the pieces in parallel)."""
    out = Path(out)
    base = run_baseline(seed, cfg, out)
    res = {"seed": seed, "baseline": base}
    for chain in ("advised", "teleoperation"):
        res.update(run_chain(seed, chain, cfg, out, base, on_progress=on_progress))
    return res


def seed_dir(out: Path, seed: int) -> Path:
    return Path(out) / f"seed{seed}"
