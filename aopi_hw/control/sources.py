"""Action sources for the control loop: the LWL policy and the synthetic teacher.

Both implement :class:`aopi_hw.control.loop.ActionSource` (``name``, ``start(goal, t_s)``,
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

which converges to e = alpha = phi = 0, i.e. arrives along the goal heading. A person is not
that law, and the policy must not be able to read the teacher's action off its own
observation (the teacher would then be an oracle of the learner's input, and more
demonstrations would always be the best teacher). So, as a person does:

- **its own view**: the teacher acts on where it *sees* the robot -- ``pose_provider()``
  (in simulation the ground truth a person beside the robot sees), else the odometry -- plus
  a slowly wandering error of its eye (Ornstein-Uhlenbeck, ``view_sigma_m`` /
  ``view_sigma_rad``, time constant ``view_tau_s``). The recorded observation is the robot's
  odometry, which drifts on its own (wheel slip, yaw drift): demonstrations pair an
  odometric observation with an action chosen from a different view of the pose;
- **per-demonstration variation**: each demonstration draws its own gains (gamma, k, h each
  scaled by ``exp(N(0, gain_spread))``), its own reaction delay (uniform in
  ``lag_s +- lag_spread_s``) and its own cruising speed (``speed_fraction`` of the limit
  scaled by ``exp(N(0, gain_spread / 2))``), as one person's runs differ from day to day;
- **a turn-then-drive habit**: with probability ``turn_first_prob`` per demonstration,
  when the goal is more than ``turn_first_rad`` off the nose the teacher first turns on the
  spot towards it (until within ``turn_done_rad``), then drives with the smooth law;
- both speeds scaled down together when either exceeds its limit (the curvature w/v is
  kept), a reaction lag (a FIFO of commands), Ornstein-Uhlenbeck stick noise, stick
  acceleration limits, and a stop once the pose *looks* good enough (``tolerance_m``,
  ``tolerance_rad``).

Speed and acceleration limits come from a limits object (attributes ``max_linear_mps``,
``max_yaw_rate_radps``, ``max_linear_accel_mps2``, ``max_yaw_accel_radps2``; the session's
:class:`~rmp_can.limits.MotionLimits` by default): a person teaching drives at a fraction
of them (``speed_fraction``, ``yaw_fraction``, ``accel_fraction``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from aopi_hw.control.loop import SourceAction, TickInput
from aopi_hw.learning.policy import LWLPolicy, PolicyCache, Predictor, TrajectoryQueries
from rmp_can.angles import wrap_mod  # the observation's bits, in scalar math
from rmp_can.limits import MotionLimits


@dataclass(frozen=True, slots=True)
class TeacherParams:
    """Gains (Aicardi et al.), habits and imperfections of the synthetic teacher.

    Units: gains 1/s (gamma, k) and 1 (h); fractions of the limits in (0, 1]; s; m; rad.
    """

    gamma: float = 0.4          # 1/s, translational gain
    k: float = 1.4              # 1/s, heading gain
    h: float = 1.2              # approach-heading weight
    speed_fraction: float = 0.6     # cruising: of limits.max_linear_mps (0.6 of 1.0 m/s)
    yaw_fraction: float = 0.9       # of limits.max_yaw_rate_radps (0.9 of 1.0 rad/s)
    accel_fraction: float = 0.55    # of both acceleration limits (0.8 m/s^2, 2.2 rad/s^2)
    lag_s: float = 0.2          # reaction delay, nominal
    lag_spread_s: float = 0.1   # per demonstration: delay uniform in lag_s +- this
    gain_spread: float = 0.15   # per demonstration: log-normal spread of the gains
    turn_first_prob: float = 0.5    # per demonstration: has the turn-then-drive habit
    turn_first_rad: float = 1.2     # goal farther off the nose than this: turn first
    turn_done_rad: float = 0.35     # ... until it is within this
    view_sigma_m: float = 0.04      # the eye's position error (per axis, stationary sd)
    view_sigma_rad: float = 0.04    # the eye's heading error
    view_tau_s: float = 3.0         # how slowly that error wanders
    noise_linear_mps: float = 0.02
    noise_yaw_radps: float = 0.04
    noise_tau_s: float = 0.6
    tolerance_m: float = 0.12
    tolerance_rad: float = 0.15
    min_linear_mps: float = 0.06   # a person does not creep: below this near the goal, stop


@dataclass(frozen=True, slots=True)
class DemoStyle:
    """What one demonstration draws (see :class:`SyntheticTeacher`)."""

    gamma: float
    k: float
    h: float
    max_linear_mps: float
    max_yaw_rate_radps: float
    lag_s: float
    turn_first: bool


def pose_law(pose: tuple[float, float, float], goal: tuple[float, float, float],
             style: DemoStyle) -> tuple[float, float]:
    """The noiseless, unlagged, saturated Aicardi law (m/s, rad/s)."""
    dx, dy = goal[0] - pose[0], goal[1] - pose[1]
    e = math.hypot(dx, dy)
    psi = math.atan2(dy, dx) if e > 1e-9 else pose[2]
    alpha = wrap_mod(psi - pose[2])
    phi = wrap_mod(psi - goal[2])
    v = style.gamma * math.cos(alpha) * e
    sinc = math.cos(alpha) * (math.sin(alpha) / alpha if abs(alpha) > 1e-9 else 1.0)
    w = style.k * alpha + style.gamma * sinc * (alpha + style.h * phi)
    scale = max(abs(v) / style.max_linear_mps, abs(w) / style.max_yaw_rate_radps, 1.0)
    return v / scale, w / scale


class SyntheticTeacher:
    """Stands in for the person with the joystick (see the module docstring).

    ``limits``: the speed and acceleration limits (default :class:`MotionLimits`);
    ``seed``: every random draw (the demonstration's style, the eye, the stick);
    ``pose_provider``: what the person sees (default: the robot's odometry).
    """

    name = "synthetic"
    kind = "demonstration"

    def __init__(self, params: TeacherParams | None = None, *, seed: int = 0,
                 period_s: float = 1.0 / 30.0, limits: MotionLimits | None = None,
                 pose_provider: Callable[[], tuple[float, float, float]] | None = None) -> None:
        self.p = params or TeacherParams()
        self.limits = limits if limits is not None else MotionLimits()
        self.period_s = period_s
        self.rng = np.random.default_rng(seed)
        self.pose_provider = pose_provider
        self._goal = (0.0, 0.0, 0.0)
        self._lag: deque[tuple[float, float]] = deque()
        self._noise = [0.0, 0.0]
        self._view = [0.0, 0.0, 0.0]
        self._cmd = (0.0, 0.0)
        self._arrived = False
        self._turning_first = False
        self.style = self._draw_style()

    def _draw_style(self) -> DemoStyle:
        p, lim, rng = self.p, self.limits, self.rng
        g = np.exp(rng.normal(0.0, p.gain_spread, 3)) if p.gain_spread > 0 else np.ones(3)
        pace = math.exp(rng.normal(0.0, p.gain_spread / 2)) if p.gain_spread > 0 else 1.0
        lag = p.lag_s + (rng.uniform(-p.lag_spread_s, p.lag_spread_s)
                         if p.lag_spread_s > 0 else 0.0)
        turn_first = bool(rng.random() < p.turn_first_prob)
        return DemoStyle(p.gamma * float(g[0]), p.k * float(g[1]), p.h * float(g[2]),
                         min(lim.max_linear_mps, p.speed_fraction * pace * lim.max_linear_mps),
                         min(lim.max_yaw_rate_radps, p.yaw_fraction * lim.max_yaw_rate_radps),
                         max(0.0, lag), turn_first)

    def start(self, goal: tuple[float, float, float], t_s: float) -> None:
        self._goal = goal
        n = max(0, int(round(self.style.lag_s / self.period_s)))
        self._lag = deque([(0.0, 0.0)] * n)
        self._noise = [0.0, 0.0]
        p = self.p
        self._view = [float(self.rng.normal(0.0, p.view_sigma_m)),
                      float(self.rng.normal(0.0, p.view_sigma_m)),
                      float(self.rng.normal(0.0, p.view_sigma_rad))]
        self._cmd = (0.0, 0.0)
        self._arrived = False
        self._turning_first = False

    def _ou(self, x: float, sigma: float, tau_s: float) -> float:
        a = math.exp(-self.period_s / tau_s)
        return a * x + math.sqrt(1 - a * a) * sigma * float(self.rng.standard_normal())

    def seen_pose(self, tick: TickInput) -> tuple[float, float, float]:
        """Where the person sees the robot this tick (advances the eye's error)."""
        p = self.p
        true = self.pose_provider() if self.pose_provider is not None else tick.pose
        self._view = [self._ou(self._view[0], p.view_sigma_m, p.view_tau_s),
                      self._ou(self._view[1], p.view_sigma_m, p.view_tau_s),
                      self._ou(self._view[2], p.view_sigma_rad, p.view_tau_s)]
        return (true[0] + self._view[0], true[1] + self._view[1], wrap_mod(true[2] + self._view[2]))

    def act(self, tick: TickInput) -> SourceAction:
        p, st, lim, dt = self.p, self.style, self.limits, self.period_s
        pose = self.seen_pose(tick)
        e = math.hypot(self._goal[0] - pose[0], self._goal[1] - pose[1])
        e_th = abs(wrap_mod(self._goal[2] - pose[2]))
        if e < p.tolerance_m and e_th < p.tolerance_rad:
            self._arrived = True
        if self._arrived:
            target = (0.0, 0.0)
        else:
            bearing = (wrap_mod(math.atan2(self._goal[1] - pose[1], self._goal[0] - pose[0])
                                - pose[2])
                       if e > 1e-9 else 0.0)
            if st.turn_first and e > 3 * p.tolerance_m:
                if abs(bearing) > p.turn_first_rad:
                    self._turning_first = True
                elif abs(bearing) < p.turn_done_rad:
                    self._turning_first = False
            else:
                self._turning_first = False
            if self._turning_first:
                target = (0.0, math.copysign(st.max_yaw_rate_radps, bearing))
            else:
                target = pose_law(pose, self._goal, st)
                if e < 3 * p.tolerance_m and abs(target[0]) < p.min_linear_mps \
                        and e_th < 2 * p.tolerance_rad:
                    self._arrived = True
                    target = (0.0, 0.0)
        # reaction lag
        self._lag.append(target)
        lagged = self._lag.popleft()
        # Ornstein-Uhlenbeck stick noise (zero once the teacher lets go of the stick)
        for i, sigma in enumerate((p.noise_linear_mps, p.noise_yaw_radps)):
            self._noise[i] = self._ou(self._noise[i], sigma, p.noise_tau_s)
        if lagged == (0.0, 0.0) and self._arrived:
            wanted = (0.0, 0.0)
        else:
            wanted = (lagged[0] + self._noise[0], lagged[1] + self._noise[1])
        # stick acceleration limits
        a_v = p.accel_fraction * lim.max_linear_accel_mps2 * dt
        a_w = p.accel_fraction * lim.max_yaw_accel_radps2 * dt
        dv = max(-a_v, min(a_v, wanted[0] - self._cmd[0]))
        dw = max(-a_w, min(a_w, wanted[1] - self._cmd[1]))
        self._cmd = (self._cmd[0] + dv, self._cmd[1] + dw)
        return SourceAction(self._cmd[0], self._cmd[1],
                            extra={"teacher_pose": [round(v, 6) for v in pose],
                                   "arrived": self._arrived})


class PolicySource:
    """The LWL policy as an action source. ``policy``: an
    :class:`~aopi_hw.learning.policy.LWLPolicy` (asked through its
    :meth:`~aopi_hw.learning.policy.LWLPolicy.along_trajectory` cache, rebuilt when the
    policy object changes), a :class:`~aopi_hw.learning.policy.PolicyCache` (its current
    policy each tick), or any :class:`~aopi_hw.learning.policy.Predictor`. An
    out-of-support observation gives the policy's defined fallback and is flagged in the
    tick's ``extra``."""

    name = "policy"
    kind = "execution"

    def __init__(self, policy: LWLPolicy | PolicyCache | Predictor) -> None:
        self._policy = policy
        self.out_of_support_ticks = 0
        self._queries: TrajectoryQueries | None = None
        self._queries_of: LWLPolicy | None = None

    def start(self, goal: tuple[float, float, float], t_s: float) -> None:
        self.out_of_support_ticks = 0
        self._queries = self._queries_of = None

    def act(self, tick: TickInput) -> SourceAction:
        pol = self._policy.get() if isinstance(self._policy, PolicyCache) else self._policy
        predictor: Predictor = pol
        if isinstance(pol, LWLPolicy):
            # one run's observations follow each other: answer from a cached neighbourhood
            if self._queries is None or self._queries_of is not pol:
                self._queries, self._queries_of = pol.along_trajectory(), pol
            predictor = self._queries
        a, oos = predictor.predict_flagged(tick.observation)
        if oos:
            self.out_of_support_ticks += 1
        return SourceAction(float(a[0]), float(a[1]), extra={"out_of_support": oos})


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
