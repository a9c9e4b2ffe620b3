"""The nine advice-operators of the paper's Fig. 3, as pure functions over a segment.

An operator takes a :class:`Segment` (consecutive points of one execution: observations
(n, 3), actions (n, 2) ``[v_mps, w_radps]``, poses (n, 3), the goal (3,), times (n,)) and
returns a *new* segment of the same length holding the corrected points. Observation-modifying
operators change the observations (the executed actions are kept); action-modifying operators
change the actions (the observations are kept). The result is then added to D.

==  ==========================  ===========  =================================================
#   name                        parameter    mathematics (k = 0..n-1 over the segment)
==  ==========================  ===========  =================================================
0   reset_goal                  goal / None  z_k <- observe(pose_k, goal'); goal' defaults to
                                             the execution's final pose ("where you should have
                                             been going"); a_k unchanged
1   no_turning                  -            w_k <- 0
2   start_turning               cw | ccw     w_k <- -+ START_TURN_FRACTION * max_yaw_rate
3   smooth_rotational_speed     -            w_k <- mean(w_j : |j - k| <= SMOOTHING_HALF_WIDTH)
4   turn_tightness              less | more  w_k <- f * w_k, f = 1/TIGHTNESS_FACTOR (less) or
                                             TIGHTNESS_FACTOR (more); radius v/w scales by 1/f.
                                             If |f w_k| exceeds the limit, w_k is clipped and
                                             v_k scaled by the same ratio (radius kept)
5   no_translation              -            v_k <- 0
6   smooth_translational_speed  -            v_k <- mean(v_j : |j - k| <= SMOOTHING_HALF_WIDTH)
7   translational_acceleration  ac | de      v_k <- (1 + (k+1)/n) v_k (ac: 1.1, ..., 2.0 for n=10)
                                             v_k <- (1 - (k+1)/n) v_k (de: 0.9, ..., 0.0)
8   stop_all_motion             -            v_k <- 0, w_k <- 0
==  ==========================  ===========  =================================================

The moving average uses the points of the segment only (the window shrinks at its ends).
After every operator the actions are clipped to ``|v| <= max_linear_mps`` and
``|w| <= max_yaw_rate_radps`` (the session's :class:`~rmp_can.limits.MotionLimits`, the
same object the safety layer and the driver hold). Segments use Python half-open indices
``start:end`` everywhere. Plugins add operators through the entry-point group
``aopi_hw.operators`` (each entry point loads an
:class:`OperatorSpec`); they are loaded on the
first :func:`get` / :func:`list_operators` and a broken or clashing plugin is logged, not fatal.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from types import MappingProxyType
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from aopi_hw.errors import InvalidGoalError, OperatorError
from aopi_hw.learning.observation import Goal, observe_batch
from rmp_can.limits import MotionLimits

__all__ = [
    "clip_actions",
    "ENTRY_POINT_GROUP",
    "OPERATORS",
    "SMOOTHING_HALF_WIDTH",
    "START_TURN_FRACTION",
    "TIGHTNESS_FACTOR",
    "OperatorSpec",
    "Segment",
    "apply",
    "get",
    "list_operators",
]

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "aopi_hw.operators"
#: Operator 2: commanded yaw rate as a fraction of the limit (0.5 * 1.0 = 0.5 rad/s by default).
START_TURN_FRACTION = 0.5
#: Operators 3 and 6: half-width of the centred moving average, points (5 = +-1/6 s at 30 Hz).
SMOOTHING_HALF_WIDTH = 5
#: Operator 4: yaw-rate factor for "more" (tighter); "less" uses its inverse.
TIGHTNESS_FACTOR = 1.5


#: The limits operators clip to when none are given: the session's defaults.
DEFAULT_LIMITS = MotionLimits()


def clip_actions(actions: np.ndarray, limits: MotionLimits) -> np.ndarray:
    """A copy of actions (n, 2) with ``|v|`` and ``|w|`` clipped to the limits."""
    out = np.array(actions, dtype=float)
    np.clip(out[:, 0], -limits.max_linear_mps, limits.max_linear_mps, out=out[:, 0])
    np.clip(out[:, 1], -limits.max_yaw_rate_radps, limits.max_yaw_rate_radps, out=out[:, 1])
    return out


def _frozen(a: ArrayLike, shape: tuple[int | None, ...], name: str) -> np.ndarray:
    arr = np.array(a, dtype=float)
    if arr.ndim != len(shape) or any(s is not None and s != d
                                     for s, d in zip(shape, arr.shape, strict=True)):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise OperatorError(f"segment {name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise OperatorError(f"segment {name} must be finite")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Segment:
    """Consecutive points of one run (read-only arrays).

    ``observations`` (n, 3) [m**2, rad, rad]; ``actions`` (n, 2) [m/s, rad/s];
    ``poses`` (n, 3) [m, m, rad]; ``goal`` (3,) [m, m, rad]; ``times`` (n,) s, non-decreasing.
    n >= 1.
    """

    observations: np.ndarray
    actions: np.ndarray
    poses: np.ndarray
    goal: np.ndarray
    times: np.ndarray

    def __post_init__(self) -> None:
        z = _frozen(self.observations, (None, 3), "observations")
        n = z.shape[0]
        if n == 0:
            raise OperatorError("a segment needs at least one point")
        object.__setattr__(self, "observations", z)
        object.__setattr__(self, "actions", _frozen(self.actions, (n, 2), "actions"))
        object.__setattr__(self, "poses", _frozen(self.poses, (n, 3), "poses"))
        object.__setattr__(self, "goal", _frozen(self.goal, (3,), "goal"))
        t = _frozen(self.times, (n,), "times")
        if np.any(np.diff(t) < 0):
            raise OperatorError("segment times must be non-decreasing")
        object.__setattr__(self, "times", t)

    def __len__(self) -> int:
        return int(self.observations.shape[0])

    def slice(self, start: int, end: int) -> Segment:
        """Points ``start:end`` (half-open; 0 <= start < end <= n) as a new segment."""
        n = len(self)
        for name, v in (("start", start), ("end", end)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise OperatorError(f"segment {name} must be an integer, got {v!r}")
        if not (0 <= start < end <= n):
            if start >= end and 0 <= start <= n and 0 <= end <= n:
                raise OperatorError(
                    f"segment {start}:{end} is empty or reversed (need start < end)")
            raise OperatorError(
                f"segment {start}:{end} is out of range for a run of {n} points (valid 0:{n})")
        s = slice(int(start), int(end))
        return Segment(self.observations[s], self.actions[s], self.poses[s], self.goal,
                       self.times[s])

    def with_actions(self, actions: np.ndarray) -> Segment:
        """A copy with other actions."""
        return Segment(self.observations, actions, self.poses, self.goal, self.times)


OperatorFn = Callable[[Segment, object, MotionLimits], Segment]


@dataclass(frozen=True)
class OperatorSpec:
    """One registry entry. ``kind`` says what the operator modifies; ``choices`` lists the
    accepted parameter strings (None: no choice parameter; operator 0 takes an optional goal).
    Call it as ``spec(segment, param, limits)``."""

    number: int
    name: str
    description: str
    kind: Literal["observation", "action"]
    choices: tuple[str, ...] | None
    function: OperatorFn = field(repr=False)
    parameter_doc: str = ""

    def __call__(self, segment: Segment, param: object = None,
                 limits: MotionLimits = DEFAULT_LIMITS) -> Segment:
        if not isinstance(segment, Segment):
            raise OperatorError(
                f"operator {self.number} needs a Segment, got {type(segment).__name__}")
        if not isinstance(limits, MotionLimits):
            raise OperatorError(f"limits must be MotionLimits, got {type(limits).__name__}")
        if self.choices is not None:
            param = _choice(self, param)
        out = self.function(segment, param, limits)
        return out.with_actions(clip_actions(out.actions, limits))


def _choice(spec: OperatorSpec, param: object) -> str:
    assert spec.choices is not None
    if not isinstance(param, str) or param.strip().lower() not in spec.choices:
        raise OperatorError(
            f"operator {spec.number} ({spec.name}) needs a parameter in {list(spec.choices)}, "
            f"got {param!r}"
        )
    return param.strip().lower()


def _no_param(number: int, param: object) -> None:
    if param is not None:
        raise OperatorError(f"operator {number} takes no parameter, got {param!r}")


def _moving_average(x: np.ndarray, half_width: int) -> np.ndarray:
    """Centred mean over |j - k| <= half_width within the array (window shrinks at the ends)."""
    n = x.shape[0]
    c = np.concatenate([[0.0], np.cumsum(x)])
    k = np.arange(n)
    lo = np.maximum(k - half_width, 0)
    hi = np.minimum(k + half_width + 1, n)
    mean: np.ndarray = (c[hi] - c[lo]) / (hi - lo)
    return mean


# ----------------------------------------------------------------------------- operators
def reset_goal(segment: Segment, param: object, limits: MotionLimits) -> Segment:
    """Op 0: recompute every observation towards a new goal; actions unchanged.

    ``param``: a :class:`~aopi_hw.learning.observation.Goal` or 3 numbers
    (x_m, y_m, theta_rad); None
    means the segment's last pose (:func:`apply` passes the whole execution's final pose).
    """
    if param is None:
        goal = segment.poses[-1].copy()
    else:
        try:
            goal = Goal.from_any(param).as_array()  # type: ignore[arg-type]
        except InvalidGoalError as exc:
            raise OperatorError(f"operator 0 (reset_goal): {exc}") from exc
    z = observe_batch(segment.poses, goal)
    return Segment(z, segment.actions, segment.poses, goal, segment.times)


def no_turning(segment: Segment, param: object, limits: MotionLimits) -> Segment:
    """Op 1: rotational speed w_k <- 0 rad/s; translation unchanged."""
    _no_param(1, param)
    a = np.array(segment.actions)
    a[:, 1] = 0.0
    return segment.with_actions(a)


def start_turning(segment: Segment, param: object, limits: MotionLimits) -> Segment:
    """Op 2: w_k <- +START_TURN_FRACTION * max_yaw_rate ("ccw") or minus that ("cw")."""
    sign = 1.0 if param == "ccw" else -1.0
    a = np.array(segment.actions)
    a[:, 1] = sign * START_TURN_FRACTION * limits.max_yaw_rate_radps
    return segment.with_actions(a)


def smooth_rotational_speed(segment: Segment, param: object, limits: MotionLimits) -> Segment:
    """Op 3: w_k <- moving average of w over |j - k| <= SMOOTHING_HALF_WIDTH in the segment."""
    _no_param(3, param)
    a = np.array(segment.actions)
    a[:, 1] = _moving_average(a[:, 1], SMOOTHING_HALF_WIDTH)
    return segment.with_actions(a)


def turn_tightness(segment: Segment, param: object, limits: MotionLimits) -> Segment:
    """Op 4: w_k <- f * w_k with f = TIGHTNESS_FACTOR ("more") or 1/TIGHTNESS_FACTOR ("less").

    The turning radius v/w becomes radius/f. Where |f * w_k| would exceed the yaw-rate limit,
    w_k is set to the limit and v_k is scaled by the same ratio, so the requested radius is
    still achieved (more slowly) instead of silently turning less tightly.
    """
    f = TIGHTNESS_FACTOR if param == "more" else 1.0 / TIGHTNESS_FACTOR
    a = np.array(segment.actions)
    w_new = f * a[:, 1]
    over = np.abs(w_new) > limits.max_yaw_rate_radps
    if np.any(over):
        ratio = limits.max_yaw_rate_radps / np.abs(w_new[over])
        a[over, 0] *= ratio
        w_new[over] *= ratio
    a[:, 1] = w_new
    return segment.with_actions(a)


def no_translation(segment: Segment, param: object, limits: MotionLimits) -> Segment:
    """Op 5: translational speed v_k <- 0 m/s; rotation unchanged."""
    _no_param(5, param)
    a = np.array(segment.actions)
    a[:, 0] = 0.0
    return segment.with_actions(a)


def smooth_translational_speed(segment: Segment, param: object, limits: MotionLimits) -> Segment:
    """Op 6: v_k <- moving average of v over |j - k| <= SMOOTHING_HALF_WIDTH in the segment."""
    _no_param(6, param)
    a = np.array(segment.actions)
    a[:, 0] = _moving_average(a[:, 0], SMOOTHING_HALF_WIDTH)
    return segment.with_actions(a)


def translational_acceleration(segment: Segment, param: object, limits: MotionLimits) -> Segment:
    """Op 7 (the paper's): v_k <- (1 + (k+1)/n) v_k for "ac" (n = 10: 1.1, 1.2, ..., 2.0);
    the mirrored ramp v_k <- (1 - (k+1)/n) v_k for "de" (0.9, 0.8, ..., 0.0: slows to a stop at
    the segment's end). Rotational speed unchanged; v is then clipped to the limit."""
    n = len(segment)
    ramp = (np.arange(n) + 1.0) / n
    factor = 1.0 + ramp if param == "ac" else 1.0 - ramp
    a = np.array(segment.actions)
    a[:, 0] *= factor
    return segment.with_actions(a)


def stop_all_motion(segment: Segment, param: object, limits: MotionLimits) -> Segment:
    """Op 8: v_k <- 0 m/s and w_k <- 0 rad/s."""
    _no_param(8, param)
    return segment.with_actions(np.zeros_like(segment.actions))


_BUILTIN = (
    OperatorSpec(0, "reset_goal", "Reset goal, recompute observation", "observation", None,
                 reset_goal,
                 "optional goal (x_m, y_m, theta_rad); default: the execution's final pose"),
    OperatorSpec(1, "no_turning", "No turning", "action", None, no_turning),
    OperatorSpec(2, "start_turning", "Start turning [cw/ccw]", "action", ("cw", "ccw"),
                 start_turning, "cw = clockwise (w < 0), ccw = counter-clockwise (w > 0)"),
    OperatorSpec(3, "smooth_rotational_speed", "Smooth rotational speed", "action", None,
                 smooth_rotational_speed),
    OperatorSpec(4, "turn_tightness", "Turn [less/more] tightly", "action", ("less", "more"),
                 turn_tightness, "less = larger turning radius, more = smaller"),
    OperatorSpec(5, "no_translation", "No translation", "action", None, no_translation),
    OperatorSpec(6, "smooth_translational_speed", "Smooth translational speed", "action", None,
                 smooth_translational_speed),
    OperatorSpec(7, "translational_acceleration", "Translational [ac/de]celeration", "action",
                 ("ac", "de"), translational_acceleration, "ac = accelerate, de = decelerate"),
    OperatorSpec(8, "stop_all_motion", "Stop all motion", "action", None, stop_all_motion),
)

#: The paper's nine operators by number (read-only). Plugins are in :func:`list_operators`.
OPERATORS: Mapping[int, OperatorSpec] = MappingProxyType({op.number: op for op in _BUILTIN})

_registry: dict[int, OperatorSpec] | None = None


def _load_registry() -> dict[int, OperatorSpec]:
    global _registry
    if _registry is not None:
        return _registry
    reg = dict(OPERATORS)
    try:
        eps = list(entry_points(group=ENTRY_POINT_GROUP))
    except Exception:  # a broken installation must not take the operators down
        log.exception("could not list entry points of group %s", ENTRY_POINT_GROUP)
        eps = []
    for ep in eps:
        try:
            spec = ep.load()
            if callable(spec) and not isinstance(spec, OperatorSpec):
                spec = spec()
            if not isinstance(spec, OperatorSpec):
                raise TypeError(f"loaded {type(spec).__name__}, expected OperatorSpec")
        except Exception:
            log.exception("ignoring broken advice-operator plugin %r", ep.name)
            continue
        names = {op.name for op in reg.values()}
        if spec.number in reg or spec.name in names:
            log.error("ignoring advice-operator plugin %r: number %d or name %r already taken",
                      ep.name, spec.number, spec.name)
            continue
        reg[spec.number] = spec
    _registry = reg
    return reg


def list_operators() -> list[OperatorSpec]:
    """Every operator (the paper's nine, then plugins) in number order."""
    return [spec for _, spec in sorted(_load_registry().items())]


def get(number_or_name: int | str) -> OperatorSpec:
    """The operator with this number (``7``, ``"7"``) or name (``"translational_acceleration"``;
    case, spaces and dashes are forgiven). Raises :class:`OperatorError` if unknown."""
    reg = _load_registry()
    key = number_or_name
    if isinstance(key, str) and key.strip().isdigit():
        key = int(key.strip())
    if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
        if int(key) in reg:
            return reg[int(key)]
    elif isinstance(key, str):
        norm = key.strip().lower().replace("-", "_").replace(" ", "_")
        for spec in reg.values():
            if spec.name == norm:
                return spec
    known = ", ".join(f"{s.number} {s.name}" for _, s in sorted(reg.items()))
    raise OperatorError(f"unknown advice-operator {number_or_name!r}; known: {known}")


def apply(
    op: OperatorSpec | int | str,
    run: Segment,
    start: int,
    end: int,
    param: object = None,
    limits: MotionLimits = DEFAULT_LIMITS,
) -> Segment:
    """Apply ``op`` to points ``start:end`` (half-open, 0 <= start < end <= len(run)) of a run.

    Returns the corrected points (length end - start); ``run`` is not modified. For operator 0
    a missing goal defaults to the run's final pose.
    """
    spec = op if isinstance(op, OperatorSpec) else get(op)
    seg = run.slice(start, end)
    if spec.number == 0 and param is None and spec is OPERATORS[0]:
        param = run.poses[-1].copy()
    return spec(seg, param, limits)
