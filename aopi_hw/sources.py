"""Action sources for the control loop: the LWL policy and the synthetic teacher.

Both implement :class:`aopi_hw.loop.ActionSource` (``name``, ``start(goal, t_s)``,
``act(tick) -> SourceAction``), as the joystick teleop source does, so demonstrations by a
person and by the synthetic teacher are recorded by the same code.

The synthetic teacher
---------------------
A person with a joystick driving a Segway to a pose is smooth: translation and rotation
are coupled (no turning on the spot after arriving, the paper's section IV-A), speeds are
limited, reactions lag and the stick is not held perfectly still. The teacher models that
with the smooth pose-stabilising law of Aicardi et al. (1995, "Closed loop steering of
unicycle-like vehicles via Lyapunov techniques"), in polar coordinates about the goal:

    e = |goal - p|,  psi = atan2(goal - p),  alpha = wrap(psi - theta),  phi = wrap(psi - theta_g)
    v = gamma * cos(alpha) * e
    w = k * alpha + gamma * (cos(alpha) sin(alpha) / alpha) * (alpha + h * phi)

which converges to e = alpha = phi = 0, i.e. arrives along the goal heading. Then:

- both speeds are scaled down together when either exceeds its limit (the curvature w/v is
  kept, so the path shape does not change when saturating);
- a reaction lag of ``lag_s`` (a FIFO of commands);
- Ornstein-Uhlenbeck noise on each speed (time constant ``noise_tau_s``), seeded;
- stick acceleration limits, and a stop once the pose is "good enough" for a person
  (``tolerance_m``, ``tolerance_rad``).

It sees ``pose_provider()`` when given (in simulation: the ground truth a person standing
next to the robot sees), else the robot's odometry.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from aopi_hw.loop import SourceAction, TickInput
from aopi_hw.observation import wrap_angle


def _wrap(a: float) -> float:
    return float(wrap_angle(a))


@dataclass(frozen=True, slots=True)
class TeacherParams:
    """Gains (Aicardi et al.), limits and imperfections of the synthetic teacher."""

    gamma: float = 0.4          # 1/s, translational gain
    k: float = 1.4              # 1/s, heading gain
    h: float = 1.2              # approach-heading weight
    max_linear_mps: float = 0.6
    max_yaw_rate_radps: float = 1.0
    max_linear_accel_mps2: float = 0.8
    max_yaw_accel_radps2: float = 2.5
    lag_s: float = 0.2          # reaction lag
    noise_linear_mps: float = 0.02
    noise_yaw_radps: float = 0.04
    noise_tau_s: float = 0.6
    tolerance_m: float = 0.12
    tolerance_rad: float = 0.15
    min_linear_mps: float = 0.06   # a person does not creep: below this near the goal, stop


def pose_law(pose: tuple[float, float, float], goal: tuple[float, float, float],
             p: TeacherParams) -> tuple[float, float]:
    """The noiseless, unlagged, saturated Aicardi law (m/s, rad/s)."""
    dx, dy = goal[0] - pose[0], goal[1] - pose[1]
    e = math.hypot(dx, dy)
    psi = math.atan2(dy, dx) if e > 1e-9 else pose[2]
    alpha = _wrap(psi - pose[2])
    phi = _wrap(psi - goal[2])
    v = p.gamma * math.cos(alpha) * e
    sinc = math.cos(alpha) * (math.sin(alpha) / alpha if abs(alpha) > 1e-9 else 1.0)
    w = p.k * alpha + p.gamma * sinc * (alpha + p.h * phi)
    scale = max(abs(v) / p.max_linear_mps, abs(w) / p.max_yaw_rate_radps, 1.0)
    return v / scale, w / scale


class SyntheticTeacher:
    """Stands in for the person with the joystick (see the module docstring)."""

    name = "synthetic"
    kind = "demonstration"

    def __init__(self, params: TeacherParams | None = None, *, seed: int = 0,
                 period_s: float = 1.0 / 30.0,
                 pose_provider: Callable[[], tuple[float, float, float]] | None = None) -> None:
        self.p = params or TeacherParams()
        self.period_s = period_s
        self.rng = np.random.default_rng(seed)
        self.pose_provider = pose_provider
        self._goal = (0.0, 0.0, 0.0)
        self._lag: deque[tuple[float, float]] = deque()
        self._noise = [0.0, 0.0]
        self._cmd = (0.0, 0.0)
        self._arrived = False

    def start(self, goal: tuple[float, float, float], t_s: float) -> None:
        self._goal = goal
        n = max(0, int(round(self.p.lag_s / self.period_s)))
        self._lag = deque([(0.0, 0.0)] * n)
        self._noise = [0.0, 0.0]
        self._cmd = (0.0, 0.0)
        self._arrived = False

    def act(self, tick: TickInput) -> SourceAction:
        p, dt = self.p, self.period_s
        pose = self.pose_provider() if self.pose_provider is not None else tick.pose
        e = math.hypot(self._goal[0] - pose[0], self._goal[1] - pose[1])
        e_th = abs(_wrap(self._goal[2] - pose[2]))
        if e < p.tolerance_m and e_th < p.tolerance_rad:
            self._arrived = True
        if self._arrived:
            target = (0.0, 0.0)
        else:
            target = pose_law(pose, self._goal, p)
            if e < 3 * p.tolerance_m and abs(target[0]) < p.min_linear_mps \
                    and e_th < 2 * p.tolerance_rad:
                self._arrived = True
                target = (0.0, 0.0)
        # reaction lag
        self._lag.append(target)
        lagged = self._lag.popleft()
        # Ornstein-Uhlenbeck stick noise (zero once the teacher lets go of the stick)
        a = math.exp(-dt / p.noise_tau_s)
        s = math.sqrt(1 - a * a)
        for i, sigma in enumerate((p.noise_linear_mps, p.noise_yaw_radps)):
            self._noise[i] = a * self._noise[i] + s * sigma * float(self.rng.standard_normal())
        if lagged == (0.0, 0.0) and self._arrived:
            wanted = (0.0, 0.0)
        else:
            wanted = (lagged[0] + self._noise[0], lagged[1] + self._noise[1])
        # stick acceleration limits
        dv = max(-p.max_linear_accel_mps2 * dt, min(p.max_linear_accel_mps2 * dt,
                                                     wanted[0] - self._cmd[0]))
        dw = max(-p.max_yaw_accel_radps2 * dt, min(p.max_yaw_accel_radps2 * dt,
                                                   wanted[1] - self._cmd[1]))
        self._cmd = (self._cmd[0] + dv, self._cmd[1] + dw)
        return SourceAction(self._cmd[0], self._cmd[1],
                            extra={"teacher_pose": list(pose), "arrived": self._arrived})


class PolicySource:
    """The LWL policy as an action source. ``policy`` has ``predict_with_info(z)``
    (an :class:`aopi_hw.policy.LWLPolicy`, or a ``PolicyCache`` via ``get()``); an
    out-of-support observation gives the policy's defined fallback (zero by default) and is
    flagged in the tick's ``extra``."""

    name = "policy"
    kind = "execution"

    def __init__(self, policy: Any) -> None:
        self._policy = policy
        self.out_of_support_ticks = 0

    def start(self, goal: tuple[float, float, float], t_s: float) -> None:
        self.out_of_support_ticks = 0

    def act(self, tick: TickInput) -> SourceAction:
        pol = self._policy.get() if hasattr(self._policy, "get") else self._policy
        pred = pol.predict_with_info(tick.observation)
        if pred.out_of_support:
            self.out_of_support_ticks += 1
        a = pred.action
        return SourceAction(float(a[0]), float(a[1]),
                            extra={"out_of_support": bool(pred.out_of_support)})


class ConstantSource:
    """A fixed action for a fixed time (bring-up and tests)."""

    name = "constant"
    kind = "execution"

    def __init__(self, linear_mps: float, yaw_rate_radps: float, duration_s: float) -> None:
        self.action = (linear_mps, yaw_rate_radps)
        self.duration_s = duration_s

    def start(self, goal: tuple[float, float, float], t_s: float) -> None:
        pass

    def act(self, tick: TickInput) -> SourceAction:
        if tick.t_s >= self.duration_s:
            return SourceAction(0.0, 0.0, done="duration")
        return SourceAction(*self.action)
