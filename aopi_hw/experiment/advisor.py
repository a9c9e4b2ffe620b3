"""The synthetic advisor: a stand-in for the person at the advising terminal.

It sees exactly what that person sees (:class:`ExecutionView`): the executed 2-D path with
the robot's heading along it, the speeds along the path (the app's two timelines), the
final pose and the goal beside it. It never sees the policy, the observations, the dataset's
other runs or the test goals. From the view it decides whether the execution was poor and,
if so, which of the paper's nine advice-operators to apply to which segments (never a
teleoperation). The advice is committed through :class:`aopi_hw.advise.core.Advising` -- the
same code path as ``aopi advise`` and the terminal app -- by :func:`commit_review`.

A review reads the screen for every situation in :data:`RULES` (a table) and gives one
piece of advice per situation found, on the segment where it happened, up to
``max_advice`` pieces; where two situations claim overlapping points, the earlier row of the
table wins (the later advice is dropped). Each row is what a person reading the screen
would say:

=======================  ==============================================  ====================
rule                     what the screen shows                           advice
=======================  ==============================================  ====================
passed_good_pose         at some moment it stood on the goal pointing    8 stop all motion
                         the right way, and went on                      there (0.5 s)
overshoot                came within NEAR_M fast, then got more than     7 decelerate on the
                         OVERSHOOT_M farther away                        1.5 s up to closest
wrong_turn_direction     rotated for > 1 s the long way round: near the  2 start turning the
                         goal away from the goal's heading, far from it  other way, there
                         away from a goal behind it
circling                 kept moving near the goal (> CIRCLE_S s within  8 stop all motion at
                         NEAR_M) without settling                        its best moment there
                                                                         (if about the right
                                                                         heading), and 5 no
                                                                         translation where it
                                                                         turned the right way
                                                                         (else 2 start turning
                                                                         that way)
wrong_heading            stopped near the goal, the arrow wrong          2 start turning on the
                                                                         stop, towards the
                                                                         goal's heading
stopped_short            stopped > NEAR_M away with the goal ahead,      7 accelerate on the
                         after driving there                             last moving 1.5 s
went_elsewhere           stopped > NEAR_M away, the goal not ahead,      0 reset goal to the
                         after a smooth drive                            final pose, on the
                                                                         final approach and
                                                                         stop (<= 3 s + stop)
never_moved              it did not leave the start                      2 start turning
                                                                         towards the goal
wide_turn                turned towards a goal to the side, but so       4 turn more tightly
                         wide that it stayed to the side for > 1.5 s     on that stretch
tight_turn               looped (> 1.5 turns of heading at a small       4 turn less tightly
                         radius) away from the goal                      on the loop
turned_off_line          drove with the goal straight ahead, far away,   1 no turning on that
                         and turned hard off that line                   stretch
hesitation               crawled (slower than SLOW_MPS) for > 1 s far    7 accelerate on the
                         from a goal ahead, then went on                 crawl
jerky_speed              translational speed see-sawing                  6 smooth translational
                                                                         speed, there
jerky_rotation           rotational speed see-sawing                     3 smooth rotational
                                                                         speed, there
=======================  ==============================================  ====================

An execution is *good* ("leave as is") when it stopped within GOOD_M of the goal with the
heading within GOOD_RAD and its speeds did not see-saw (the two *jerky* rows are also read
on runs that ended on the goal); anything else is poor, whether or not an operator fits (a run that
wandered off and timed out far away: no operator can say that -- ``no_operator_fits``; the
teleoperating teacher, who judges the same way, would demonstrate that goal).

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
from typing import Protocol

import numpy as np

from aopi_hw.advise.core import Advising, Execution, Selection
from aopi_hw.learning.operators import OPERATORS
from rmp_can.angles import wrap_array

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
    theta_rad] (the path and the heading arrows; its last row is the final pose);
    ``speeds`` (n, 2) [v_mps, w_radps] along the path (the timelines); ``goal`` (3,)
    [m, m, rad].
    """

    run_id: int
    goal: np.ndarray
    times_s: np.ndarray
    path: np.ndarray
    speeds: np.ndarray

    @classmethod
    def from_execution(cls, ex: Execution) -> ExecutionView:
        """The view of a loaded execution: path, speeds, goal -- not the observations."""
        return cls(ex.run_id, np.array(ex.info.goal, dtype=float), np.array(ex.points.t_s),
                   np.array(ex.points.poses), np.array(ex.points.actions))

    def __len__(self) -> int:
        return int(self.path.shape[0])

    @property
    def distance_m(self) -> np.ndarray:
        """Distance of each point to the goal position (m)."""
        d: np.ndarray = np.hypot(self.goal[0] - self.path[:, 0], self.goal[1] - self.path[:, 1])
        return d

    @property
    def heading_error_rad(self) -> np.ndarray:
        """Signed wrap(goal heading - heading) per point (rad; > 0: should turn ccw)."""
        return wrap_array(self.goal[2] - self.path[:, 2])

    @property
    def bearing_rad(self) -> np.ndarray:
        """Where the goal lies as seen from the robot (rad, 0 = straight ahead, > 0 left)."""
        dx, dy = self.goal[0] - self.path[:, 0], self.goal[1] - self.path[:, 1]
        return wrap_array(np.arctan2(dy, dx) - self.path[:, 2])


# ----------------------------------------------------------------------------- what is said
@dataclass(frozen=True)
class Advice:
    """One piece of advice: operator ``op`` (0-8) with ``param`` on ``selection``."""

    op: int
    param: str | None          # a choice ('cw', 'ac', 'more', ...) or none
    selection: Selection
    rule: str

    def __post_init__(self) -> None:
        if self.op not in OPERATORS:  # the nine, never a teleoperation or a plugin
            raise ValueError(f"the synthetic advisor only uses the nine operators, got {self.op!r}")


@dataclass(frozen=True)
class Review:
    """The advisor's verdict on one execution: poor or not, which rules, what advice.

    ``rule``: ``"good"``, ``"no_operator_fits"``, or the rules that gave advice joined by
    ``+`` in table order."""

    run_id: int
    rule: str
    poor: bool
    advice: tuple[Advice, ...] = ()
    features: dict[str, float] = field(default_factory=dict)

    @property
    def rules(self) -> tuple[str, ...]:
        return tuple(self.rule.split("+"))

    def to_dict(self) -> dict[str, object]:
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
    """What a person calls near, good, stopped, jerky... (m, rad, s, m/s, rad/s; points at
    30 Hz)."""

    good_m: float = 0.3            # "on the goal"
    good_rad: float = 0.35         # "pointing the right way" (20 deg)
    acceptable_rad: float = 0.6    # "about the right way" (34 deg): stop there if circling
    near_m: float = 0.6            # "near the goal"
    far_m: float = 1.0             # "far from the goal"
    overshoot_m: float = 0.4       # got this much farther than its closest approach
    overshoot_mps: float = 0.1     # ... having arrived at the closest point at least this fast
    ahead_rad: float = math.pi / 3  # the goal is "ahead" of the robot
    behind_rad: float = math.pi / 2  # the goal is "behind" the robot
    straight_rad: float = 0.2      # the goal is "straight ahead"
    still_mps: float = 0.03        # a flat speed timeline
    still_radps: float = 0.06
    still_points: int = 10         # the run ends with this many still points: "it stopped"
    moved_m: float = 0.3           # it drove at least this far ("after driving there")
    never_moved_m: float = 0.1     # it drove less than this: "it never left the start"
    circle_s: float = 5.0          # moving near the goal for longer than this: circling
    turning_radps: float = 0.2     # "it was turning"
    hard_turn_radps: float = 0.5   # "it turned hard"
    wrong_turn_points: int = 30    # a wrong-way rotation this long (1 s) is noticed
    side_rad: float = 0.6          # the goal is "to the side" beyond this bearing
    wide_turn_points: int = 45     # to the side, turning, for this long (1.5 s): too wide
    loop_rad: float = 3 * math.pi  # heading swept in one direction: "it looped"
    loop_radius_m: float = 0.5     # ... at a turning radius below this
    slow_mps: float = 0.12         # crawling
    hesitate_points: int = 30      # crawling this long (1 s) far from the goal: hesitation
    cruise_mps: float = 0.2        # "then it went on" (faster than this afterwards)
    jerk_window: int = 30          # speeds judged over 1 s windows
    jerk_reversals: int = 6        # see-saw: this many reversals of the trend in a window
    jerk_mps: float = 0.04         # ... of at least this size (translational)
    jerk_radps: float = 0.12       # ... (rotational)
    stop_points: int = 15          # op 8 segment length (0.5 s)
    turn_points: int = 30          # op 2 / op 5 segment length cap (1 s)
    approach_points: int = 45      # op 7 de: points before the closest approach (1.5 s)
    accel_points: int = 45         # op 7 ac: last moving points (1.5 s)
    reset_points: int = 90         # op 0: the final approach (3 s) before the stop
    smooth_turn_rad: float = 4 * math.pi  # total |turning| of a "smooth drive"
    max_advice: int = 4            # pieces of advice per execution at most


@dataclass(frozen=True)
class Features:
    """The quantities the rules read off the screen (all from the view)."""

    n: int
    d: np.ndarray
    eth: np.ndarray
    bearing: np.ndarray
    v: np.ndarray
    w: np.ndarray
    still: np.ndarray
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
    turn = np.abs(wrap_array(np.diff(view.path[:, 2])))
    k_min = int(np.argmin(d))
    bearing = view.bearing_rad
    return Features(n, d, eth, bearing, v, w, still, float(d[-1]), float(eth[-1]), bool(stopped),
                    k if stopped else n, k_min, float(d[k_min]), float(np.sum(steps)),
                    near_moving, float(np.sum(turn)), float(bearing[-1]))


def _turn_dir(angle: float) -> str:
    return "ccw" if angle > 0 else "cw"


def _runs(mask: np.ndarray, min_len: int = 1) -> list[tuple[int, int]]:
    """Half-open index runs where ``mask`` is true, at least ``min_len`` long."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(m[1:] != m[:-1])
    return [(int(s), int(e)) for s, e in zip(edges[::2], edges[1::2], strict=True)
            if e - s >= min_len]


def _longest(runs: list[tuple[int, int]]) -> tuple[int, int] | None:
    return max(runs, key=lambda r: r[1] - r[0]) if runs else None


Piece = tuple[int, str | None, int, int]   # (op, param, start, end)
RuleFn = Callable[[ExecutionView, Features, Thresholds], "list[Piece]"]


@dataclass(frozen=True)
class Rule:
    """A row of the table: ``advise`` returns the advice for the situation it looks for
    (a list of (op, param, start, end); empty when the situation does not occur)."""

    name: str
    says: str
    advise: RuleFn
    on_good: bool = False   # also read on runs that ended on the goal (quality complaints)


def _passed_good_pose(view: ExecutionView, f: Features, th: Thresholds) -> list[Piece]:
    good = (f.d < th.good_m) & (np.abs(f.eth) < th.good_rad) & ~f.still
    idx = np.flatnonzero(good[: f.still_from])
    if idx.size == 0:
        return []
    k = int(idx[0])
    return [(8, None, k, min(k + th.stop_points, f.n))]


def _overshoot(view: ExecutionView, f: Features, th: Thresholds) -> list[Piece]:
    k = f.k_min
    if not (f.d_min < th.near_m and k < f.n - 1 and abs(f.v[k]) >= th.overshoot_mps
            and float(np.max(f.d[k:])) > f.d_min + th.overshoot_m):
        return []
    e = k + 1
    return [(7, "de", max(0, e - th.approach_points), e)]


def _wrong_turn_direction(view: ExecutionView, f: Features, th: Thresholds) -> list[Piece]:
    turning = np.abs(f.w) > th.turning_radps
    near = f.d < th.near_m
    away_near = near & turning & (np.abs(f.eth) > th.good_rad) & (np.sign(f.w) != np.sign(f.eth))
    away_far = ~near & turning & (np.abs(f.bearing) > th.behind_rad) \
        & (np.sign(f.w) != np.sign(f.bearing))
    out: list[Piece] = []
    for mask, ref in ((away_near, f.eth), (away_far, f.bearing)):
        r = _longest(_runs(mask[: f.still_from], th.wrong_turn_points))
        if r is not None:
            s, e = r
            out.append((2, _turn_dir(float(ref[s])), s, min(e, s + th.turn_points)))
    return out


def _circling(view: ExecutionView, f: Features, th: Thresholds) -> list[Piece]:
    if f.near_moving_s <= th.circle_s:
        return []
    near = f.d < th.near_m
    out: list[Piece] = []
    # "stop there": the best moment it passed, if that was close enough to call it arrived
    ok = near & ~f.still & (np.abs(f.eth) < th.acceptable_rad)
    ok[f.still_from:] = False
    if np.any(ok):
        cost = np.where(ok, f.d / th.near_m + np.abs(f.eth) / th.acceptable_rad, np.inf)
        k = int(np.argmin(cost))
        out.append((8, None, k, min(k + th.stop_points, f.n)))
    right_way = near & (np.sign(f.w) == np.sign(f.eth)) & (np.abs(f.w) > th.still_radps)
    r = _longest(_runs(right_way))
    if r is not None:
        s, e = r
        out.append((5, None, s, min(e, s + th.turn_points)))
    else:
        s = int(np.flatnonzero(near)[0])
        out.append((2, _turn_dir(float(f.eth[s])), s, min(s + th.turn_points, f.n)))
    return out


def _wrong_heading(view: ExecutionView, f: Features, th: Thresholds) -> list[Piece]:
    if not (f.stopped and f.final_d < th.near_m and abs(f.final_eth) >= th.good_rad):
        return []
    s = max(f.still_from, f.n - th.turn_points)
    return [(2, _turn_dir(f.final_eth), s, f.n)]


def _stopped_short(view: ExecutionView, f: Features, th: Thresholds) -> list[Piece]:
    if not (f.stopped and f.final_d >= th.near_m and abs(f.final_bearing) < th.ahead_rad
            and f.moved_m >= th.moved_m):
        return []
    moving = np.flatnonzero(np.abs(f.v[: f.still_from]) >= th.still_mps)
    if moving.size == 0:
        return []
    e = int(moving[-1]) + 1
    return [(7, "ac", max(0, e - th.accel_points), e)]


def _went_elsewhere(view: ExecutionView, f: Features, th: Thresholds) -> list[Piece]:
    if not (f.stopped and f.final_d >= th.near_m and abs(f.final_bearing) >= th.ahead_rad
            and f.moved_m >= th.moved_m and f.total_turn_rad < th.smooth_turn_rad):
        return []
    # "that was a good way to get *there*": the final approach and the stop
    return [(0, None, max(0, f.still_from - th.reset_points), f.n)]


def _never_moved(view: ExecutionView, f: Features, th: Thresholds) -> list[Piece]:
    if f.moved_m >= th.never_moved_m or abs(float(f.bearing[0])) < th.straight_rad:
        return []
    return [(2, _turn_dir(float(f.bearing[0])), 0, min(f.n, th.turn_points))]


def _wide_turn(view: ExecutionView, f: Features, th: Thresholds) -> list[Piece]:
    mask = ((f.d > th.near_m) & (np.abs(f.bearing) > th.side_rad)
            & (np.abs(f.bearing) < th.behind_rad) & (np.abs(f.v) > th.cruise_mps)
            & (np.abs(f.w) > th.still_radps) & (np.sign(f.w) == np.sign(f.bearing)))
    r = _longest(_runs(mask[: f.still_from], th.wide_turn_points))
    if r is None:
        return []
    s, e = r
    return [(4, "more", s, min(e, s + th.wide_turn_points))]


def _tight_turn(view: ExecutionView, f: Features, th: Thresholds) -> list[Piece]:
    radius = np.abs(f.v) / np.maximum(np.abs(f.w), 1e-9)
    dpsi = wrap_array(np.diff(view.path[:, 2]))
    dpsi = np.concatenate([dpsi, [0.0]])
    for sign in (1.0, -1.0):
        mask = ((f.d > th.near_m) & (np.abs(f.v) > th.still_mps) & (radius < th.loop_radius_m)
                & (sign * f.w > th.turning_radps))
        for s, e in _runs(mask[: f.still_from]):
            if abs(float(np.sum(dpsi[s:e]))) > th.loop_rad:
                return [(4, "less", s, min(e, s + 2 * th.turn_points))]
    return []


def _turned_off_line(view: ExecutionView, f: Features, th: Thresholds) -> list[Piece]:
    moving = (f.d > th.far_m) & (np.abs(f.v) > th.cruise_mps)
    for sign in (1.0, -1.0):
        hard = moving & (sign * f.w > th.hard_turn_radps)
        for s, e in _runs(hard[: f.still_from], th.stop_points):
            b0, b1 = abs(float(f.bearing[s])), abs(float(f.bearing[e - 1]))
            if b0 < th.straight_rad and b1 > b0 + th.straight_rad:  # turned the goal off the nose
                return [(1, None, s, min(e, s + th.turn_points))]
    return []


def _hesitation(view: ExecutionView, f: Features, th: Thresholds) -> list[Piece]:
    crawl = ((f.d > th.far_m) & (np.abs(f.bearing) < th.ahead_rad)
             & (f.v >= th.still_mps) & (f.v < th.slow_mps))
    for s, e in _runs(crawl[: f.still_from], th.hesitate_points):
        if e < f.n and float(np.max(f.v[e:])) > th.cruise_mps:
            return [(7, "ac", s, min(e, s + th.accel_points))]
    return []


def _jerky(x: np.ndarray, amp: float, th: Thresholds, end: int) -> tuple[int, int] | None:
    """The 1-s window with the most reversals of the trend of ``x`` (each of at least
    ``amp``), if it has at least ``th.jerk_reversals``."""
    if end < th.jerk_window + 2:
        return None
    dx = np.diff(x[:end])
    big = np.abs(dx) >= amp / 2
    sgn = np.sign(dx) * big
    rev = np.zeros(end, dtype=int)
    nz = np.flatnonzero(sgn)
    if nz.size >= 2:
        flips = nz[1:][sgn[nz[1:]] != sgn[nz[:-1]]]
        rev[flips] = 1
    c = np.concatenate([[0], np.cumsum(rev)])
    counts = c[th.jerk_window:] - c[:-th.jerk_window]
    k = int(np.argmax(counts))
    if counts[k] < th.jerk_reversals:
        return None
    return k, k + th.jerk_window


def _jerky_speed(view: ExecutionView, f: Features, th: Thresholds) -> list[Piece]:
    r = _jerky(f.v, th.jerk_mps, th, f.still_from)
    return [] if r is None else [(6, None, r[0], r[1])]


def _jerky_rotation(view: ExecutionView, f: Features, th: Thresholds) -> list[Piece]:
    r = _jerky(f.w, th.jerk_radps, th, f.still_from)
    return [] if r is None else [(3, None, r[0], r[1])]


#: The rule table, in order of precedence (see the module doc).
RULES: tuple[Rule, ...] = (
    Rule("passed_good_pose", "8 stop all motion where it stood on the goal pointing right",
         _passed_good_pose),
    Rule("overshoot", "7 decelerate on the approach to the closest point", _overshoot),
    Rule("tight_turn", "4 turn less tightly where it looped", _tight_turn),
    Rule("wrong_turn_direction", "2 start turning the other way where it turned the long way "
         "round", _wrong_turn_direction),
    Rule("circling", "8 stop all motion at its best moment near the goal, and 5 no translation "
         "where it turned towards the goal heading (else 2 start turning that way)", _circling),
    Rule("wrong_heading", "2 start turning towards the goal heading where it stopped",
         _wrong_heading),
    Rule("stopped_short", "7 accelerate on the last moving stretch", _stopped_short),
    Rule("went_elsewhere", "0 reset goal to the final pose on the final approach and stop",
         _went_elsewhere),
    Rule("never_moved", "2 start turning towards the goal at the start", _never_moved),
    Rule("wide_turn", "4 turn more tightly where the goal stayed to the side", _wide_turn),
    Rule("turned_off_line", "1 no turning where it turned off a straight line to the goal",
         _turned_off_line),
    Rule("hesitation", "7 accelerate where it crawled towards a goal ahead", _hesitation),
    Rule("jerky_speed", "6 smooth translational speed where it see-sawed", _jerky_speed, True),
    Rule("jerky_rotation", "3 smooth rotational speed where it see-sawed", _jerky_rotation,
         True),
)


def is_good(f: Features, th: Thresholds) -> bool:
    """Stopped on the goal, pointing the right way: "leave as is"."""
    return f.stopped and f.final_d < th.good_m and abs(f.final_eth) < th.good_rad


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
        th = self.th
        f = features(view, th)
        good = is_good(f, th)
        rng = np.random.default_rng([self.seed, int(view.run_id)])
        taken: list[tuple[int, int]] = []
        advice: list[Advice] = []
        fired: list[str] = []
        for rule in self.rules:
            if good and not rule.on_good:
                continue
            for op, param, s, e in rule.advise(view, f, th):
                if len(advice) >= th.max_advice:
                    break
                s, e = max(0, int(s)), min(f.n, int(e))
                if e <= s or any(s < te and ts < e for ts, te in taken):
                    continue
                taken.append((s, e))
                advice.append(Advice(op, param, self._click(rng, s, e, f.n), rule.name))
                if rule.name not in fired:
                    fired.append(rule.name)
        if good and not advice:
            return Review(view.run_id, "good", False, (), f.summary())
        name = "+".join(fired) if fired else "no_operator_fits"
        return Review(view.run_id, name, True, tuple(advice), f.summary())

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
