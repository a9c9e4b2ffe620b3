"""The synthetic advisor: a stand-in for the person at the advising terminal.

It sees exactly what that person sees (:class:`ExecutionView`): the executed 2-D path with
the robot's heading along it, the speeds along the path (the app's two timelines) and the
goal beside the final pose. It never sees the policy, the dataset's other runs or the test
goals. From the view it decides whether the execution was poor and, if so, which of the
paper's nine advice-operators to apply to which segment (never a teleoperation). The
advice is committed through :class:`aopi_hw.advise.core.Advising` -- the same code path as
``aopi advise`` and the terminal app -- by :func:`commit_review`.

The rules are a table (:data:`RULES`), tried in order; the first whose condition holds
gives the advice. Each rule is what a person reading the screen would say:

====================  =============================================  ======================
rule                  what the screen shows                          advice
====================  =============================================  ======================
good                  stopped within GOOD_M of the goal, heading     none ("leave as is")
                      within GOOD_RAD of the goal's arrow
passed_good_pose      at some point it stood on the goal, pointing   8 stop all motion on
                      the right way, and went on                     STOP_POINTS from there
circling              it kept moving near the goal (> CIRCLE_S s     5 no translation where
                      within NEAR_M) without settling                it turned the right way
                                                                     (else 2 start turning)
wrong_heading         stopped near the goal (NEAR_M), arrow wrong    2 start turning
                                                                     (towards the goal's
                                                                     heading) on the stop
overshoot             came within NEAR_M, then ended > OVERSHOOT_M   7 decelerate on the
                      farther away, stopped                          approach to the closest
                                                                     point
stopped_short         stopped > NEAR_M away with the goal ahead      7 accelerate on the
                      (|bearing| < AHEAD_RAD) after driving there    last moving stretch
went_elsewhere        stopped > NEAR_M away, the goal not ahead,     0 reset goal to the
                      after a smooth drive                           final pose, whole run
no_operator_fits      anything else (never moved, wandered off and   none: the nine
                      timed out)                                     operators cannot say it
====================  =============================================  ======================

Determinism: rules are pure functions of the view; the only randomness is a person's
imprecise clicking -- each segment end is moved by up to ``jitter_points`` points, drawn
from a generator seeded by ``seed`` and the run id, so a review is a function of
(seed, view). A person can replace this class: anything with ``name`` and
``review(view) -> Review`` works with :mod:`aopi_hw.experiment.protocol`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from aopi_hw.advise.core import Advising, Execution, Selection
from aopi_hw.observation import wrap_angle
from aopi_hw.operators import OPERATORS

__all__ = [
    "Advice",
    "AdvisorLike",
    "ExecutionView",
    "Review",
    "RULES",
    "Rule",
    "SyntheticAdvisor",
    "Thresholds",
    "commit_review",
]

log = logging.getLogger(__name__)


# ----------------------------------------------------------------------------- what is seen
@dataclass(frozen=True, eq=False)
class ExecutionView:
    """What the advising terminal shows of one execution, and nothing else.

    ``times_s`` (n,) s since the start; ``path`` (n, 3) the recorded poses [x_m, y_m,
    theta_rad] (the path and the heading arrows); ``speeds`` (n, 2) [v_mps, w_radps] along
    the path (the timelines); ``goal`` (3,) [m, m, rad].
    """

    run_id: int
    goal: np.ndarray
    times_s: np.ndarray
    path: np.ndarray
    speeds: np.ndarray

    @classmethod
    def from_execution(cls, ex: Execution) -> "ExecutionView":
        """The view of a loaded execution: path, speeds, goal -- not the observations."""
        return cls(ex.run_id, np.array(ex.info.goal, dtype=float), np.array(ex.points.t_s),
                   np.array(ex.points.poses), np.array(ex.points.actions))

    def __len__(self) -> int:
        return int(self.path.shape[0])

    @property
    def distance_m(self) -> np.ndarray:
        """Distance of each point to the goal position (m)."""
        return np.hypot(self.goal[0] - self.path[:, 0], self.goal[1] - self.path[:, 1])

    @property
    def heading_error_rad(self) -> np.ndarray:
        """Signed wrap(goal heading - heading) per point (rad; > 0: should turn ccw)."""
        return np.asarray(wrap_angle(self.goal[2] - self.path[:, 2]), dtype=float)

    @property
    def bearing_rad(self) -> np.ndarray:
        """Where the goal lies as seen from the robot (rad, 0 = straight ahead)."""
        dx, dy = self.goal[0] - self.path[:, 0], self.goal[1] - self.path[:, 1]
        return np.asarray(wrap_angle(np.arctan2(dy, dx) - self.path[:, 2]), dtype=float)


# ----------------------------------------------------------------------------- what is said
@dataclass(frozen=True)
class Advice:
    """One piece of advice: operator ``op`` (0-8) with ``param`` on ``selection``."""

    op: int
    param: Any
    selection: Selection
    rule: str

    def __post_init__(self) -> None:
        if self.op not in OPERATORS:  # the nine, never a teleoperation or a plugin
            raise ValueError(f"the synthetic advisor only uses the nine operators, got {self.op!r}")


@dataclass(frozen=True)
class Review:
    """The advisor's verdict on one execution: poor or not, which rule, what advice."""

    run_id: int
    rule: str
    poor: bool
    advice: tuple[Advice, ...] = ()
    features: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"run_id": self.run_id, "rule": self.rule, "poor": self.poor,
                "advice": [{"op": a.op, "param": a.param, "segment": str(a.selection),
                            "rule": a.rule} for a in self.advice],
                "features": {k: round(float(v), 4) for k, v in self.features.items()}}


class AdvisorLike(Protocol):
    """What the protocol needs of an advisor (synthetic, or a person behind a UI)."""

    name: str

    def review(self, view: ExecutionView) -> Review: ...


# ----------------------------------------------------------------------------- the rules
@dataclass(frozen=True)
class Thresholds:
    """What a person calls near, good, stopped... (m, rad, s, points at 30 Hz)."""

    good_m: float = 0.3            # "on the goal"
    good_rad: float = 0.35         # "pointing the right way" (20 deg)
    near_m: float = 0.6            # "near the goal"
    overshoot_m: float = 0.4       # ended this much beyond its closest approach
    ahead_rad: float = math.pi / 3  # the goal is "ahead" of the robot
    still_mps: float = 0.03        # a flat speed timeline
    still_radps: float = 0.06
    still_points: int = 10         # the run ends with this many still points: "it stopped"
    moved_m: float = 0.3           # it drove at least this far ("after driving there")
    circle_s: float = 5.0          # moving near the goal for longer than this: circling
    stop_points: int = 15          # op 8 segment length (0.5 s)
    turn_points: int = 30          # op 2 / op 5 segment length cap (1 s)
    approach_points: int = 45      # op 7 de: points before the closest approach (1.5 s)
    accel_points: int = 45         # op 7 ac: last moving points (1.5 s)
    smooth_turn_rad: float = 4 * math.pi  # total |turning| of a "smooth drive"


@dataclass(frozen=True)
class Features:
    """The quantities the rules read off the screen (all from the view)."""

    n: int
    d: np.ndarray
    eth: np.ndarray
    final_d: float
    final_eth: float
    stopped: bool
    still_from: int          # first index of the final still stretch (n if not stopped)
    k_min: int
    d_min: float
    moved_m: float
    near_moving_s: float
    total_turn_rad: float
    final_bearing: float

    def summary(self) -> dict[str, float]:
        return {"final_d_m": self.final_d, "final_eth_rad": self.final_eth,
                "stopped": float(self.stopped), "d_min_m": self.d_min,
                "moved_m": self.moved_m, "near_moving_s": self.near_moving_s,
                "total_turn_rad": self.total_turn_rad}


def features(view: ExecutionView, th: Thresholds) -> Features:
    n = len(view)
    d, eth = view.distance_m, view.heading_error_rad
    v, w = view.speeds[:, 0], view.speeds[:, 1]
    still = (np.abs(v) < th.still_mps) & (np.abs(w) < th.still_radps)
    k = n
    while k > 0 and still[k - 1]:
        k -= 1
    stopped = (n - k) >= min(th.still_points, n)
    dt = float(np.median(np.diff(view.times_s))) if n > 1 else 1.0 / 30.0
    near_moving = float(np.sum((d < th.near_m) & ~still) * dt)
    steps = np.hypot(np.diff(view.path[:, 0]), np.diff(view.path[:, 1]))
    turn = np.abs(np.asarray(wrap_angle(np.diff(view.path[:, 2])), dtype=float))
    k_min = int(np.argmin(d))
    return Features(n, d, eth, float(d[-1]), float(eth[-1]), bool(stopped), k if stopped else n,
                    k_min, float(d[k_min]), float(np.sum(steps)), near_moving, float(np.sum(turn)),
                    float(view.bearing_rad[-1]))


def _turn_dir(eth: float) -> str:
    return "ccw" if eth > 0 else "cw"


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index runs where ``mask`` is true."""
    out, start = [], None
    for i, m in enumerate(mask.tolist() + [False]):
        if m and start is None:
            start = i
        elif not m and start is not None:
            out.append((start, i))
            start = None
    return out


RuleFn = Callable[[ExecutionView, Features, Thresholds], "list[tuple[int, Any, int, int]] | None"]


@dataclass(frozen=True)
class Rule:
    """A row of the table: ``advise`` returns None (the rule does not apply) or a list of
    (op, param, start, end) -- empty for "leave as is"; ``poor`` says whether the rule means
    the execution was poor (a teleoperating teacher would then demonstrate this goal)."""

    name: str
    poor: bool
    says: str
    advise: RuleFn


def _good(view: ExecutionView, f: Features, th: Thresholds) -> list | None:
    if f.stopped and f.final_d < th.good_m and abs(f.final_eth) < th.good_rad:
        return []
    return None


def _passed_good_pose(view: ExecutionView, f: Features, th: Thresholds) -> list | None:
    good = (f.d < th.good_m) & (np.abs(f.eth) < th.good_rad)
    idx = np.flatnonzero(good[: f.still_from])
    if idx.size == 0:
        return None
    k = int(idx[0])
    return [(8, None, k, min(k + th.stop_points, f.n))]


def _circling(view: ExecutionView, f: Features, th: Thresholds) -> list | None:
    if f.near_moving_s <= th.circle_s:
        return None
    near = f.d < th.near_m
    w = view.speeds[:, 1]
    right_way = near & (np.sign(w) == np.sign(f.eth)) & (np.abs(w) > th.still_radps)
    runs = _runs(right_way)
    if runs:
        s, e = max(runs, key=lambda r: r[1] - r[0])
        return [(5, None, s, min(e, s + th.turn_points))]
    s = int(np.flatnonzero(near)[0])
    return [(2, _turn_dir(float(f.eth[s])), s, min(s + th.turn_points, f.n))]


def _wrong_heading(view: ExecutionView, f: Features, th: Thresholds) -> list | None:
    if not (f.stopped and f.final_d < th.near_m and abs(f.final_eth) >= th.good_rad):
        return None
    s = max(f.still_from, f.n - th.turn_points)
    return [(2, _turn_dir(f.final_eth), s, f.n)]


def _overshoot(view: ExecutionView, f: Features, th: Thresholds) -> list | None:
    if not (f.stopped and f.d_min < th.near_m and f.final_d > f.d_min + th.overshoot_m):
        return None
    e = f.k_min + 1
    return [(7, "de", max(0, e - th.approach_points), e)]


def _stopped_short(view: ExecutionView, f: Features, th: Thresholds) -> list | None:
    if not (f.stopped and f.final_d >= th.near_m and abs(f.final_bearing) < th.ahead_rad
            and f.moved_m >= th.moved_m):
        return None
    e = f.still_from
    moving = np.flatnonzero(np.abs(view.speeds[:e, 0]) >= th.still_mps)
    if moving.size == 0:
        return None
    e = int(moving[-1]) + 1
    return [(7, "ac", max(0, e - th.accel_points), e)]


def _went_elsewhere(view: ExecutionView, f: Features, th: Thresholds) -> list | None:
    if not (f.stopped and f.final_d >= th.near_m and f.moved_m >= th.moved_m
            and f.total_turn_rad < th.smooth_turn_rad):
        return None
    return [(0, None, 0, f.n)]


def _fallthrough(view: ExecutionView, f: Features, th: Thresholds) -> list | None:
    return []


#: The rule table, tried in order (see the module doc).
RULES: tuple[Rule, ...] = (
    Rule("good", False, "leave as is", _good),
    Rule("passed_good_pose", True, "8 stop all motion where it stood on the goal pointing right",
         _passed_good_pose),
    Rule("circling", True, "5 no translation where it turned towards the goal heading "
         "(else 2 start turning that way)", _circling),
    Rule("wrong_heading", True, "2 start turning towards the goal heading where it stopped",
         _wrong_heading),
    Rule("overshoot", True, "7 decelerate on the approach to the closest point", _overshoot),
    Rule("stopped_short", True, "7 accelerate on the last moving stretch", _stopped_short),
    Rule("went_elsewhere", True, "0 reset goal to the final pose, whole run", _went_elsewhere),
    Rule("no_operator_fits", True, "nothing the nine operators can say", _fallthrough),
)


class SyntheticAdvisor:
    """Reviews executions with :data:`RULES` (see the module doc).

    ``seed``: the clicking imprecision's seed; ``jitter_points``: how far (points) a
    segment end may land from the intended one; ``rules`` / ``thresholds``: the table.
    """

    def __init__(self, *, seed: int = 0, jitter_points: int = 2,
                 thresholds: Thresholds | None = None, rules: Sequence[Rule] = RULES,
                 name: str = "synthetic-advisor") -> None:
        self.seed = int(seed)
        self.jitter_points = int(jitter_points)
        self.th = thresholds or Thresholds()
        self.rules = tuple(rules)
        self.name = name

    def review(self, view: ExecutionView) -> Review:
        """The verdict on ``view``: a function of (seed, view) only."""
        f = features(view, self.th)
        rng = np.random.default_rng([self.seed, int(view.run_id)])
        for rule in self.rules:
            out = rule.advise(view, f, self.th)
            if out is None:
                continue
            advice = tuple(Advice(op, param, self._click(rng, s, e, f.n), rule.name)
                           for op, param, s, e in out)
            return Review(view.run_id, rule.name, rule.poor, advice, f.summary())
        return Review(view.run_id, "none", False, (), f.summary())

    def _click(self, rng: np.random.Generator, start: int, end: int, n: int) -> Selection:
        """A person's selection of start:end: each end a few points off, kept valid."""
        j = self.jitter_points
        if j > 0 and end - start > 2 * j + 1:
            start += int(rng.integers(-j, j + 1))
            end += int(rng.integers(-j, j + 1))
        start = min(max(0, start), n - 1)
        end = min(max(start + 1, end), n)
        return Selection(start, end)


def commit_review(advising: Advising, execution: Execution, review: Review) -> list[int]:
    """Commit every piece of the review's advice through the advising core (the terminal's
    code path); returns the advice ids. "Leave as is" when there is none."""
    if not review.advice:
        advising.leave_as_is(execution)
        return []
    return [advising.commit(execution, a.op, a.param, a.selection) for a in review.advice]
