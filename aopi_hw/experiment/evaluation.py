"""The paper's test protocol (section IV-C) and the emulated robot it runs on.

- the goal streams and emulator seeds every command shares (demonstration and test goals);
- :func:`open_experiment_sim` and :func:`record_synthetic_demonstrations`: the experiment's
  emulator (with dead reckoning that drifts) and the synthetic teacher on it;
- :func:`evaluate_policy`: execute the policy to each test goal from the start pose, and
  score each execution: ``e_xy = |(xg - xr, yg - yr)|``, ``e_theta = |wrap(thg - thr)|``;
  success (strict) when the execution *ended at rest* by the policy (or the goal was
  reached) with ``e_xy < 1.0 m`` and ``e_theta < pi/2``; a run still moving at the time
  limit fails. The end-pose rule (bounds only, however the run ended) is reported beside it
  as ``end_pose_success_rate``. In simulation the final pose is the
  emulator's ground truth (what a person measuring the robot would find); the odometry pose
  is reported beside it.
"""

from __future__ import annotations

import csv
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np

from aopi_hw.control.episode import EpisodeResult, run_episode
from aopi_hw.control.loop import TerminationRules, TickRecord
from aopi_hw.control.session import Session
from aopi_hw.control.sources import PolicySource
from aopi_hw.errors import AopiError, InvalidGoalError
from aopi_hw.learning.observation import sample_goals
from aopi_hw.learning.policy import LWLPolicy, Predictor
from aopi_hw.store.dataset import Dataset
from rmp_can.limits import MotionLimits

log = logging.getLogger(__name__)

#: How a policy execution ends: the robot stopped (the policy's own "arrived"), or 45 s.
EXECUTION_RULES = TerminationRules(timeout_s=45.0, stopped_ticks=15, start_grace_s=1.5)
#: A synthetic demonstration ends when the teacher has stopped the robot (or after 60 s).
TEACH_RULES = TerminationRules(timeout_s=60.0, stopped_ticks=15, start_grace_s=2.0)


# --- the goal streams and emulator seeds every command shares ------------------------------
# One seed S gives the demonstration goals, a separate stream of test goals, and the
# emulator/teacher seeds of each episode, so `aopi demo --seed S`, `aopi teach --demos N
# --seed S`, `aopi evaluate --random N --seed S` and the experiment's baseline agree.

def demonstration_goals(seed: int, n: int) -> np.ndarray:
    """The demonstration goals of seed ``seed`` (within the paper's bounds)."""
    return sample_goals(np.random.default_rng(seed), n)


def test_goals(seed: int, n: int) -> np.ndarray:
    """The test set of seed ``seed``: its own stream, apart from the demonstration goals."""
    return sample_goals(np.random.default_rng([seed, 0x7E57]), n)


def demo_session_seed(seed: int, i: int) -> int:
    """Emulator and teacher seed of demonstration ``i``."""
    return seed * 1000 + i


def test_session_seed(seed: int, i: int) -> int:
    """Emulator seed of test execution ``i``."""
    return seed * 1000 + 500 + i


# --- the emulated robot of the experiment ---------------------------------------------------

@dataclass(frozen=True)
class SimRealism:
    """Dead reckoning that drifts, as on the real robot (the paper blames "rotational dead
    reckoning error accumulation" for its heading errors): how the true motion of the
    emulated robot departs from what its wheels (and so its odometry) report.

    ``slip_fraction``: mean longitudinal slip (the odometry over-reads distance by that
    fraction). ``slip_noise``: std of an extra random slip of each wheel every 10 ms (unequal
    slip turns the robot: heading error grows as a random walk with distance).
    ``turn_slip_fraction``: the fraction of the wheels' differential rotation the body does
    not make (tyre scrub).
    ``yaw_drift_sd_radps``: each emulated session draws a constant heading drift while
    driving from N(0, this) (a sloping floor, unequal tyres), seeded by the session seed.
    The ground truth is kept apart: successes are judged on it; the policy, the recorded
    observations and the advisor see the odometry. Defaults: the emulator's indoor
    magnitudes (``virtual_rmp.Realism.indoor``), the drift drawn per session.
    """

    slip_fraction: float = 0.01
    slip_noise: float = 0.02
    turn_slip_fraction: float = 0.05
    yaw_drift_sd_radps: float = 0.004

    @property
    def ideal(self) -> bool:
        return not (self.slip_fraction or self.slip_noise or self.turn_slip_fraction
                    or self.yaw_drift_sd_radps)

    def yaw_drift_radps(self, session_seed: int) -> float:
        """The constant heading drift of one emulated session (rad/s)."""
        if self.yaw_drift_sd_radps == 0.0:
            return 0.0
        return float(np.random.default_rng([int(session_seed), 0xD81F]).normal(
            0.0, self.yaw_drift_sd_radps))


#: The experiment's emulator (and ``aopi demo``'s: its baseline is the experiment's).
EXPERIMENT_REALISM = SimRealism()
#: An emulator whose odometry is exact (to the encoders' resolution).
IDEAL_REALISM = SimRealism(0.0, 0.0, 0.0, 0.0)


def open_experiment_sim(seed: int, model: str = "rmp200",
                        realism: SimRealism = EXPERIMENT_REALISM) -> Session:
    """An emulated session (:func:`aopi_hw.control.session.open_sim`, lockstep) with ``realism``.

    The one place that wires realism into the emulator (``open_sim(realism=...)``, a
    :class:`virtual_rmp.Realism` with this session's drawn heading drift)."""
    from aopi_hw.control.session import open_sim
    from virtual_rmp import Realism

    if realism.ideal:
        return open_sim(seed=seed, model=model)
    drift = realism.yaw_drift_radps(seed)
    real = Realism(slip_fraction=realism.slip_fraction, slip_noise=realism.slip_noise,
                   turn_slip_fraction=realism.turn_slip_fraction,
                   yaw_drift_radps=max(-0.5, min(0.5, drift)))
    return open_sim(seed=seed, model=model, realism=real)


def record_synthetic_demonstrations(dataset: Dataset | None, goals: np.ndarray, seed: int, *,
                                    model: str = "rmp200", meta: dict[str, object] | None = None,
                                    progress: Callable[[int, EpisodeResult], None] | None = None,
                                    realism: SimRealism = EXPERIMENT_REALISM,
                                    limits: MotionLimits | None = None
                                    ) -> list[EpisodeResult]:
    """The synthetic teacher drives a fresh emulated robot to each goal; each run is stored.
    ``limits``: the session's limits (teacher and safety layer; default MotionLimits())."""
    from aopi_hw.control.sources import SyntheticTeacher

    episodes = []
    for i, goal in enumerate(goals):
        sseed = demo_session_seed(seed, i)
        with open_experiment_sim(sseed, model, realism) as s:
            teacher = SyntheticTeacher(seed=sseed, pose_provider=s.ground_truth, limits=limits)
            ep = run_episode(s, teacher, tuple(goal), dataset=dataset, teacher="synthetic",
                             rules=TEACH_RULES, limits=limits,
                             meta={"seed": seed, "index": i, **(meta or {})})
        episodes.append(ep)
        if progress is not None:
            progress(i, ep)
    return episodes


def read_goals_csv(path: str) -> np.ndarray:
    """Goals from a CSV of ``x,y,theta`` rows (m, m, rad); a header row is allowed."""
    goals: list[list[float]] = []
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            for lineno, row in enumerate(csv.reader(fh), 1):
                if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
                    continue
                if len(row) != 3:
                    raise InvalidGoalError(
                        f"{path}:{lineno}: want 3 columns x,y,theta, got {len(row)}")
                try:
                    vals = [float(c) for c in row]
                except ValueError:
                    if lineno == 1 and not goals:
                        continue  # header
                    raise InvalidGoalError(f"{path}:{lineno}: not numbers: {row}") from None
                if not all(math.isfinite(v) for v in vals):
                    raise InvalidGoalError(f"{path}:{lineno}: goal values must be finite: {row}")
                goals.append(vals)
    except OSError as exc:
        raise AopiError(f"cannot read goals file {path}: {exc.strerror}") from exc
    if not goals:
        raise InvalidGoalError(f"{path}: no goals")
    return np.asarray(goals, dtype=float)


@dataclass(frozen=True)
class Evaluation:
    episodes: list[EpisodeResult]

    @property
    def success_rate(self) -> float:
        return float(np.mean([e.success for e in self.episodes])) if self.episodes else 0.0

    @property
    def end_pose_success_rate(self) -> float:
        """The lenient rule: final pose inside the bounds, however the run ended."""
        return (float(np.mean([e.end_pose_success for e in self.episodes]))
                if self.episodes else 0.0)

    @property
    def mean_position_error_m(self) -> float:
        return float(np.mean([e.position_error_m for e in self.episodes]))

    @property
    def mean_heading_error_rad(self) -> float:
        return float(np.mean([e.heading_error_rad for e in self.episodes]))

    def to_dict(self) -> dict[str, object]:
        return {"n_goals": len(self.episodes), "success_rate": self.success_rate,
                "end_pose_success_rate": self.end_pose_success_rate,
                "mean_position_error_m": self.mean_position_error_m,
                "mean_heading_error_rad": self.mean_heading_error_rad,
                "goals": [e.to_dict() for e in self.episodes]}

    def table(self) -> str:
        lines = [f"{'#':>3} {'goal x':>7} {'goal y':>7} {'goal th':>7} {'e_xy m':>7} "
                 f"{'e_th rad':>8} {'ok':>3} {'pose':>4} {'ticks':>5}  end"]
        for i, e in enumerate(self.episodes):
            g = e.result.goal
            lines.append(f"{i:>3} {g[0]:>7.2f} {g[1]:>7.2f} {g[2]:>7.2f} "
                         f"{e.position_error_m:>7.3f} {e.heading_error_rad:>8.3f} "
                         f"{'yes' if e.success else 'no':>3} "
                         f"{'in' if e.end_pose_success else 'out':>4} {e.result.ticks:>5}  "
                         f"{e.result.reason}")
        n = len(self.episodes)
        lines.append(f"success {100 * self.success_rate:.0f}% "
                     f"({sum(e.success for e in self.episodes)}/{n}; "
                     f"ended at rest inside the bounds), end-pose rule "
                     f"{100 * self.end_pose_success_rate:.0f}% "
                     f"({sum(e.end_pose_success for e in self.episodes)}/{n}), "
                     f"mean e_xy {self.mean_position_error_m:.3f} m, "
                     f"mean e_theta {self.mean_heading_error_rad:.3f} rad")
        return "\n".join(lines)


def evaluate_policy(policy: LWLPolicy | Predictor, goals: np.ndarray,
                    session_for: Callable[[int], Session], *,
                    dataset: Dataset | None = None, rules: TerminationRules = EXECUTION_RULES,
                    limits: MotionLimits | None = None, meta: dict[str, object] | None = None,
                    progress: Callable[[int, EpisodeResult], None] | None = None,
                    on_tick: Callable[[int, TickRecord], None] | None = None) -> Evaluation:
    """Execute ``policy`` to each goal (a fresh session from ``session_for(i)`` per goal).
    ``on_tick(i, tick_record)``: every tick of execution ``i`` (e.g. to plot the paths)."""
    episodes = []
    for i, goal in enumerate(np.asarray(goals, dtype=float)):
        with session_for(i) as session:
            ep = run_episode(session, PolicySource(policy), tuple(goal), dataset=dataset,
                             teacher="policy", rules=rules, limits=limits,
                             on_tick=None if on_tick is None else partial(on_tick, i),
                             meta={**(meta or {}), "purpose": "evaluation", "goal_index": i})
        episodes.append(ep)
        if progress is not None:
            progress(i, ep)
    return Evaluation(episodes)
