"""What the campaign records: both sides of every command, the expected outcome of a
scenario, one scenario's result, and the stack's own words (its log messages).

Constants here fix the campaign's geometry: the goal each run drives to, when the fault
begins on the run's time line, and the driver's staleness limit the judge holds it to.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from enum import Enum
from typing import Any

from aopi_hw.control.loop import TerminationRules

#: The lockstep rig's goal (x m, y m, theta rad) and fault onset on the emulator's clock (s).
GOAL = (2.5, -1.0, -0.6)
ONSET_S = 3.0
#: The driver's staleness limit in every rig (s): the judge holds the stack to it.
STALE_AFTER_S = 0.1
#: The RMP's status period (s): one cycle of 0x400-0x407 + 0x680 every 10 ms.
STATUS_PERIOD_S = 0.01
#: At rest, by the robot's ground truth (what a person next to it would call stopped).
REST_V_MPS, REST_W_RADPS = 0.02, 0.05
RULES = TerminationRules(timeout_s=40.0, stopped_ticks=15, start_grace_s=2.0)
#: The real-time rig drives a shorter way (wall time), with the fault 2 s into the run.
PTY_GOAL = (1.8, -0.6, -0.4)
PTY_ONSET_S = 2.0
#: Frames wait in the receive buffer until the next tick polls them, and the driver stamps
#: a frame when it reads it, so the data behind a command sent on "fresh" state (driver age
#: <= 100 ms) can be one control period (33 ms) plus one status period (10 ms) older.
DATA_AGE_SLACK_S = 1.0 / 30.0 + STATUS_PERIOD_S + 0.002
_WATCHED_LOGGERS = ("aopi_hw", "rmp_can", "virtual_rmp")


class Outcome(str, Enum):
    """What a scenario's run must do, by design (docs/reliability.md, "Expected outcomes").

    - ``goal``: the fault is harmless (the driver absorbs it, the data stay fresh and
      plausible); the run reaches its goal as a normal ``complete`` execution;
    - ``safety_stop``: the host detects the fault, latches a stop, commands zero and ends
      the run as ``safety_stop``; the robot never gets a non-zero command after it, even
      when the fault is over;
    - ``abort``: the run cannot go on (the control process overruns, the pad is lost): it
      ends ``aborted`` with the robot commanded to zero;
    - ``rerun``: the link itself is gone (the adapter unplugged): the run ends
      ``transport_error``; a new run, once the link is back, re-arms and reaches the goal.
    """

    GOAL = "goal"
    SAFETY_STOP = "safety_stop"
    ABORT = "abort"
    RERUN = "rerun"


@dataclass(frozen=True, slots=True)
class Sent:
    """The sender's side of one command: when, on what state, what."""

    t_s: float
    age_s: float               # driver state age at the moment of sending (inf: no cycle)
    servo: int | None          # servo-frame counter of that state
    valid: bool                # a cycle received, motors enabled, no E-stop, no sensor fault
    counts: tuple[int, int]    # (velocity, turn) counts actually sent


@dataclass(frozen=True, slots=True)
class Received:
    """The robot's side of one command: when the robot decoded it and what it held."""

    t_s: float
    counts: tuple[int, int]
    servo_now: int | None      # the robot's newest servo-frame counter at that moment
    since_cycle_s: float = 0.0  # time since that newest cycle was generated


@dataclass
class Result:
    """One scenario's outcome (what the table and the tests read). Times in s; the ones
    named ``*_s`` after a fault are measured from its onset on the robot's clock (the
    emulator's in lockstep, the monotonic clock on the pty rig)."""

    name: str
    transport: str
    fault: str
    expect: str = Outcome.GOAL.value
    outcome: str | None = None            # what the run did (an Outcome value, or "other")
    survived: bool = False
    failures: list[str] = field(default_factory=list)   # why it did not survive
    violations: list[str] = field(default_factory=list)
    commands_sent: int = 0
    commands_received: int = 0
    nonzero_received: int = 0
    max_true_age_nonzero_s: float | None = None
    onset_s: float | None = None          # fault onset on the robot's clock
    zero_received_s: float | None = None  # robot side: onset -> first zero command received
    nonzero_after_stop: int = 0           # robot side: non-zero commands after that zero
    detected_s: float | None = None       # host side: onset -> the safety stop latched
    commanded_zero_s: float | None = None  # host side: onset -> first command forced to zero
    stopped_s: float | None = None        # ground truth: onset -> robot at rest
    stale_latency_s: float | None = None  # host: data 100 ms old -> command forced to zero
    watched_s: float | None = None        # onset -> the end of watching the robot
    stop_note: str = ""
    safety_fault: str | None = None       # the latched SafetyFault value
    safety_detail: str | None = None
    recovered: bool | None = None
    recovery_note: str = ""
    run_status: list[str] = field(default_factory=list)    # the EpisodeResult's status
    stored_status: list[str] = field(default_factory=list)  # the dataset's status
    stored_end: list[str | None] = field(default_factory=list)  # its end reason: detail
    run_reason: list[str] = field(default_factory=list)
    last_point_safety: str | None = None  # the last stored point's extra["safety"]
    stale_ticks: int = 0
    stale_points: int = 0                 # points whose extra says stale (the run's record)
    safety_reasons: dict[str, int] = field(default_factory=dict)
    counters: dict[str, Any] = field(default_factory=dict)
    messages: list[str] = field(default_factory=list)
    data_lost: int = 0
    #: real-time attempts voided because the robot's side itself paused (tests.faultlab.rt)
    rig_voids: list[str] = field(default_factory=list)
    robot_lag_s: float | None = None      # how far the robot's side fell behind its clock
    link_lag_s: float | None = None       # how late the link delivered the robot's bytes
    wall_s: float = 0.0
    error: str | None = None

    def crashed(self, exc: BaseException) -> None:
        """The scenario itself raised: it failed, with the exception as its error."""
        self.error = f"{type(exc).__name__}: {exc}"
        self.survived = False
        self.failures.append(f"the scenario crashed: {self.error}")

    @property
    def reported(self) -> bool:
        return bool(self.messages)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["reported"] = self.reported
        return d


class _Capture(logging.Handler):
    """Collects WARNING+ log messages of the stack during one scenario."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        msg = f"{record.name}: {record.getMessage()}"
        if msg not in self.messages:
            self.messages.append(msg)


def capture_logs() -> tuple[_Capture, Callable[[], None]]:
    """Start collecting the stack's warnings; returns the collector and its remover."""
    h = _Capture()
    loggers = [logging.getLogger(n) for n in _WATCHED_LOGGERS]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.addHandler(h)
        if lg.getEffectiveLevel() > logging.WARNING:   # the CLI quiets the root logger
            lg.setLevel(logging.WARNING)

    def remove() -> None:
        for lg, level in zip(loggers, levels, strict=True):
            lg.removeHandler(h)
            lg.setLevel(level)
    return h, remove


class WitnessDriver:
    """Wraps the real driver for the loop: every command sent is recorded with the age,
    servo counter and validity of the state it was computed from, read at send time."""

    def __init__(self, driver: Any, clock: Any) -> None:
        self.inner, self.clock = driver, clock
        self.sent: list[Sent] = []
        #: (time after the poll, bytes the port had read): where the port counts them
        self.reads: list[tuple[float, int]] = []
        stats = getattr(driver.buses[0], "stats", None) if hasattr(driver, "buses") else None
        self._port_stats = stats if hasattr(stats, "bytes_read") else None
        self._bus = driver.buses[0] if self._port_stats is not None else None

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def poll(self) -> Any:
        st = self.inner.poll()
        if self._bus is not None:
            self.reads.append((self.clock.now(), self._bus.stats.bytes_read))
        return st

    def _before(self) -> tuple[float, float, int | None, bool]:
        st = self.inner.state
        now = self.clock.now()
        valid = (st.t_s is not None and bool(st.motors_enabled) and not st.estop_open
                 and not st.sensor_faults)
        return now, st.age_s(now), st.servo_frames, valid

    def _record(self, before: tuple[float, float, int | None, bool], cmd: Any) -> None:
        self.sent.append(Sent(*before, (cmd.velocity_counts, cmd.turn_counts)))

    def send_velocity(self, linear_mps: float, yaw_rate_radps: float) -> Any:
        before = self._before()
        cmd = self.inner.send_velocity(linear_mps, yaw_rate_radps)
        self._record(before, cmd)
        return cmd

    def stop(self) -> Any:
        before = self._before()
        cmd = self.inner.stop()
        self._record(before, cmd)
        return cmd


def ms(x: float | None) -> str:
    """``"133 ms"``, or a dash for None."""
    return "—" if x is None or not math.isfinite(x) else f"{x * 1e3:.0f} ms"
