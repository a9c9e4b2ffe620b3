"""The deterministic 30 Hz control loop: one tick, one thread, absolute deadlines.

Each tick (:meth:`ControlLoop._tick`), in this order: wake at the deadline; drain the
driver (``poll``, never blocks); build the observation against the goal; ask the active
source for an action; pass it through the :class:`~aopi_hw.control.safety.SafetyLayer`; send it;
record the tick (what went on the wire: ``driver.commanded``); then the pure
:meth:`TerminationRules.verdict` decides whether the run ends. A latched safety stop ends
the run after its zero command (typed: ``safety_stop`` with the fault). Deadlines are
absolute (``t0 + k * period``), so jitter never accumulates. On an overrun (work, or a
stall, ran past later deadlines) the missed ticks are skipped, never burst, and counted; a
warning is logged at most once a second; a leaky overrun counter (as Orocos'
``ExecutionEngine`` watchdogs do) stops the robot after a sustained run of overruns.

Time comes from an injected :class:`rmp_can.clock.Clock`: the monotonic clock on a robot,
a fake clock in tests, or a lockstep clock that advances the emulator to each deadline
(:class:`aopi_hw.control.session.LockstepClock`), which makes whole runs bit-for-bit repeatable
from a seed.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from aopi_hw.control.safety import RobotCondition, RobotState, SafetyLayer, SafetyStop
from aopi_hw.learning.observation import observe, pose_errors
from aopi_hw.store.ending import EndReason, RunEnd
from aopi_hw.store.records import JSONDict
from rmp_can.clock import Clock
from rmp_can.errors import TransportError
from rmp_can.limits import MotionLimits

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
    state: LoopState


@dataclass(frozen=True, slots=True)
class SourceAction:
    """A source's answer: speeds; ``done`` (a reason) when the source ends the run;
    ``stop_reason`` when the source wants the robot stopped *now* (e.g. the deadman was
    released): the safety layer then commands zero at once instead of ramping down."""

    linear_mps: float
    yaw_rate_radps: float
    done: str | None = None
    extra: dict[str, object] | None = None
    stop_reason: str | None = None


class ActionSource(Protocol):
    """Anything that chooses actions: the LWL policy, a joystick, the synthetic teacher."""

    name: str

    def start(self, goal: tuple[float, float, float], t_s: float) -> None: ...

    def act(self, tick: TickInput) -> SourceAction: ...


class Located(Protocol):
    """A pose's fields: a robot state's odometry, the emulator's ground truth."""

    @property
    def x_m(self) -> float: ...

    @property
    def y_m(self) -> float: ...

    @property
    def theta_rad(self) -> float: ...


class LoopState(RobotState, Located, Protocol):
    """What the loop reads of a robot state (:class:`rmp_can.status.RMPState`)."""

    @property
    def t_s(self) -> float | None: ...

    @property
    def left_wheel_mps(self) -> float: ...

    @property
    def right_wheel_mps(self) -> float: ...


class Driver(Protocol):
    """The part of :class:`rmp_can.driver.RMPDriver` the loop uses."""

    def poll(self) -> LoopState: ...

    def send_velocity(self, linear_mps: float, yaw_rate_radps: float) -> object: ...

    def stop(self) -> object: ...

    @property
    def commanded(self) -> tuple[float, float]:
        """The last motion command as it went on the wire (SI)."""
        ...


@dataclass(frozen=True, slots=True)
class TickRecord:
    """Everything about one tick: for the dataset and the run's health figures, and what the
    termination rules judge after it (:meth:`TerminationRules.verdict`; pure data, no loop).

    ``t_s``: clock seconds since the run's first tick, at this tick's wake-up. The fields
    after ``extra`` are the rules' (with defaults, so a record built by hand, e.g. for a
    status line, needs only the tick's own): the ``goal``, a ``stop_requested`` reason, the
    leaky ``overrun_level``, the ``source_error`` (exception type) or ``source_done`` reason,
    the ``latched`` safety stop, and ``forced_stop`` (the safety layer commanded zero).
    """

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
    extra: dict[str, object] | None = None
    goal: tuple[float, float, float] = (0.0, 0.0, 0.0)
    stop_requested: str | None = None
    overrun_level: float = 0.0
    source_error: str | None = None
    source_done: str | None = None
    latched: SafetyStop | None = None
    forced_stop: bool = False


# --- termination ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TerminationRules:
    """When a run ends (:meth:`verdict`, in order of precedence):

    - ``safety_stop``: the safety layer latched a stop (E-stop, motors off, stale, stalled
      or implausible data, a non-finite action): the tick commanded zero and the run ends;
    - ``stop_requested``: Ctrl-C, SIGTERM, the stop key;
    - ``overrun``: the leaky overrun counter reached ``overrun_limit``;
    - ``source_error`` / ``source_done``: the source raised, or said so (saved, aborted);
    - ``stopped``: after ``start_grace_s``, both the command and the measured speeds stayed
      below (``stop_linear_mps``, ``stop_yaw_radps``) for ``stopped_ticks`` ticks (a stop the
      safety layer forced never counts);
    - ``goal_reached``: within ``goal_tolerance_m`` / ``goal_tolerance_rad`` of the goal and
      stopped (only when tolerances are given: the teacher's rule, not the policy's);
    - ``timeout``: ``timeout_s`` after the first tick, still moving (a failure).
    """

    timeout_s: float = 60.0
    stopped_ticks: int = 15
    stop_linear_mps: float = 0.02
    stop_yaw_radps: float = 0.05
    start_grace_s: float = 1.0
    goal_tolerance_m: float | None = None
    goal_tolerance_rad: float | None = None
    overrun_limit: float = 5.0

    def is_still(self, f: TickRecord) -> bool:
        """Whether this tick counts towards ``stopped``."""
        c, m = f.commanded, f.measured
        return (not f.forced_stop and f.t_s >= self.start_grace_s
                and abs(c[0]) < self.stop_linear_mps and abs(c[1]) < self.stop_yaw_radps
                and abs(m[0]) < self.stop_linear_mps and abs(m[1]) < self.stop_yaw_radps)

    def verdict(self, f: TickRecord, still_ticks: int) -> RunEnd | None:
        """The run's end after this tick, or None to go on. ``still_ticks``: consecutive
        still ticks up to and including this one (see :meth:`is_still`)."""
        if f.latched is not None:  # first: a run the safety layer stopped is never "requested"
            return RunEnd(EndReason.SAFETY_STOP, str(f.latched))
        if f.stop_requested is not None:
            return RunEnd(EndReason.STOP_REQUESTED, f.stop_requested)
        if f.overrun_level >= self.overrun_limit:
            return RunEnd(EndReason.OVERRUN)
        if f.source_error is not None:
            return RunEnd(EndReason.SOURCE_ERROR, f.source_error)
        if f.source_done:
            return RunEnd(EndReason.SOURCE_DONE, f.source_done)
        if still_ticks >= self.stopped_ticks:
            if self.goal_tolerance_m is None:
                return RunEnd(EndReason.STOPPED)
            e_xy, e_th = pose_errors(f.goal, f.pose)
            if e_xy <= self.goal_tolerance_m and e_th <= (self.goal_tolerance_rad or math.inf):
                return RunEnd(EndReason.GOAL_REACHED)
        if f.t_s >= self.timeout_s:
            return RunEnd(EndReason.TIMEOUT)
        return None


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

    def summary(self) -> dict[str, object]:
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
    health: JSONDict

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
    ``overrun_leak``: each overrun adds 1 to a leaky counter, each on-time tick removes
    ``overrun_leak``; at ``termination.overrun_limit`` the robot is stopped and the run ends
    (``overrun_limit`` here overrides the rules' value). ``track_m`` turns wheel speeds into
    the encoder-measured rotational speed. A :class:`~aopi_hw.control.safety.SafetyLayer` passed in
    keeps its latch across runs: a new run does not re-arm the robot.
    """

    def __init__(self, driver: Driver, source: ActionSource, goal: tuple[float, float, float], *,
                 clock: Clock, period_s: float = DEFAULT_PERIOD_S,
                 safety: SafetyLayer | None = None, limits: MotionLimits | None = None,
                 termination: TerminationRules | None = None,
                 on_tick: Callable[[TickRecord], None] | None = None,
                 on_status: Callable[[TickRecord, LoopHealth], None] | None = None,
                 status_hz: float = 4.0, overrun_limit: float | None = None,
                 overrun_leak: float = 0.1, track_m: float = 0.54) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be positive, got {period_s!r}")
        self.driver, self.source, self.clock = driver, source, clock
        self.goal = (float(goal[0]), float(goal[1]), float(goal[2]))
        self.period_s = period_s
        self.safety = safety or SafetyLayer(limits, period_s)
        rules = termination or TerminationRules()
        if overrun_limit is not None:
            rules = replace(rules, overrun_limit=overrun_limit)
        self.rules = rules
        self.on_tick, self.on_status = on_tick, on_status
        self.status_period_s = 1.0 / status_hz if status_hz > 0 else math.inf
        self.overrun_leak = overrun_leak
        self.track_m = track_m
        self.health = LoopHealth()
        self._stop_reason: str | None = None
        self._last_warn_s = -math.inf
        self._leaky = 0.0
        self._pose = (0.0, 0.0, 0.0)
        self._last_send_s: float | None = None

    def request_stop(self, reason: str = "requested") -> None:
        """Ask the loop to send a zero command and end at its next tick (signal-safe)."""
        if self._stop_reason is None:
            self._stop_reason = reason

    def _warn(self, now_s: float, msg: str, *args: object) -> None:
        if now_s - self._last_warn_s >= 1.0:
            self._last_warn_s = now_s
            log.warning(msg, *args)

    def _measured(self, state: LoopState) -> tuple[float, float]:
        lw, rw = state.left_wheel_mps, state.right_wheel_mps
        return (lw + rw) / 2.0, (rw - lw) / self.track_m

    def _judge(self, state: LoopState, now_s: float) -> RobotCondition:
        cond = RobotCondition.from_state(state, now_s)
        if cond.stale:
            self.health.stale_ticks += 1
        return cond

    def _tick(self, k: int, t0: float) -> tuple[TickRecord, int]:
        """One tick: poll, observe, act, judge, send, record. Returns the record (what the
        termination rules judge too) and the next tick index (skipping missed deadlines)."""
        clock, period = self.clock, self.period_s
        deadline = t0 + k * period
        clock.sleep_until(deadline)
        wake = clock.now()
        lateness = wake - deadline
        state = self.driver.poll()
        if state.t_s is not None:
            self._pose = (float(state.x_m), float(state.y_m), float(state.theta_rad))
        pose = self._pose
        z = observe(pose, self.goal)
        measured = self._measured(state)
        cond = self._judge(state, wake)
        source_error: str | None = None
        try:
            act = self.source.act(TickInput(k, wake - t0, pose, self.goal, z, measured, state))
        except Exception as exc:  # a broken source must not leave the robot moving
            log.exception("action source %s failed", getattr(self.source, "name", "?"))
            act = SourceAction(0.0, 0.0, stop_reason="source_error")
            source_error = type(exc).__name__
        stop = self._stop_reason or (f"source:{act.stop_reason}" if act.stop_reason else None)
        # the source (or the poll) may have taken long: judge the state again at the moment
        # of sending, so a stall of this process never lets a command computed from stale
        # state reach the robot. After a stall (the tick took longer than a period) that
        # tick commands zero and does not latch (the robot's data was fresh when read; the
        # next tick reads the frames that queued meanwhile). In an ordinary tick the data
        # simply aged past the limit: they are stale, which latches as it would at wake.
        send_s = clock.now()
        stale = cond.stale
        if stop is None and cond.fault is None and send_s > wake \
                and state.is_stale(send_s):
            stale = True          # what the record says: the state was stale when sent
            self.health.stale_ticks += 1
            if send_s - wake > period:
                stop = f"host_stall:{1e3 * (send_s - wake):.0f}ms"
                self._warn(send_s, "the tick took %.0f ms: the state went stale before "
                           "sending; commanding zero this tick", 1e3 * (send_s - wake))
            else:
                cond = RobotCondition.from_state(state, send_s)
        dt = period if self._last_send_s is None else wake - self._last_send_s
        was_latched = self.safety.latched
        decision = self.safety.filter(act.linear_mps, act.yaw_rate_radps, cond, stop, dt,
                                      now_s=send_s)
        if decision.stopped:
            self.health.stopped_by_safety += 1
        if decision.latched is not None and was_latched is None:
            log.error("SAFETY STOP: %s; commanding zero until re-armed", decision.latched)
        self.driver.send_velocity(decision.linear_mps, decision.yaw_rate_radps)
        commanded = self.driver.commanded
        self._last_send_s = wake
        end = clock.now()
        work = end - wake
        # skip (never burst) deadlines that the work or a stall ran past
        next_k = max(k + 1, int(math.floor((end - t0) / period)) + 1)
        missed = next_k - k - 1
        h = self.health
        h.ticks += 1
        h.lateness_s.append(lateness)
        h.work_s.append(work)
        if missed:
            h.missed_ticks += missed
            h.overruns += 1
            self._leaky += 1.0
            self._warn(end, "control tick %d overran: %d tick(s) skipped (work %.1f ms, "
                       "late %.1f ms)", k, missed, 1e3 * work, 1e3 * lateness)
        else:
            self._leaky = max(0.0, self._leaky - self.overrun_leak)
        rec = TickRecord(k, wake - t0, lateness, work, missed, z, pose,
                         (act.linear_mps, act.yaw_rate_radps), commanded, measured,
                         decision.reason, stale, act.extra, self.goal, self._stop_reason,
                         self._leaky, source_error, act.done, decision.latched,
                         decision.stopped)
        return rec, next_k

    def run(self) -> RunResult:
        """Run until a termination rule fires; always ends with a zero command."""
        clock, rules = self.clock, self.rules
        self.safety.reset()
        t0 = clock.now()
        self.source.start(self.goal, t0)
        k = 0
        still = 0
        last_status_s = -math.inf
        end: RunEnd | None = None
        try:
            while end is None:
                rec, k = self._tick(k, t0)
                if self.on_tick is not None:
                    self.on_tick(rec)
                if self.on_status is not None and rec.t_s - last_status_s >= self.status_period_s:
                    last_status_s = rec.t_s
                    self.on_status(rec, self.health)
                still = still + 1 if rules.is_still(rec) else 0
                end = rules.verdict(rec, still)
                if end is not None and end.reason is EndReason.OVERRUN:
                    log.error("stopping the robot: %d overruns in a short run of ticks",
                              self.health.overruns)
        except KeyboardInterrupt:
            end = RunEnd(EndReason.STOP_REQUESTED, "SIGINT")
        except TransportError as exc:
            # the run's end carries it; the caller reports it (once)
            log.info("the link to the robot failed: %s", exc)
            end = RunEnd(EndReason.TRANSPORT_ERROR, str(exc))
        finally:
            try:
                self.driver.stop()
            except Exception as exc:  # the bus may be what failed; the RMP watchdog is the backstop
                lost = end is not None and end.reason is EndReason.TRANSPORT_ERROR
                (log.info if lost else log.error)(
                    "could not send the final stop command (the RMP's 0.4 s watchdog stops "
                    "the robot): %s", exc)
        assert end is not None
        log.info("run ended: %s after %d ticks", end, self.health.ticks)
        return RunResult(end, self.health.ticks, clock.now() - t0, self._pose, self.goal,
                         self.health.summary())
