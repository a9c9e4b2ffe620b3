"""The paper's observation of the spatial-positioning task (section IV-A).

A pose is ``(x_m, y_m, theta_rad)`` in the world frame, a goal ``(xg_m, yg_m, thetag_rad)``.
With the goal vector ``(xv, yv) = (xg - x, yg - y)`` the observation is::

    z0 = xv**2 + yv**2                      squared distance to the goal, m**2, >= 0
    z1 = wrap(atan2(yv, xv) - theta)        bearing of the goal in the robot frame, rad
    z2 = wrap(thetag - theta)               heading error, rad

``wrap`` maps to (-pi, pi]. At the goal position (distance below :data:`AT_GOAL_EPS_M`)
the bearing is undefined; it is *defined* to be 0 here so the observation is finite and
deterministic. Actions are ``(translational_mps, rotational_radps)``, CCW-positive.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from aopi_hw.errors import InvalidGoalError
from rmp_can.angles import angle_diff, wrap_array, wrap_mod

__all__ = [
    "AT_GOAL_EPS_M",
    "HEADING_LIMIT_RAD",
    "PAPER_GOAL_BOUNDS",
    "WORKSPACE_LIMIT_M",
    "check_workspace",
    "Goal",
    "observe",
    "observe_batch",
    "parse_goal",
    "sample_goals",
]

TWO_PI = 2.0 * math.pi
#: A pose or goal given as three numbers (a sequence or a numpy array of shape (3,)).
Triple = Sequence[float] | np.ndarray

#: Below this distance to the goal (m) the bearing z1 is defined as 0.
AT_GOAL_EPS_M = 1e-9

#: Goal sampling bounds of the paper (section IV-B): x_m, y_m, theta_rad, each (low, high).
PAPER_GOAL_BOUNDS: tuple[tuple[float, float], tuple[float, float], tuple[float, float]] = (
    (-0.33, 4.5),
    (-4.0, 0.17),
    (-3.1, 1.1),
)


#: The sane outer range of a goal the user gives (commands, goal files, advice): |x|, |y| <=
#: 50 m (ten times the paper's goal bounds: far beyond any lab, far below where float
#: arithmetic on poses would lose centimetres) and |theta| <= 2 pi (one turn either way).
WORKSPACE_LIMIT_M = 50.0
HEADING_LIMIT_RAD = TWO_PI


def check_workspace(goal: Goal | ArrayLike, where: str = "goal") -> Goal:
    """``goal`` as a :class:`Goal` if finite and within the sane range (|x_m|, |y_m| <=
    :data:`WORKSPACE_LIMIT_M`, |theta_rad| <= :data:`HEADING_LIMIT_RAD`), else
    :class:`~aopi_hw.errors.InvalidGoalError` naming ``where`` and the range."""
    g = Goal.from_any(goal)
    for name, value, limit, unit in (("x", g.x_m, WORKSPACE_LIMIT_M, "m"),
                                     ("y", g.y_m, WORKSPACE_LIMIT_M, "m"),
                                     ("theta", g.theta_rad, HEADING_LIMIT_RAD, "rad")):
        if abs(value) > limit:
            raise InvalidGoalError(
                f"{where} {name} = {value:g} {unit} is outside the workspace (|x|, |y| <= "
                f"{WORKSPACE_LIMIT_M:g} m, |theta| <= 2 pi rad; the paper's goals lie in "
                f"x [-0.33, 4.5] m, y [-4.0, 0.17] m)")
    return g


@dataclass(frozen=True)
class Goal:
    """A target pose: position ``x_m``, ``y_m`` (m) and heading ``theta_rad`` (rad)."""

    x_m: float
    y_m: float
    theta_rad: float

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "theta_rad"):
            value = getattr(self, name)
            try:
                f = float(value)
            except (TypeError, ValueError) as exc:
                raise InvalidGoalError(f"goal {name} is not a number: {value!r}") from exc
            if not math.isfinite(f):
                raise InvalidGoalError(f"goal {name} must be finite, got {value!r}")
            object.__setattr__(self, name, f)

    def as_array(self) -> np.ndarray:
        """The goal as a float array ``[x_m, y_m, theta_rad]`` of shape (3,)."""
        return np.array([self.x_m, self.y_m, self.theta_rad], dtype=float)

    @classmethod
    def from_any(cls, goal: Goal | ArrayLike) -> Goal:
        """Accept a :class:`Goal` or any length-3 sequence/array of numbers."""
        if isinstance(goal, Goal):
            return goal
        arr = np.asarray(goal, dtype=float) if not isinstance(goal, str) else None
        if arr is None or arr.shape != (3,):
            raise InvalidGoalError(
                f"a goal needs exactly 3 numbers (x_m, y_m, theta_rad), got {goal!r}")
        return cls(float(arr[0]), float(arr[1]), float(arr[2]))


def parse_goal(text: str) -> Goal:
    """Parse ``"X,Y,THETA"`` (m, m, rad; whitespace allowed) into a :class:`Goal`.

    Raises :class:`~aopi_hw.errors.InvalidGoalError` on a wrong number of fields, a field that
    is not a number, or a non-finite value (``nan``, ``inf``).
    """
    if not isinstance(text, str):
        raise InvalidGoalError(f"goal must be text 'X,Y,THETA', got {type(text).__name__}")
    fields = [f.strip() for f in text.split(",")]
    if len(fields) != 3:
        raise InvalidGoalError(
            f"goal must be 'X,Y,THETA' (metres, metres, radians), got {len(fields)} field(s) "
            f"in {text!r}"
        )
    values: list[float] = []
    for name, field in zip(("X", "Y", "THETA"), fields, strict=True):
        try:
            v = float(field)
        except ValueError as exc:
            raise InvalidGoalError(f"goal {name} is not a number: {field!r} in {text!r}") from exc
        if not math.isfinite(v):
            raise InvalidGoalError(f"goal {name} must be finite, got {field!r} in {text!r}")
        values.append(v)
    return Goal(*values)


def _goal_array(goal: Goal | ArrayLike) -> np.ndarray:
    if isinstance(goal, Goal):
        return goal.as_array()
    g = np.asarray(goal, dtype=float)
    if g.shape != (3,):
        raise InvalidGoalError(f"goal must have shape (3,), got {g.shape}")
    if not np.all(np.isfinite(g)):
        raise InvalidGoalError(f"goal must be finite, got {g.tolist()}")
    return g


def observe_batch(poses: ArrayLike, goal: Goal | ArrayLike) -> np.ndarray:
    """Observations for poses of shape (N, 3) ``[x_m, y_m, theta_rad]`` towards one goal.

    Returns an (N, 3) float array ``[z0 (m**2), z1 (rad), z2 (rad)]``; see the module doc.
    """
    p = np.asarray(poses, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"poses must have shape (N, 3), got {p.shape}")
    g = _goal_array(goal)
    xv = g[0] - p[:, 0]
    yv = g[1] - p[:, 1]
    d2 = xv * xv + yv * yv
    at_goal = d2 < AT_GOAL_EPS_M * AT_GOAL_EPS_M
    bearing = np.where(at_goal, 0.0, wrap_array(np.arctan2(yv, xv) - p[:, 2]))
    heading = wrap_array(g[2] - p[:, 2])
    return np.column_stack([d2, np.asarray(bearing, dtype=float), np.asarray(heading, dtype=float)])


def observe(pose: Triple, goal: Goal | Triple) -> np.ndarray:
    """The observation (shape (3,)) of one pose ``[x_m, y_m, theta_rad]`` towards ``goal``.

    Scalar math (this runs every control tick); equal bit for bit to :func:`observe_batch`
    (tested)."""
    if len(pose) != 3:
        raise ValueError(f"pose must have shape (3,), got {np.shape(pose)}")
    x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
    g = goal.as_array() if isinstance(goal, Goal) else goal
    if len(g) != 3:
        raise InvalidGoalError(f"goal must have shape (3,), got {np.shape(g)}")
    gx, gy, gth = float(g[0]), float(g[1]), float(g[2])
    if not (math.isfinite(gx) and math.isfinite(gy) and math.isfinite(gth)):
        raise InvalidGoalError(f"goal must be finite, got {[gx, gy, gth]}")
    xv, yv = gx - x, gy - y
    d2 = xv * xv + yv * yv
    # np.arctan2, not math.atan2: numpy's loop can differ from libm by an ulp
    bearing = (0.0 if d2 < AT_GOAL_EPS_M * AT_GOAL_EPS_M
               else wrap_mod(float(np.arctan2(yv, xv)) - th))
    return np.array((d2, bearing, wrap_mod(gth - th)))  # wrap_mod: observe_batch's bits


def pose_errors(goal: Triple, pose: Triple) -> tuple[float, float]:
    """The paper's accuracy (section IV-C): ``e_xy = |(xg - xr, yg - yr)|`` (m) and
    ``e_theta = |wrap(thg - thr)|`` (rad)."""
    return (math.hypot(goal[0] - pose[0], goal[1] - pose[1]),
            abs(angle_diff(float(goal[2]), float(pose[2]))))


def sample_goals(
    rng: np.random.Generator,
    n: int,
    bounds: Sequence[tuple[float, float]] = PAPER_GOAL_BOUNDS,
) -> np.ndarray:
    """Draw ``n`` goals uniformly within ``bounds`` ((low, high) for x_m, y_m, theta_rad).

    Returns an (n, 3) array; deterministic for a seeded ``rng``.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    b = np.asarray(bounds, dtype=float)
    if b.shape != (3, 2) or np.any(b[:, 1] < b[:, 0]):
        raise ValueError(f"bounds must be three (low, high) pairs with low <= high, got {bounds!r}")
    return rng.uniform(b[:, 0], b[:, 1], size=(n, 3))
