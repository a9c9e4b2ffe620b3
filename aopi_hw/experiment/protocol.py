"""The paper's experiment (section IV) on the emulated robot, deterministic from a seed.

For one seed:

1. **Baseline.** 9 synthetic demonstrations (the teleoperating teacher,
   :class:`~aopi_hw.control.sources.SyntheticTeacher`, on the experiment's emulator with wheel slip
   and yaw drift) to goals drawn within the paper's bounds, exactly as ``aopi demo --seed
   S`` records them; the LWL policy derived from them is the Baseline Policy.
2. **Goal sets**, each its own random stream, pairwise disjoint:

   - a *practice* set of ``budget`` goals within the paper's bounds, practised in one order
     by every strategy (cycle j of every strategy: the same goal, the same emulator seed);
   - a *validation* set (``n_validation_goals``): the only goals used to choose anything --
     which checkpoint is a strategy's final policy, and when to stop (``patience``);
   - the *test* set of 25 goals (the ``aopi demo`` test set), which lives only inside
     :class:`TestBench`: its executions are recorded in no dataset, nothing can advise them,
     and nothing is chosen on them; they only measure.
3. **Improvement strategies**, each in its own dataset file seeded with a copy of the
   baseline, each given the same practice budget (``budget`` = 60 executions, the paper's
   60-69 less its 9 demonstrations). A practice cycle draws the next practice goal,
   re-derives the policy (:class:`aopi_hw.advise.practice.PracticeLoop`), executes it on a
   fresh emulated robot and shows the execution to the advisor
   (:mod:`aopi_hw.experiment.advisor`), who judges it:

   - ``advised``: advice-operators only, committed through the advising core;
   - ``teleoperation``: when the execution is judged poor, the teacher demonstrates that
     goal (a new synthetic demonstration); no advice;
   - ``hybrid``: a copy of the teleoperation strategy at the moment it has added
     ``hybrid_demos`` demonstrations (9 + 14 = 23, the paper's intermediate Teleoperation
     Policy), then advice only, for the rest of the same budget.

4. **Checkpoints**, the same schedule for every strategy: after 0, ``eval_every``,
   2 ``eval_every``, ... ``budget`` practice executions the policy is re-derived (Sigma^-1
   re-tuned on the demonstrations: :data:`aopi_hw.learning.tuning.DEFAULT_SCHEME`) and executed on
   the validation and the test goals. Between checkpoints the practice policy is re-derived
   every cycle with the last checkpoint's Sigma^-1. The **final policy** of a strategy is its
   checkpoint with the best *validation* score; the **last policy** is its checkpoint at the
   end of the budget (no selection at all). Both are reported on the test set.

"Better" (validation) compares strict success first, then the normalised error sum
``e_xy / 1 m + e_theta / (pi/2)``, then fewer points. Success everywhere is the strict rule
(:attr:`aopi_hw.control.episode.EpisodeResult.success`: ended at rest by the policy inside the
bounds); the end-pose rule is recorded beside it.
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
from numpy.typing import ArrayLike

from aopi_hw.advise.core import Advising
from aopi_hw.advise.practice import ExecutionRequest, PracticeLoop
from aopi_hw.errors import AopiError
from aopi_hw.experiment.advisor import AdvisorLike, ExecutionView, SyntheticAdvisor, commit_review
from aopi_hw.experiment.evaluation import (
    EXECUTION_RULES,
    TEACH_RULES,
    Evaluation,
    SimRealism,
    demonstration_goals,
    evaluate_policy,
    open_experiment_sim,
    record_synthetic_demonstrations,
    test_session_seed,
)
from aopi_hw.experiment.evaluation import test_goals as seeded_test_goals
from aopi_hw.learning.derive import derive_policy
from aopi_hw.learning.observation import PAPER_GOAL_BOUNDS, sample_goals
from aopi_hw.learning.policy import LWLPolicy, Predictor
from aopi_hw.store.dataset import Dataset
from aopi_hw.store.ending import RunStatus
from aopi_hw.store.records import JSONDict
from rmp_can.limits import MotionLimits

__all__ = [
    "PAPER",
    "STRATEGIES",
    "ProtocolConfig",
    "TestBench",
    "ValidationBench",
    "baseline_goals",
    "evaluation_goals",
    "practice_goals",
    "run_baseline",
    "run_chain",
    "run_seed",
    "validation_goals",
]

log = logging.getLogger(__name__)

STRATEGIES = ("advised", "hybrid", "teleoperation")

#: The paper's numbers (section V and Fig. 5): test-set success and the
#: executions contributing to the final datasets (9 baseline demonstrations included).
PAPER: dict[str, JSONDict] = {
    "baseline": {"success": 0.32, "executions": 9},
    "advised": {"success": 0.88, "executions": 69},
    "hybrid": {"success": 0.92, "executions": 68, "teleop_phase_demos": 23},
    "teleoperation": {"success": 0.80, "executions": 60},
}


@dataclass(frozen=True)
class ProtocolConfig:
    """Sizes, budgets and the emulator of one experiment (per seed).

    ``budget``: practice executions per strategy (the hybrid's teleoperation phase
    included); ``eval_every``: checkpoint every this many practice executions (and at the
    budget); ``patience``: stop a strategy after this many checkpoints in a row without a
    new best *validation* score (0: always spend the whole budget); ``hybrid_demos``:
    demonstrations the teleoperation strategy adds before the hybrid forks off it;
    ``n_validation_goals``: the validation set; ``slip_fraction``, ``slip_noise``,
    ``turn_slip_fraction``, ``yaw_drift_sd_radps``: the emulator's dead-reckoning error
    (:class:`aopi_hw.experiment.evaluation.SimRealism`).
    """

    n_demos: int = 9
    n_test_goals: int = 25
    n_validation_goals: int = 10
    budget: int = 60
    eval_every: int = 15
    patience: int = 0
    hybrid_demos: int = 14
    model: str = "rmp200"
    jitter_points: int = 2
    slip_fraction: float = SimRealism().slip_fraction
    slip_noise: float = SimRealism().slip_noise
    turn_slip_fraction: float = SimRealism().turn_slip_fraction
    yaw_drift_sd_radps: float = SimRealism().yaw_drift_sd_radps

    def __post_init__(self) -> None:
        for name in ("n_demos", "n_test_goals", "n_validation_goals", "budget", "eval_every",
                     "hybrid_demos"):
            if getattr(self, name) < 1:
                raise AopiError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.patience < 0:
            raise AopiError(f"patience must be >= 0, got {self.patience}")
        if not (0 <= self.slip_fraction <= 0.5 and 0 <= self.slip_noise <= 0.5
                and -0.5 <= self.turn_slip_fraction <= 0.5 and self.yaw_drift_sd_radps >= 0):
            raise AopiError("realism out of range: slip_fraction and slip_noise in [0, 0.5], "
                            "turn_slip_fraction in [-0.5, 0.5], yaw_drift_sd_radps >= 0")

    @property
    def realism(self) -> SimRealism:
        return SimRealism(self.slip_fraction, self.slip_noise, self.turn_slip_fraction,
                          self.yaw_drift_sd_radps)

    @property
    def schedule(self) -> list[int]:
        """Practice executions after which every strategy is checkpointed."""
        return sorted(set(range(0, self.budget + 1, self.eval_every)) | {self.budget})

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


# ----------------------------------------------------------------------------- goals, seeds
#: The demonstration goals and the test set: the streams `aopi demo`, `aopi teach --demos`
#: and `aopi evaluate --random` use (aopi_hw.experiment.evaluation).
baseline_goals = demonstration_goals
evaluation_goals = seeded_test_goals

#: Practice goals are drawn "within the bounds of the demonstration dataset"; the paper's
#: demonstration set spans these bounds, and ours does too (its goals are drawn within them).
PRACTICE_BOUNDS = PAPER_GOAL_BOUNDS


def practice_goals(seed: int, n: int) -> np.ndarray:
    """The practice set, in the order it is practised: its own random stream."""
    return sample_goals(np.random.default_rng([seed, 0x9AC7]), n, PRACTICE_BOUNDS)


def validation_goals(seed: int, n: int) -> np.ndarray:
    """The validation set (choices are made on it): its own random stream."""
    return sample_goals(np.random.default_rng([seed, 0x7A11]), n, PAPER_GOAL_BOUNDS)


def _practice_session_seed(seed: int, j: int) -> int:
    return 10_000_000 + seed * 10_000 + j     # same emulator for cycle j in every strategy


def _teleop_session_seed(seed: int, j: int) -> int:
    return 20_000_000 + seed * 10_000 + j


def _validation_session_seed(seed: int, i: int) -> int:
    return 30_000_000 + seed * 10_000 + i


#: One limits object for the session: safety layer, teacher and operators.
LIMITS = MotionLimits()


# ----------------------------------------------------------------------------- goal benches
def _record(ev: Evaluation) -> dict[str, object]:
    eps = ev.episodes
    return {
        "n_goals": len(eps),
        "success_rate": ev.success_rate, "end_pose_success_rate": ev.end_pose_success_rate,
        "mean_position_error_m": ev.mean_position_error_m,
        "mean_heading_error_rad": ev.mean_heading_error_rad,
        "position_error_m": [e.position_error_m for e in eps],
        "heading_error_rad": [e.heading_error_rad for e in eps],
        "success": [bool(e.success) for e in eps],
        "end_pose_success": [bool(e.end_pose_success) for e in eps],
        "end": [e.result.end.reason.value for e in eps],
        "duration_s": [round(e.result.duration_s, 4) for e in eps],
    }


class _Bench:
    """A goal set that policies are executed on; its executions are recorded nowhere."""

    name = "bench"

    def __init__(self, seed: int, cfg: ProtocolConfig, goals: np.ndarray,
                 session_seed: Callable[[int, int], int]) -> None:
        self.seed, self.cfg = seed, cfg
        self._goals = np.array(goals, dtype=float)
        self._goals.setflags(write=False)
        self._session_seed = session_seed

    def holds(self, goal: ArrayLike) -> bool:
        g = np.asarray(goal, dtype=float).reshape(1, 3)
        return bool(np.any(np.all(np.isclose(self._goals, g, rtol=0, atol=1e-9), axis=1)))

    def assert_disjoint(self, goals: np.ndarray) -> None:
        for g in np.asarray(goals, dtype=float).reshape(-1, 3):
            if self.holds(g):
                raise AopiError(f"goal {g.tolist()} is in the {self.name} set and may not be "
                                "practised")

    def evaluate(self, policy: LWLPolicy | Predictor) -> dict[str, object]:
        """Execute ``policy`` on every goal (fresh emulated robot each); nothing recorded."""
        cfg = self.cfg
        ev = evaluate_policy(policy, self._goals,
                             lambda i: open_experiment_sim(self._session_seed(self.seed, i),
                                                           cfg.model, cfg.realism),
                             dataset=None, limits=LIMITS)
        return _record(ev)


class TestBench(_Bench):
    """The only holder of the test goals: measures policies on them, records nothing."""

    __test__ = False  # not a pytest class
    name = "test"

    def __init__(self, seed: int, cfg: ProtocolConfig) -> None:
        super().__init__(seed, cfg, evaluation_goals(seed, cfg.n_test_goals), test_session_seed)

    def is_test_goal(self, goal: ArrayLike) -> bool:
        return self.holds(goal)


class ValidationBench(_Bench):
    """The validation goals: the only scores any choice of the protocol reads."""

    name = "validation"

    def __init__(self, seed: int, cfg: ProtocolConfig) -> None:
        super().__init__(seed, cfg, validation_goals(seed, cfg.n_validation_goals),
                         _validation_session_seed)


def _dataset_size(ds: Dataset) -> dict[str, object]:
    z, _, groups = ds.training_set()
    demos = ds.runs(kind="demonstration", status=RunStatus.COMPLETE)
    advice = ds.advice_list(include_retracted=False)
    advised_runs = {a.run_id for a in advice}
    return {"n_points": int(len(z)), "n_demonstrations": len(demos),
            "n_advised_executions": len(advised_runs), "n_advice": len(advice),
            "n_executions_in_D": len(demos) + len(advised_runs),
            "demo_points": int(np.sum(groups > 0)), "advice_points": int(np.sum(groups < 0))}


def validation_score(cp: JSONDict) -> tuple[float, float, float]:
    """Bigger is better: validation success, then minus the normalised error sum, then
    fewer points."""
    v = cp["validation"]
    return (round(v["success_rate"], 9),
            -round(v["mean_position_error_m"] / 1.0
                   + v["mean_heading_error_rad"] / (math.pi / 2), 9),
            -float(cp["n_points"]))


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


# ----------------------------------------------------------------------------- effort
@dataclass
class _Effort:
    reviews: int = 0
    operator_applications: int = 0
    advised_points: int = 0
    advised_executions: int = 0
    teleop_demos: int = 0
    teleop_s: float = 0.0
    ops: dict[str, int] = field(default_factory=dict)
    rules: dict[str, int] = field(default_factory=dict)

    def copy(self) -> _Effort:
        return replace(self, ops=dict(self.ops), rules=dict(self.rules))

    def to_dict(self) -> dict[str, object]:
        return {"reviews": self.reviews, "operator_applications": self.operator_applications,
                "advised_points": self.advised_points,
                "advised_executions": self.advised_executions,
                "teleop_demos": self.teleop_demos, "teleop_s": round(self.teleop_s, 4),
                "ops": dict(sorted(self.ops.items())), "rules": dict(sorted(self.rules.items()))}


# ----------------------------------------------------------------------------- checkpoints
class _Benches:
    """Validation and test sets of one seed, and the checkpoint derivation."""

    def __init__(self, seed: int, cfg: ProtocolConfig) -> None:
        self.test = TestBench(seed, cfg)
        self.validation = ValidationBench(seed, cfg)

    def assert_disjoint(self, goals: np.ndarray) -> None:
        self.test.assert_disjoint(goals)
        self.validation.assert_disjoint(goals)

    def is_held_out(self, goal: ArrayLike) -> bool:
        return self.test.is_test_goal(goal) or self.validation.holds(goal)

    def checkpoint(self, ds_path: Path) -> tuple[JSONDict, tuple[float, ...]]:
        """Re-derive (Sigma^-1 re-tuned on the demonstrations) and execute the policy on the
        validation and test goals; the record and the Sigma^-1."""
        with Dataset.open(ds_path, create=False) as ds:
            derived = derive_policy(ds)
            size = _dataset_size(ds)
        d = derived.describe()
        rec = {**size, "sigma_inv": d["sigma_inv"], "widths": d["widths"],
               "cv_error": d.get("cv_error"),
               "validation": self.validation.evaluate(derived.policy),
               "test": self.test.evaluate(derived.policy)}
        return rec, tuple(float(s) for s in derived.policy.sigma_inv)


# ----------------------------------------------------------------------------- baseline
def run_baseline(seed: int, cfg: ProtocolConfig, out: Path) -> dict[str, object]:
    """Record the demonstrations into ``out/baseline.db``; checkpoint 0 of every strategy."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "baseline.db"
    if path.exists():
        raise AopiError(f"{path} exists; give an empty output directory")
    demos: list[JSONDict] = []
    with Dataset.open(path) as ds:
        for ep in record_synthetic_demonstrations(ds,
                                                  baseline_goals(seed, cfg.n_demos), seed,
                                                  model=cfg.model, meta={"purpose": "baseline"},
                                                  realism=cfg.realism, limits=LIMITS):
            demos.append({"goal": [float(x) for x in ep.result.goal], "points": ep.result.ticks,
                          "duration_s": round(ep.result.duration_s, 4), "status": ep.status,
                          "success": bool(ep.success),
                          "position_error_m": ep.position_error_m,
                          "heading_error_rad": ep.heading_error_rad,
                          "odometry_error_m": float(np.hypot(
                              ep.final_pose[0] - ep.odometry_pose[0],
                              ep.final_pose[1] - ep.odometry_pose[1]))})
    rec, sigma = _Benches(seed, cfg).checkpoint(path)
    rec.update(practice_runs=0, improvements=0, effort=_Effort().to_dict())
    return {"seed": seed, "demonstrations": demos, "checkpoint": rec, "sigma_inv": list(sigma),
            "dataset": path.name,
            "teleop_s": float(sum(x["duration_s"] for x in demos))}


# ----------------------------------------------------------------------------- strategies
@dataclass
class _StrategyState:
    """Everything a strategy has done so far (copied when the hybrid forks)."""

    name: str
    path: Path
    sigma_inv: tuple[float, ...]
    checkpoints: list[JSONDict]
    improvements: int = 0
    practice_runs: int = 0
    effort: _Effort = field(default_factory=_Effort)
    log: list[JSONDict] = field(default_factory=list)
    best: int = 0                 # index into checkpoints (validation)
    since_best: int = 0
    stop_reason: str = ""

    def fork(self, name: str, path: Path) -> _StrategyState:
        return _StrategyState(name, path, self.sigma_inv, [dict(c) for c in self.checkpoints],
                              self.improvements, self.practice_runs, self.effort.copy(),
                              [dict(x) for x in self.log], self.best, self.since_best)

    def result(self) -> dict[str, object]:
        return {"strategy": self.name, "dataset": self.path.name, "stop_reason": self.stop_reason,
                "improvements": self.improvements, "practice_runs": self.practice_runs,
                "selected": self.best, "final": self.checkpoints[self.best],
                "last": self.checkpoints[-1], "checkpoints": self.checkpoints,
                "effort": self.effort.to_dict(), "practice": self.log}


class _OrderedPracticeLoop(PracticeLoop):
    """The advising core's practice loop over goals given in the order to practise them
    (the protocol draws that order once, so every strategy meets the same goals in turn)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:  # Any: PracticeLoop's, passed on
        super().__init__(*args, **kwargs)
        self.order = list(range(len(self.order)))


class _Runner:
    """Runs practice cycles of one strategy over its dataset file."""

    def __init__(self, seed: int, cfg: ProtocolConfig, benches: _Benches, advisor: AdvisorLike,
                 on_progress: Callable[[str], None] | None = None) -> None:
        self.seed, self.cfg, self.benches, self.advisor = seed, cfg, benches, advisor
        self.on_progress = on_progress or (lambda msg: None)
        self.goals = practice_goals(seed, cfg.budget)
        benches.assert_disjoint(self.goals)
        self._ends: dict[int, JSONDict] = {}

    def cycles(self, st: _StrategyState, mode: str, *, until_demos: int | None = None) -> None:
        """Practice with ``mode`` ('advice' or 'teleop') from the strategy's next cycle until
        the budget is spent, patience runs out, or ``until_demos`` demonstrations were added."""
        first = st.practice_runs
        if first >= self.cfg.budget:
            st.stop_reason = st.stop_reason or "budget"
            return
        loop = _OrderedPracticeLoop(st.path, self.goals[first:], self._execute_for(st, first),
                                    derive=lambda ds: derive_policy(ds, sigma_inv=st.sigma_inv))
        while loop.remaining:
            if until_demos is not None and st.effort.teleop_demos >= until_demos:
                return
            step = loop.next_execution()
            j = first + step.index
            st.practice_runs += 1
            if self._improve(st, step.run_id, step.goal, mode, j):
                st.improvements += 1
            if st.practice_runs in self.cfg.schedule:
                self.checkpoint(st)
                if self.cfg.patience and st.since_best >= self.cfg.patience:
                    st.stop_reason = "patience"
                    return
        st.stop_reason = "budget"

    def _execute_for(self, st: _StrategyState, first: int) -> Callable[[ExecutionRequest], int]:
        def execute(req: ExecutionRequest) -> int:
            return self._execute(st, req, first + req.index)
        return execute

    def _execute(self, st: _StrategyState, req: ExecutionRequest, j: int) -> int:
        from aopi_hw.control.episode import run_episode
        from aopi_hw.control.sources import PolicySource

        if self.benches.is_held_out(req.goal):  # structurally impossible; kept as a guard
            raise AopiError("a test or validation goal reached the practice loop")
        with open_experiment_sim(_practice_session_seed(self.seed, j), self.cfg.model,
                                 self.cfg.realism) as s:
            ep = run_episode(s, PolicySource(req.policy), req.goal,
                             dataset=req.dataset,
                             teacher="policy", rules=EXECUTION_RULES, limits=LIMITS,
                             on_loop=req.on_loop,
                             meta={"purpose": "practice", "strategy": st.name, "practice_index": j,
                                   "seed": self.seed})
        if ep.run_id is None:
            raise AopiError("the practice execution was not recorded")
        self._ends[ep.run_id] = {"end": ep.result.end.reason.value, "success": bool(ep.success),
                                 "end_pose_success": bool(ep.end_pose_success),
                                 "duration_s": round(ep.result.duration_s, 4)}
        return ep.run_id

    def _improve(self, st: _StrategyState, run_id: int, goal: tuple[float, float, float],
                 mode: str, j: int) -> bool:
        """Show the execution to the advisor; advise it, or teleoperate its goal."""
        with Dataset.open(st.path, create=False) as ds:
            advising = Advising(ds, advisor=self.advisor.name, sigma_inv=st.sigma_inv,
                                limits=LIMITS)
            ex = advising.load(run_id)
            if ex.info.meta.get("purpose") != "practice" or self.benches.is_held_out(ex.info.goal):
                raise AopiError(f"run {run_id} is not a practice execution; it may not be advised")
            review = self.advisor.review(ExecutionView.from_execution(ex))
            st.effort.reviews += 1
            entry = {"index": j, "run_id": run_id, "goal": list(goal), "mode": mode,
                     **self._ends.pop(run_id, {}), **review.to_dict()}
            contributed = False
            if mode == "advice":
                ids = commit_review(advising, ex, review)
                for a in review.advice:
                    st.effort.operator_applications += 1
                    st.effort.advised_points += len(a.selection)
                    st.effort.ops[str(a.op)] = st.effort.ops.get(str(a.op), 0) + 1
                    st.effort.rules[a.rule] = st.effort.rules.get(a.rule, 0) + 1
                if ids:
                    st.effort.advised_executions += 1
                    contributed = True
                entry["advice_ids"] = ids
            elif mode == "teleop":
                entry["advice"] = []  # a teleoperating teacher gives no advice
                if review.poor:
                    demo = self._demonstrate(ds, goal, j, st.name)
                    entry["demonstration"] = demo
                    if demo["status"] == RunStatus.COMPLETE:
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
                     strategy: str) -> JSONDict:
        from aopi_hw.control.episode import run_episode
        from aopi_hw.control.sources import SyntheticTeacher

        sseed = _teleop_session_seed(self.seed, j)
        with open_experiment_sim(sseed, self.cfg.model, self.cfg.realism) as s:
            ep = run_episode(s, SyntheticTeacher(seed=sseed, pose_provider=s.ground_truth,
                                                 limits=LIMITS), goal,
                             dataset=ds, teacher="synthetic", rules=TEACH_RULES,
                             limits=LIMITS,
                             meta={"purpose": "teleoperation", "strategy": strategy,
                                   "practice_index": j, "seed": self.seed})
        return {"run_id": ep.run_id, "status": ep.status, "points": ep.result.ticks,
                "duration_s": round(ep.result.duration_s, 4)}

    def checkpoint(self, st: _StrategyState) -> None:
        rec, sigma = self.benches.checkpoint(st.path)
        st.sigma_inv = sigma
        rec.update(practice_runs=st.practice_runs, improvements=st.improvements,
                   effort=st.effort.to_dict())
        self._add_checkpoint(st, rec)
        self.on_progress(f"{st.name} checkpoint @{st.practice_runs}: validation "
                         f"{100 * rec['validation']['success_rate']:.0f}%")

    @staticmethod
    def _add_checkpoint(st: _StrategyState, rec: JSONDict) -> None:
        st.checkpoints.append(rec)
        if validation_score(rec) > validation_score(st.checkpoints[st.best]):
            st.best, st.since_best = len(st.checkpoints) - 1, 0
        else:
            st.since_best += 1


def _initial_state(name: str, baseline: JSONDict, out: Path) -> _StrategyState:
    path = out / f"{name}.db"
    _copy_db(out / baseline["dataset"], path)
    return _StrategyState(name, path, tuple(baseline["sigma_inv"]), [dict(baseline["checkpoint"])])


def run_chain(seed: int, chain: str, cfg: ProtocolConfig, out: Path, baseline: JSONDict,
              advisor: AdvisorLike | None = None,
              on_progress: Callable[[str], None] | None = None) -> dict[str, JSONDict]:
    """Run one chain of strategies for a seed: ``"advised"``, or ``"teleoperation"`` (which
    also forks and runs ``"hybrid"``). Returns {strategy: result}."""
    advisor = advisor or SyntheticAdvisor(seed=seed, jitter_points=cfg.jitter_points)
    runner = _Runner(seed, cfg, _Benches(seed, cfg), advisor, on_progress)
    if chain == "advised":
        st = _initial_state("advised", baseline, out)
        runner.cycles(st, "advice")
        return {"advised": st.result()}
    if chain != "teleoperation":
        raise AopiError(f"unknown chain {chain!r}: advised or teleoperation")
    st = _initial_state("teleoperation", baseline, out)
    # phase 1: teleoperation until it has added hybrid_demos demonstrations
    runner.cycles(st, "teleop", until_demos=cfg.hybrid_demos)
    hybrid_path = out / "hybrid.db"
    _copy_db(st.path, hybrid_path)
    hy = st.fork("hybrid", hybrid_path)
    hy.log = [dict(x, phase="teleoperation") for x in hy.log]
    fork = {"practice_runs": st.practice_runs, "demonstrations": st.effort.teleop_demos,
            "executions_in_D": cfg.n_demos + st.effort.teleop_demos,
            "checkpoints_shared": len(st.checkpoints)}
    if st.stop_reason != "patience":
        st.stop_reason = ""
        runner.cycles(st, "teleop")
    teleop = st.result()
    # the hybrid: advice from the fork to the end of the same budget (its checkpoints
    # before the fork are the teleoperation strategy's: the same data, the same policy)
    if hy.stop_reason != "patience":
        hy.stop_reason = ""
        runner.cycles(hy, "advice")
    hybrid = hy.result()
    hybrid["fork"] = fork
    return {"teleoperation": teleop, "hybrid": hybrid}


def run_seed(seed: int, cfg: ProtocolConfig, out: Path,
             on_progress: Callable[[str], None] | None = None) -> dict[str, object]:
    """The whole experiment for one seed, sequentially (the CLI runs the pieces in parallel)."""
    out = Path(out)
    base = run_baseline(seed, cfg, out)
    res = {"seed": seed, "baseline": base}
    for chain in ("advised", "teleoperation"):
        res.update(run_chain(seed, chain, cfg, out, base, on_progress=on_progress))
    return res


def seed_dir(out: Path, seed: int) -> Path:
    return Path(out) / f"seed{seed}"
