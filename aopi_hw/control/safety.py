"""The safety layer between every action source and the robot (pure, no I/O).

No source — policy, joystick, synthetic teacher — reaches the bus except through
:meth:`SafetyLayer.filter`. The rules, in order of precedence:

1. **a latched stop** -> zero, every tick, until :meth:`SafetyLayer.rearm`;
2. a robot fault, which latches (:class:`SafetyFault`, in this order): stale state (a
   required status message older than the driver's limit), E-stop open (``estop_open``,
   the CU status word-2 bits), a sensor fault (undecodable, implausible or stalled data:
   :mod:`rmp_can.status`), motors disabled;
3. a stop request (Ctrl-C, SIGTERM, overrun stop, the stop key; or the source's own stop,
   e.g. the joystick deadman released, the pad lost) -> zero command, not latched;
   a non-finite action (NaN, inf) -> zero, latched;
4. otherwise the action is clamped to the velocity limits and then rate-limited to the
   acceleration limits, relative to the previous command.

Rules 1-3 stop *at once* (the zero command bypasses the acceleration limit): the RMP's own
controller brings a balancing robot to rest at its acceleration limit, and a stop must
never wait for a ramp computed from bad data. A latched stop never clears by itself: after
an E-stop is released, or the data comes back, the robot stays stopped until the operator
re-arms (and re-arming is refused while the fault is still present).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Protocol

from rmp_can.limits import MotionLimits


class SafetyFault(str, Enum):
    """Why the safety layer latched a stop."""

    STALE_STATE = "stale_state"
    ESTOP = "estop"
    SENSOR_FAULT = "sensor_fault"
    MOTORS_DISABLED = "motors_disabled"
    NON_FINITE_ACTION = "non_finite_action"


@dataclass(frozen=True, slots=True)
class SafetyStop:
    """A latched stop: the fault, a one-line detail, and when it latched (clock s)."""

    fault: SafetyFault
    detail: str | None
    t_s: float

    def __str__(self) -> str:
        return self.fault.value if not self.detail else f"{self.fault.value}: {self.detail}"


class RobotState(Protocol):
    """What the safety layer reads of a robot state (:class:`rmp_can.status.RMPState`)."""

    @property
    def motors_enabled(self) -> bool: ...

    @property
    def estop_open(self) -> bool: ...

    @property
    def sensor_faults(self) -> tuple[object, ...]: ...

    def is_stale(self, now_s: float) -> bool: ...

    def stale_reason(self, now_s: float) -> str | None: ...


@dataclass(frozen=True, slots=True)
class RobotCondition:
    """What the safety layer needs to know about the robot at this tick."""

    stale: bool
    motors_enabled: bool = True
    estop: bool = False
    sensor_fault: str | None = None
    stale_detail: str | None = None

    @classmethod
    def from_state(cls, state: RobotState, now_s: float) -> RobotCondition:
        """Judge a robot state at ``now_s``."""
        stale = bool(state.is_stale(now_s))
        faults = state.sensor_faults
        return cls(stale=stale, motors_enabled=bool(state.motors_enabled),
                   estop=bool(state.estop_open),
                   sensor_fault=str(faults[0]) if faults else None,
                   stale_detail=state.stale_reason(now_s) if stale else None)

    @property
    def fault(self) -> tuple[SafetyFault, str | None] | None:
        """The fault that stops the robot now, in order of precedence, or None."""
        if self.stale:
            return SafetyFault.STALE_STATE, self.stale_detail
        if self.estop:
            return SafetyFault.ESTOP, "the E-stop switch is open"
        if self.sensor_fault:
            return SafetyFault.SENSOR_FAULT, self.sensor_fault
        if not self.motors_enabled:
            return SafetyFault.MOTORS_DISABLED, "the RMP reports its motors disabled"
        return None


@dataclass(frozen=True, slots=True)
class SafetyDecision:
    """The command to send and why it differs from what the source asked, if it does.

    ``reason``: None, ``"limited"``, ``"stop_requested:<what>"``, or the
    :class:`SafetyFault` value of a latched stop (``"estop"``, ``"stale_state"``, ...);
    ``latched``: the latched stop, if one holds."""

    linear_mps: float
    yaw_rate_radps: float
    stopped: bool = False
    reason: str | None = None
    limited: bool = False
    latched: SafetyStop | None = None


ZERO = SafetyDecision(0.0, 0.0)


def _clamp(x: float, lim: float) -> float:
    return -lim if x < -lim else lim if x > lim else x


class SafetyLayer:
    """Applies :class:`MotionLimits` and the stop rules at a fixed control period."""

    def __init__(self, limits: MotionLimits | None = None, period_s: float = 1.0 / 30.0) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be positive, got {period_s!r}")
        self.limits = limits or MotionLimits()
        self.period_s = period_s
        self.last = ZERO
        self.latched: SafetyStop | None = None

    def reset(self) -> None:
        """A new run: no previous command. A latched stop is NOT cleared (see :meth:`rearm`)."""
        self.last = ZERO

    def rearm(self, condition: RobotCondition) -> SafetyStop | None:
        """The operator re-arms: clears the latch if the robot is healthy now. Returns None on
        success, else the fault that still holds (the latch stays)."""
        fault = condition.fault
        if fault is not None:
            return SafetyStop(fault[0], fault[1], math.nan)
        self.latched = None
        self.last = ZERO
        return None

    def _latch(self, fault: SafetyFault, detail: str | None, now_s: float) -> SafetyDecision:
        if self.latched is None:
            self.latched = SafetyStop(fault, detail, now_s)
        latched = self.latched
        self.last = SafetyDecision(0.0, 0.0, stopped=True, reason=latched.fault.value,
                                   latched=latched)
        return self.last

    def filter(self, linear_mps: float, yaw_rate_radps: float, condition: RobotCondition,
               stop_requested: str | None = None, dt_s: float | None = None,
               now_s: float = math.nan) -> SafetyDecision:
        """The command to send this tick. ``dt_s`` is the time since the previous command
        (default one period; after skipped ticks pass the real gap); ``now_s`` stamps a
        latch."""
        if self.latched is not None:
            return self._latch(self.latched.fault, self.latched.detail, now_s)
        fault = condition.fault
        if fault is not None:  # latched even when a stop is also asked for: it is the cause
            return self._latch(fault[0], fault[1], now_s)
        if stop_requested:
            self.last = SafetyDecision(0.0, 0.0, stopped=True,
                                       reason=f"stop_requested:{stop_requested}")
            return self.last
        if not (math.isfinite(linear_mps) and math.isfinite(yaw_rate_radps)):
            return self._latch(SafetyFault.NON_FINITE_ACTION,
                               f"the source asked for ({linear_mps!r}, {yaw_rate_radps!r})",
                               now_s)
        lim = self.limits
        v, w = lim.clamp(float(linear_mps), float(yaw_rate_radps))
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
