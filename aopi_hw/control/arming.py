"""Arming a real robot: nothing moves until the operator says so, and a stop is a key away.

- ``key``: the default on a robot. Before the run, :func:`hold_until_armed` commands zero at
  the control rate (keeping the RMP's command watchdog fed with zeros and the status line
  live) until the operator presses Enter; ``q`` quits. During the run :class:`KeyStop`
  turns space, ``s`` or ``q`` into a stop request. After a safety stop the operator re-arms
  the same way, which refuses while the fault is still there.
- ``deadman``: the policy drives only while the pad's deadman is held (release = zero at
  once, as in teleop); arming is the first press.
- ``now``: armed from the command line (``--arm now``), for scripted runs and CI; the
  emulated robot (``--sim``) is armed this way by default.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from enum import Enum
from typing import Protocol

import numpy as np

from aopi_hw.control.loop import ActionSource, Driver, LoopState, SourceAction, TickInput
from aopi_hw.control.safety import RobotCondition
from aopi_hw.errors import DeviceLost
from rmp_can.clock import Clock

ARM_KEYS = frozenset({"\n", "\r"})
STOP_KEYS = frozenset({" ", "s", "S"})
QUIT_KEYS = frozenset({"q", "Q"})


class ArmMode(str, Enum):
    KEY = "key"
    DEADMAN = "deadman"
    NOW = "now"


class Keys(Protocol):
    """A non-blocking key source (:class:`aopi_hw.teleop.keyboard.TerminalKeys`)."""

    def read(self) -> list[str]: ...


class ArmingDriver(Driver, Protocol):
    """What arming uses of a driver: the loop's :class:`~aopi_hw.control.loop.Driver` and
    ``clear_faults`` (:class:`rmp_can.driver.RMPDriver`)."""

    def clear_faults(self) -> object: ...


class _Tick:
    """What the status line of the hold phase shows (a TickRecord look-alike)."""

    def __init__(self, t_s: float, state: LoopState, goal: tuple[float, float, float],
                 reason: str | None, observation: np.ndarray) -> None:
        self.t_s = t_s
        self.pose = (state.x_m, state.y_m, state.theta_rad)
        lw, rw = state.left_wheel_mps, state.right_wheel_mps
        self.measured = ((lw + rw) / 2.0, 0.0)
        self.observation = observation
        self.safety_reason = reason
        self.missed = 0
        self.stale = False
        self.extra: dict[str, object] = {}


def hold_until_armed(driver: ArmingDriver, clock: Clock, keys: Keys,
                     goal: tuple[float, float, float], *,
                     on_status: Callable[[_Tick], None] | None = None,
                     on_refused: Callable[[str], None] | None = None,
                     period_s: float = 1.0 / 30.0, status_period_s: float = 0.25,
                     clear_faults: bool = False) -> bool:
    """Command zero every ``period_s`` until the operator arms (Enter: True) or quits
    (``q``, or the terminal is lost: False). Arming is refused (``on_refused`` is told why)
    while the robot has a fault; with ``clear_faults`` the driver's sticky sensor faults are
    cleared at each press first (the operator saw them and re-arms)."""
    from aopi_hw.learning.observation import observe
    t0 = clock.now()
    k = 0
    last_status = -math.inf
    while True:
        clock.sleep_until(t0 + k * period_s)
        now = clock.now()
        state = driver.poll()
        driver.send_velocity(0.0, 0.0)
        try:
            pressed = keys.read()
        except DeviceLost:
            return False
        if any(key in QUIT_KEYS for key in pressed):
            return False
        cond = RobotCondition.from_state(state, now)
        if any(key in ARM_KEYS for key in pressed):
            if clear_faults:
                driver.clear_faults()
                state = driver.poll()
                cond = RobotCondition.from_state(state, clock.now())
            fault = cond.fault
            if fault is None:
                return True
            if on_refused is not None:
                on_refused(f"cannot arm: {fault[0].value}: {fault[1]}")
        if on_status is not None and now - last_status >= status_period_s:
            last_status = now
            fault = cond.fault
            pose = (state.x_m, state.y_m, state.theta_rad)
            on_status(_Tick(now - t0, state, goal, fault[0].value if fault else None,
                            observe(pose, goal)))
        k = max(k + 1, int((clock.now() - t0) / period_s) + 1)


class KeyStop:
    """Wraps an action source: a stop key (space, ``s``, ``q``) during the run asks the loop
    to stop (``request_stop("stop_key")``) — zero at once, and the run ends."""

    def __init__(self, inner: ActionSource, keys: Keys,
                 request_stop: Callable[[str], None]) -> None:
        self.inner, self.keys, self.request_stop = inner, keys, request_stop
        self.name = inner.name
        self.kind = getattr(inner, "kind", "execution")

    def start(self, goal: tuple[float, float, float], t_s: float) -> None:
        self.inner.start(goal, t_s)

    def act(self, tick: TickInput) -> SourceAction:
        try:
            pressed = self.keys.read()
        except DeviceLost:
            pressed = ["q"]       # the terminal went away: nobody can stop the robot from it
        if any(key in STOP_KEYS or key in QUIT_KEYS for key in pressed):
            self.request_stop("stop_key")
            return SourceAction(0.0, 0.0, stop_reason="stop_key")
        return self.inner.act(tick)


class DeadmanGate:
    """Wraps an action source: it drives only while the pad's deadman is held. ``pad`` is a
    :class:`~aopi_hw.teleop.source.TeleopSource` whose answer is consulted each tick (its
    stop reasons — deadman released, input stale, pad lost — stop the robot at once)."""

    def __init__(self, inner: ActionSource, pad: ActionSource) -> None:
        self.inner, self.pad = inner, pad
        self.name = inner.name
        self.kind = getattr(inner, "kind", "execution")

    def start(self, goal: tuple[float, float, float], t_s: float) -> None:
        self.inner.start(goal, t_s)
        self.pad.start(goal, t_s)

    def act(self, tick: TickInput) -> SourceAction:
        gate = self.pad.act(tick)
        act = self.inner.act(tick)
        extra = dict(act.extra or {})
        extra.update({k: v for k, v in (gate.extra or {}).items()
                      if k in ("deadman", "enabled", "stale", "device_lost")})
        if gate.stop_reason is not None or not extra.get("enabled", False):
            return SourceAction(0.0, 0.0, extra=extra,
                                stop_reason=gate.stop_reason or "deadman_released",
                                done="device_lost" if gate.done == "device_lost" else None)
        return SourceAction(act.linear_mps, act.yaw_rate_radps, act.done, extra,
                            act.stop_reason)
