"""The deterministic 30 Hz control loop: one tick, one thread, absolute deadlines.

Each tick, in this order: wake at the deadline; drain the driver (``poll``, never blocks);
build the observation against the goal; ask the active source for an action; pass it
through the :class:`~aopi_hw.safety.SafetyLayer`; send it; record the tick; check the
termination rules. Deadlines are absolute (``t0 + k * period``), so jitter never
accumulates. On an overrun (work, or a stall, ran past later deadlines) the missed ticks
are skipped, never burst, and counted; a warning is logged at most once a second; a leaky
overrun counter (as Orocos' ``ExecutionEngine`` watchdogs do) stops the robot after a
sustained run of overruns.

Time comes from an injected :class:`rmp_can.clock.Clock`: the monotonic clock on a robot,
a fake clock in tests, or a lockstep clock that advances the emulator to each deadline
(:mod:`aopi_hw.sim`), which makes whole runs bit-for-bit repeatable from a seed.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from aopi_hw.ending import EndReason, RunEnd
from aopi_hw.observation import observe, pose_errors
from aopi_hw.safety import RobotCondition, SafetyDecision, SafetyLayer, SafetyLimits

log = logging.getLogger(__name__)

DEFAULT_PERIOD_S = 1.0 / 30.0


# --- what flows through a tick -------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TickInput:
    """What a source sees at one tick. ``pose`` is the driver's odometry (x, y, theta)."""

    index: int
    t_s: float
    pose: tuple[float, float, float]
    goal: tuple[float, float, float]
    observation: np.ndarray
    measured: tuple[float, float]          # (linear m/s, yaw rate rad/s) from wheel encoders
    state: Any


@dataclass(frozen=True, slots=True)
class SourceAction:
    """A source's answer: speeds; ``done`` (a reason) when the source ends the run;
    ``stop_reason`` when the source wants the robot stopped *now* (e.g. the deadman was
    released): the safety layer then commands zero at once instead of ramping down."""

    linear_mps: float
    yaw_rate_radps: float
    done: str | None = None
    extra: dict[str, Any] | None = None
    stop_reason: str | None = None


class ActionSource(Protocol):
    """Anything that chooses actions: the LWL policy, a joystick, the synthetic teacher."""

    name: str

    def start(self, goal: tuple[float, float, float], t_s: float) -> None: ...

    def act(self, tick: TickInput) -> SourceAction: ...


class Driver(Protocol):
    """The part of :class:`rmp_can.driver.RMPDriver` the loop uses."""

    def poll(self) -> Any: ...

    def send_velocity(self, linear_mps: float, yaw_rate_radps: float) -> Any: ...

    def stop(self) -> Any: ...


@dataclass(frozen=True, slots=True)
class TickRecord:
    """Everything about one tick, for the dataset and the run's health figures."""

    index: int
    t_s: float
    lateness_s: float
    work_s: float
    missed: int
    observation: np.ndarray
    pose: tuple[float, float, float]
    source_action: tuple[float, float]
    commanded: tuple[float, float]
    measured: tuple[float, float]
    safety_reason: str | None
    stale: bool
    extra: dict[str, Any] | None = None


# --- termination ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TerminationRules:
    """When a run ends (each logged with its reason):

    - ``timeout``: ``timeout_s`` after the first tick;
    - ``stopped``: after ``start_grace_s``, both the command and the measured speeds stayed
      below (``stop_linear_mps``, ``stop_yaw_radps``) for ``stopped_ticks`` ticks;
    - ``goal_reached``: within ``goal_tolerance_m`` / ``goal_tolerance_rad`` of the goal and
      stopped (only when tolerances are given: the teacher's rule, not the policy's);
    - ``source_done``: the source said so (e.g. the teacher aborted or saved);
    - ``stop_requested``: Ctrl-C, SIGTERM or an overrun stop.
    """

    timeout_s: float = 60.0
    stopped_ticks: int = 15
    stop_linear_mps: float = 0.02
    stop_yaw_radps: float = 0.05
    start_grace_s: float = 1.0
    goal_tolerance_m: float | None = None
    goal_tolerance_rad: float | None = None


@dataclass
class LoopHealth:
    """Per-run timing figures (seconds) and counters."""

    ticks: int = 0
    missed_ticks: int = 0
    overruns: int = 0
    stale_ticks: int = 0
    stopped_by_safety: int = 0
    lateness_s: list[float] = field(default_factory=list)
    work_s: list[float] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        def pct(xs: list[float], q: float) -> float | None:
            return float(np.percentile(xs, q)) if xs else None
        return {
            "ticks": self.ticks, "missed_ticks": self.missed_ticks, "overruns": self.overruns,
            "stale_ticks": self.stale_ticks, "stopped_by_safety": self.stopped_by_safety,
            "lateness_p50_ms": _ms(pct(self.lateness_s, 50)),
            "lateness_p99_ms": _ms(pct(self.lateness_s, 99)),
            "lateness_max_ms": _ms(max(self.lateness_s) if self.lateness_s else None),
            "work_p50_ms": _ms(pct(self.work_s, 50)), "work_p99_ms": _ms(pct(self.work_s, 99)),
            "work_max_ms": _ms(max(self.work_s) if self.work_s else None),
        }


def _ms(x: float | None) -> float | None:
    return None if x is None else round(x * 1e3, 4)


@dataclass(frozen=True, slots=True)
class RunResult:
    """How a run ended: ``end`` (typed reason + detail); ``reason`` is its display string."""

    end: RunEnd
    ticks: int
    duration_s: float
    final_pose: tuple[float, float, float]
    goal: tuple[float, float, float]
    health: dict[str, Any]

    @property
    def reason(self) -> str:
        """Display form of :attr:`end` (``"source_done:save"``); decide on ``end.reason``."""
        return str(self.end)

    @property
    def position_error_m(self) -> float:
        return pose_errors(self.goal, self.final_pose)[0]

    @property
    def heading_error_rad(self) -> float:
        return pose_errors(self.goal, self.final_pose)[1]


# --- the loop ------------------------------------------------------------------------------


class ControlLoop:
    """Runs one source against one robot to one goal. See the module docstring.

    ``on_tick`` is called with every :class:`TickRecord` (the dataset recorder);
    ``on_status`` at most ``status_hz`` times a second of clock time (a live status line).
    ``overrun_limit``/``overrun_leak``: each overrun adds 1 to a counter, each on-time tick
    removes ``overrun_leak``; at ``overrun_limit`` the robot is stopped and the run ends.
    ``track_m`` turns wheel speeds into the encoder-measured rotational speed.
    """

    def __init__(self, driver: Driver, source: ActionSource, goal: tuple[float, float, float], *,
                 clock: Any, period_s: float = DEFAULT_PERIOD_S,
                 safety: SafetyLayer | None = None, limits: SafetyLimits | None = None,
                 termination: TerminationRules | None = None,
                 on_tick: Callable[[TickRecord], None] | None = None,
                 on_status: Callable[[TickRecord, LoopHealth], None] | None = None,
                 status_hz: float = 4.0, overrun_limit: float = 5.0, overrun_leak: float = 0.1,
                 track_m: float = 0.54) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be positive, got {period_s!r}")
        self.driver, self.source, self.clock = driver, source, clock
        self.goal = tuple(float(g) for g in goal)
        self.period_s = period_s
        self.safety = safety or SafetyLayer(limits, period_s)
        self.rules = termination or TerminationRules()
        self.on_tick, self.on_status = on_tick, on_status
        self.status_period_s = 1.0 / status_hz if status_hz > 0 else math.inf
        self.overrun_limit, self.overrun_leak = overrun_limit, overrun_leak
        self.track_m = track_m
        self.health = LoopHealth()
        self._stop_reason: str | None = None
        self._last_warn_s = -math.inf

    def request_stop(self, reason: str = "requested") -> None:
        """Ask the loop to send a zero command and end at its next tick (signal-safe)."""
        if self._stop_reason is None:
            self._stop_reason = reason

    def _warn(self, now_s: float, msg: str, *args: Any) -> None:
        if now_s - self._last_warn_s >= 1.0:
            self._last_warn_s = now_s
            log.warning(msg, *args)

    def _measured(self, state: Any) -> tuple[float, float]:
        lw = getattr(state, "left_wheel_mps", None)
        rw = getattr(state, "right_wheel_mps", None)
        if lw is None or rw is None:
            return 0.0, 0.0
        return (lw + rw) / 2.0, (rw - lw) / self.track_m

    def run(self) -> RunResult:
        clock, period, rules = self.clock, self.period_s, self.rules
        self.safety.reset()
        t0 = clock.now()
        self.source.start(self.goal, t0)
        k = 0
        still = 0
        leaky = 0.0
        last_status_s = -math.inf
        last_send_s: float | None = None
        pose = (0.0, 0.0, 0.0)
        source_error: str | None = None
        end = RunEnd(EndReason.TIMEOUT)
        try:
            while True:
                deadline = t0 + k * period
                clock.sleep_until(deadline)
                wake = clock.now()
                lateness = wake - deadline
                state = self.driver.poll()
                pose = (float(state.x_m), float(state.y_m), float(state.theta_rad)) \
                    if getattr(state, "t_s", None) is not None else pose
                z = observe(pose, self.goal)
                measured = self._measured(state)
                tick = TickInput(k, wake - t0, pose, self.goal, z, measured, state)
                cond = RobotCondition.from_state(state, wake)
                if cond.stale:
                    self.health.stale_ticks += 1
                    self._warn(wake, "robot state is stale (no status cycle for %.0f ms): "
                               "commanding zero", 1e3 * (state.age_s(wake) if state.t_s else 0.0))
                try:
                    act = self.source.act(tick)
                except Exception as exc:  # a broken source must not leave the robot moving
                    log.exception("action source %s failed", getattr(self.source, "name", "?"))
                    act = SourceAction(0.0, 0.0, stop_reason="source_error")
                    source_error = type(exc).__name__
                # the source (or the poll) may have taken long: judge the state again at the
                # moment of sending, so a stall never lets a command computed from stale
                # state reach the robot
                send_s = clock.now()
                if not cond.stale and send_s > wake:
                    late = RobotCondition.from_state(state, send_s)
                    if late.stale:
                        cond = late
                        self.health.stale_ticks += 1
                        self._warn(send_s, "robot state went stale while the tick worked "
                                   "(%.0f ms): commanding zero", 1e3 * (send_s - wake))
                dt = period if last_send_s is None else wake - last_send_s
                decision: SafetyDecision = self.safety.filter(
                    act.linear_mps, act.yaw_rate_radps, cond,
                    self._stop_reason or (f"source:{act.stop_reason}" if act.stop_reason else None),
                    dt)
                if decision.stopped:
                    self.health.stopped_by_safety += 1
                self.driver.send_velocity(decision.linear_mps, decision.yaw_rate_radps)
                last_send_s = wake
                end = clock.now()
                work = end - wake
                # skip (never burst) deadlines that the work or a stall ran past
                next_k = max(k + 1, int(math.floor((end - t0) / period)) + 1)
                missed = next_k - k - 1
                rec = TickRecord(k, wake - t0, lateness, work, missed, z, pose,
                                 (act.linear_mps, act.yaw_rate_radps),
                                 (decision.linear_mps, decision.yaw_rate_radps), measured,
                                 decision.reason, cond.stale, act.extra)
                self.health.ticks += 1
                self.health.lateness_s.append(lateness)
                self.health.work_s.append(work)
                if missed:
                    self.health.missed_ticks += missed
                    self.health.overruns += 1
                    leaky += 1.0
                    self._warn(end, "control tick %d overran: %d tick(s) skipped (work %.1f ms, "
                               "late %.1f ms)", k, missed, 1e3 * work, 1e3 * lateness)
                else:
                    leaky = max(0.0, leaky - self.overrun_leak)
                if self.on_tick is not None:
                    self.on_tick(rec)
                if self.on_status is not None and wake - last_status_s >= self.status_period_s:
                    last_status_s = wake
                    self.on_status(rec, self.health)
                # termination, in order of precedence
                if self._stop_reason is not None:
                    end = RunEnd(EndReason.STOP_REQUESTED, self._stop_reason)
                    break
                if leaky >= self.overrun_limit:
                    end = RunEnd(EndReason.OVERRUN)
                    log.error("stopping the robot: %d overruns in a short run of ticks",
                              self.health.overruns)
                    break
                if source_error is not None:
                    end = RunEnd(EndReason.SOURCE_ERROR, source_error)
                    break
                if act.done:
                    end = RunEnd(EndReason.SOURCE_DONE, act.done)
                    break
                elapsed = wake - t0
                # a stop the safety layer forced (stale state, E-stop, ...) is not the source
                # stopping the robot: it must not end the run as if the job were done
                small = (not decision.stopped
                         and abs(decision.linear_mps) < rules.stop_linear_mps
                         and abs(decision.yaw_rate_radps) < rules.stop_yaw_radps
                         and abs(measured[0]) < rules.stop_linear_mps
                         and abs(measured[1]) < rules.stop_yaw_radps)
                still = still + 1 if small and elapsed >= rules.start_grace_s else 0
                if still >= rules.stopped_ticks:
                    if rules.goal_tolerance_m is None:
                        end = RunEnd(EndReason.STOPPED)
                        break
                    e_xy, e_th = pose_errors(self.goal, pose)
                    if e_xy <= rules.goal_tolerance_m and e_th <= (rules.goal_tolerance_rad or math.inf):
                        end = RunEnd(EndReason.GOAL_REACHED)
                        break
                if elapsed >= rules.timeout_s:
                    end = RunEnd(EndReason.TIMEOUT)
                    break
                k = next_k
        except KeyboardInterrupt:
            end = RunEnd(EndReason.STOP_REQUESTED, "SIGINT")
        finally:
            try:
                self.driver.stop()
            except Exception:  # the bus may be what failed; the RMP watchdog is the backstop
                log.exception("could not send the final stop command")
        log.info("run ended: %s after %d ticks", end, self.health.ticks)
        return RunResult(end, self.health.ticks, clock.now() - t0, pose, self.goal,
                         self.health.summary())
