"""The safety layer between every action source and the robot (pure, no I/O).

No source — policy, joystick, synthetic teacher — reaches the bus except through
:meth:`SafetyLayer.filter`. The rules, in order of precedence:

1. a stop request (Ctrl-C, SIGTERM, overrun stop; or the source's own stop, e.g. the
   joystick deadman released, the pad lost) -> zero command;
2. stale robot state (no complete status cycle within the driver's limit) -> zero;
3. motors disabled or E-stop open -> zero;
4. a non-finite action (NaN, inf) -> zero;
5. otherwise the action is clamped to the velocity limits and then rate-limited to the
   acceleration limits, relative to the previous command.

Rules 1-4 stop *at once* (the zero command bypasses the acceleration limit): the RMP's own
controller brings a balancing robot to rest at its acceleration limit, and a stop must
never wait for a ramp computed from bad data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True, slots=True)
class SafetyLimits:
    """Limits below which every source commands. Units: m/s, rad/s, m/s^2, rad/s^2.

    The defaults are conservative for teaching indoors on an RMP 200 (whose protocol limit
    is 3.54 m/s and 2.29 rad/s); the paper's demonstrations stayed well under 1 m/s.
    """

    max_linear_mps: float = 1.0
    max_yaw_rate_radps: float = 1.5
    max_linear_accel_mps2: float = 1.5
    max_yaw_accel_radps2: float = 4.0

    def __post_init__(self) -> None:
        for name in ("max_linear_mps", "max_yaw_rate_radps", "max_linear_accel_mps2",
                     "max_yaw_accel_radps2"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"SafetyLimits.{name} must be a finite positive number, got {v!r}")


@dataclass(frozen=True, slots=True)
class RobotCondition:
    """What the safety layer needs to know about the robot at this tick."""

    stale: bool
    motors_enabled: bool = True
    estop: bool = False

    @classmethod
    def from_state(cls, state: Any, now_s: float) -> "RobotCondition":
        """From an ``rmp_can`` RMPState (duck-typed: ``is_stale``, ``motors_enabled``,
        ``faults``)."""
        faults = getattr(state, "faults", ()) or ()
        return cls(stale=bool(state.is_stale(now_s)),
                   motors_enabled=bool(getattr(state, "motors_enabled", False)),
                   estop=any(str(f).startswith("estop") for f in faults))


@dataclass(frozen=True, slots=True)
class SafetyDecision:
    """The command to send and why it differs from what the source asked, if it does."""

    linear_mps: float
    yaw_rate_radps: float
    stopped: bool = False
    reason: str | None = None   # "stop_requested", "stale_state", "motors_disabled", ...
    limited: bool = False       # clamped or rate-limited (not a stop)


ZERO = SafetyDecision(0.0, 0.0)


def _clamp(x: float, lim: float) -> float:
    return -lim if x < -lim else lim if x > lim else x


class SafetyLayer:
    """Applies :class:`SafetyLimits` and the stop rules at a fixed control period."""

    def __init__(self, limits: SafetyLimits | None = None, period_s: float = 1.0 / 30.0) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be positive, got {period_s!r}")
        self.limits = limits or SafetyLimits()
        self.period_s = period_s
        self.last = ZERO

    def reset(self) -> None:
        self.last = ZERO

    def filter(self, linear_mps: float, yaw_rate_radps: float, condition: RobotCondition,
               stop_requested: str | None = None, dt_s: float | None = None) -> SafetyDecision:
        """The command to send this tick. ``dt_s`` is the time since the previous command
        (default one period; after skipped ticks pass the real gap)."""
        reason = None
        if stop_requested:
            reason = f"stop_requested:{stop_requested}"
        elif condition.stale:
            reason = "stale_state"
        elif condition.estop:
            reason = "estop"
        elif not condition.motors_enabled:
            reason = "motors_disabled"
        elif not (math.isfinite(linear_mps) and math.isfinite(yaw_rate_radps)):
            reason = "non_finite_action"
        if reason is not None:
            self.last = SafetyDecision(0.0, 0.0, stopped=True, reason=reason)
            return self.last
        lim = self.limits
        v = _clamp(float(linear_mps), lim.max_linear_mps)
        w = _clamp(float(yaw_rate_radps), lim.max_yaw_rate_radps)
        limited = v != linear_mps or w != yaw_rate_radps
        dt = self.period_s if dt_s is None else max(float(dt_s), 0.0)
        dv_max, dw_max = lim.max_linear_accel_mps2 * dt, lim.max_yaw_accel_radps2 * dt
        pv, pw = self.last.linear_mps, self.last.yaw_rate_radps
        v2 = pv + _clamp(v - pv, dv_max)
        w2 = pw + _clamp(w - pw, dw_max)
        limited = limited or v2 != v or w2 != w
        self.last = SafetyDecision(v2, w2, limited=limited,
                                   reason="limited" if limited else None)
        return self.last
