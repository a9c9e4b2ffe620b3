"""``RMPDriver``: one poll-based connection to one RMP over any python-can bus.

One tick, one thread: the caller calls :meth:`RMPDriver.poll` (drains what the bus holds,
never blocks), reads the returned :class:`RMPState`, and sends a command. Time comes from an
injected :class:`rmp_can.clock.Clock`, so the same code runs in real time and in lockstep.

Status cycle rule (docs/protocol.md §7 and §0): 0x400-0x407 (+0x680)
arrive every 10 ms and **0x407 closes a cycle**. A 0x407 completes a cycle when

- each of 0x401-0x406 has been received at least once since the driver started, and
- a new servo-frame counter (0x402) arrived since the previous complete cycle (so a replayed
  or duplicated cycle is not counted twice, and a cycle whose 0x402 was lost is not
  published: the next counter gap counts it as dropped).

The state then gets ``t_s = clock.now()``, the monotonic receive time of the cycle. Fields
always come from the most recent valid frame of each ID. The snapshot is built at most once
per :meth:`poll`, after the last completed cycle in it.

Redundant buses: given ``[bus_a, bus_b]``, the driver reads the first (reading one is enough;
the second is drained and its frames counted as duplicates, its error frames still count)
and writes every command to all of them, as hosts of the RMP do.

Nothing here refuses a command because the state is stale: that decision belongs to the
caller's safety layer (use :meth:`RMPDriver.is_stale`); :meth:`stop` must always work.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import can

from rmp_can import codec, ids
from rmp_can.clock import Clock, MonotonicClock
from rmp_can.errors import CodecError, CommandRangeError, ConfigurationError, TransportError
from rmp_can.messages import (
    CONFIG_IDS, GAIN_VALUES, MODE_VALUES, RESET_ALL, RESET_FORE_AFT, RESET_YAW, Command,
)
from rmp_can.odometry import IntegratorOffsets, Odometry
from rmp_can.units import ModelProfile, get_profile

log = logging.getLogger(__name__)

#: Status IDs that must have been seen once before the first cycle can complete.
_REQUIRED_FOR_FIRST_CYCLE = (ids.ATTITUDE, ids.WHEEL_SPEEDS, ids.WHEEL_DISPLACEMENT,
                             ids.BODY_DISPLACEMENT, ids.MOTOR_TORQUE, ids.POWER)
#: Known IDs that carry nothing for the state; received silently (not "unknown").
_IGNORED_IDS = frozenset({ids.UI_HEARTBEAT, ids.COMMAND})

_UNUSED = object()
#: SocketCAN error-frame classes (linux/can/error.h), used to describe ``bus_error``.
_ERROR_CLASSES: tuple[tuple[int, str], ...] = (
    (0x040, "bus-off"), (0x004, "controller problem"), (0x080, "bus error"),
    (0x008, "protocol violation"), (0x020, "no ACK"), (0x010, "transceiver problem"),
    (0x001, "TX timeout"), (0x002, "lost arbitration"), (0x100, "controller restarted"),
)
_CONTROLLER_DETAILS: tuple[tuple[int, str], ...] = (
    (0x01, "RX overflow"), (0x02, "TX overflow"), (0x04, "RX warning"), (0x08, "TX warning"),
    (0x10, "RX error-passive"), (0x20, "TX error-passive"), (0x40, "back to error-active"),
)

DEFAULT_MAX_FRAMES_PER_POLL = 2000
RESET_SETTLE_S = 0.25
RESET_TOLERANCE = 1e-3  # m or rad: below this an integrator counts as reset (docs/protocol.md pitfall 7)
#: While a reset is being judged the robot may move (a balancing RMP sways; a control loop
#: starts driving at once): an integrator also counts as reset if it holds no more than the
#: distance its wheels covered since the command, times this margin (speed quantisation,
#: the 10 ms frame granularity). A counter the RMP did not reset keeps its old value on top.
RESET_TRAVEL_MARGIN = 1.25
SERVO_FRAME_S = 0.01  # s per servo frame (docs/protocol.md, 0x402)
#: A servo-frame counter that goes back by more than this many frames is a restarted base
#: (brown-out, power cycle), not reordering or a delayed frame (a few frames at most).
RESTART_MIN_BACKSTEP = 16


def describe_error_frame(msg: can.Message) -> str:
    """A short text for a python-can error frame (SocketCAN error classes when they apply)."""
    cls = msg.arbitration_id & 0x1FFFFFFF
    parts = [name for bit, name in _ERROR_CLASSES if cls & bit]
    if cls & 0x004 and len(msg.data) > 1:
        parts += [name for bit, name in _CONTROLLER_DETAILS if msg.data[1] & bit]
    what = ", ".join(parts) if parts else f"error frame 0x{cls:X}"
    return f"{what} on {msg.channel}" if msg.channel is not None else what


def _recv_parts(bus: can.BusABC) -> tuple[Any, Any]:
    """``(receive, matches)`` for draining a bus without blocking: ``receive(0)`` returns
    ``(msg | None, already_filtered)``. When the bus keeps python-can's template ``recv``, this
    is its ``_recv_internal`` (the backend hook) and the caller applies ``matches`` itself:
    that skips ~0.6 us of timing and logging per frame in ``BusABC.recv`` and, unlike
    ``BusABC.recv(0)``, does not stop early at a filtered-out frame. A bus that overrides
    ``recv`` keeps its own."""
    if type(bus).recv is not can.BusABC.recv:
        recv = bus.recv
        return (lambda timeout: (recv(timeout), True)), None
    return bus._recv_internal, bus._matches_filters


@dataclass(frozen=True)
class DriverLimits:
    """Host-side command limits, applied before the protocol's own ranges.

    ``max_linear_mps`` (> 0; the protocol allows 1176 counts = 3.54 m/s on the RMP 200) and
    ``max_yaw_rate_radps`` (> 0; the protocol allows 1024 counts = 2.29 rad/s). The defaults
    are deliberately tame for a robot driven from a laptop.
    """

    max_linear_mps: float = 1.0
    max_yaw_rate_radps: float = 1.0

    def __post_init__(self) -> None:
        for name in ("max_linear_mps", "max_yaw_rate_radps"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigurationError(f"DriverLimits.{name} must be a finite number > 0, "
                                         f"got {v!r}")

    @classmethod
    def protocol(cls, profile: str | ModelProfile | None = None) -> DriverLimits:
        """The full protocol range of a model (no host-side limit)."""
        p = get_profile(profile)
        return cls(p.max_linear_mps, p.max_yaw_rate_radps)


@dataclass(frozen=True)
class RMPState:
    """One snapshot of the robot, built when a status cycle completes. SI units, REP 103.

    ``t_s``: monotonic receive time (driver clock) of the last complete cycle, None before
    the first. Angles and rates CCW-positive. ``x_m, y_m, theta_rad``: odometry pose since
    start/reset (theta in (-pi, pi]). ``fore_aft_m, yaw_rad, left_wheel_m, right_wheel_m``:
    the integrators (minus software offsets, if the fallback reset adopted any).
    ``status_word_*`` are None until a 0x680 arrives. Counters are since the driver started.
    """

    t_s: float | None = None
    servo_frames: int | None = None
    build_id: int | None = None
    pitch_rad: float = 0.0
    pitch_rate_radps: float = 0.0
    roll_rad: float = 0.0
    roll_rate_radps: float = 0.0
    left_wheel_mps: float = 0.0
    right_wheel_mps: float = 0.0
    linear_mps: float = 0.0
    yaw_rate_radps: float = 0.0
    x_m: float = 0.0
    y_m: float = 0.0
    theta_rad: float = 0.0
    fore_aft_m: float = 0.0
    yaw_rad: float = 0.0
    left_wheel_m: float = 0.0
    right_wheel_m: float = 0.0
    left_torque_nm: float = 0.0
    right_torque_nm: float = 0.0
    mode: str = "unknown"
    gain_schedule: str = "unknown"
    ui_battery_v: float = 0.0
    base_battery_v: float = 0.0
    motors_enabled: bool = False
    status_word_1: int | None = None
    status_word_2: int | None = None
    faults: tuple[str, ...] = ()
    echo_velocity_counts: int = 0
    echo_turn_counts: int = 0
    cycles: int = 0
    dropped_cycles: int = 0
    bad_frames: int = 0
    unknown_frames: int = 0
    error_frames: int = 0
    duplicates: int = 0
    bus_error: str | None = None
    stale_after_s: float = 0.1

    @classmethod
    def _from_fields(cls, fields: dict[str, Any]) -> RMPState:
        # The driver's hot path: a frozen dataclass __init__ costs ~12 us for 38 fields
        # (one object.__setattr__ each); filling __dict__ costs ~1 us. Missing keys fall
        # back to the class defaults. Instances stay frozen for everyone else.
        obj = object.__new__(cls)
        obj.__dict__.update(fields)
        return obj

    def age_s(self, now_s: float) -> float:
        """Seconds since the cycle was received (``inf`` before the first cycle)."""
        return math.inf if self.t_s is None else now_s - self.t_s

    def is_stale(self, now_s: float) -> bool:
        """True with no cycle yet, or when the cycle is older than ``stale_after_s``."""
        return self.t_s is None or now_s - self.t_s > self.stale_after_s

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict of every field (``faults`` as a list)."""
        d = asdict(self)
        d["faults"] = list(self.faults)
        return d


@dataclass
class _Counters:
    cycles: int = 0
    dropped_cycles: int = 0
    bad_frames: int = 0
    unknown_frames: int = 0
    error_frames: int = 0
    duplicates: int = 0
    frames: int = 0
    shutdown_frames: int = 0
    commands_sent: int = 0
    counter_restarts: int = 0


class RMPDriver:
    """A poll-based session with one RMP (see the module docstring).

    :param bus: an open ``can.BusABC``, or ``[bus_a, bus_b]`` for the two redundant buses.
    :param profile: model profile name or object (``rmp200`` default; ``rmp400``, ``rmp100``,
        ``rmp50``) used for every scale factor.
    :param clock: time source (``MonotonicClock()`` default; ``FakeClock`` in tests).
    :param stale_after_s: a state older than this is stale (default 0.1 s = 10 cycles).
    :param limits: host-side command limits (:class:`DriverLimits`).
    :param owns_bus: shut the buses down on :meth:`close`.
    :param max_frames_per_poll: bound on frames drained per bus per :meth:`poll`.
    """

    def __init__(self, bus: can.BusABC | Sequence[can.BusABC], *,
                 profile: str | ModelProfile = "rmp200", clock: Clock | None = None,
                 stale_after_s: float = 0.1, limits: DriverLimits | None = None,
                 owns_bus: bool = False,
                 max_frames_per_poll: int = DEFAULT_MAX_FRAMES_PER_POLL) -> None:
        buses = list(bus) if isinstance(bus, (list, tuple)) else [bus]
        if not buses or not all(isinstance(b, can.BusABC) for b in buses):
            raise ConfigurationError("RMPDriver needs a can.BusABC or a list of them")
        if not (math.isfinite(stale_after_s) and stale_after_s > 0):
            raise ConfigurationError(f"stale_after_s must be > 0, got {stale_after_s!r}")
        if max_frames_per_poll < 1:
            raise ConfigurationError("max_frames_per_poll must be >= 1")
        self.buses: list[can.BusABC] = buses
        self.profile = get_profile(profile)
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.stale_after_s = float(stale_after_s)
        self.limits = limits if limits is not None else DriverLimits()
        self.owns_bus = owns_bus
        self.max_frames_per_poll = int(max_frames_per_poll)
        p = self.profile
        self._max_v = min(self.limits.max_linear_mps, p.max_linear_mps)
        self._max_w = min(self.limits.max_yaw_rate_radps, p.max_yaw_rate_radps)
        self._k_disp = p.displacement_counts_per_m
        self._k_yaw = p.yaw_counts_per_rad
        self.odometry = Odometry(p)
        self.offsets = IntegratorOffsets()
        self.last_command: Command | None = None
        self._n = _Counters()
        self._raw: dict[int, bytes] = {}
        self._latest: dict[int, Any] = {}
        self._ready = False
        self._last_servo: int | None = None
        self._cycle_servo: int | None = None
        self._cycle_t_s: float | None = None
        self._dirty = False
        self._bus_error: str | None = None
        self._fa_counts = 0
        self._yaw_counts = 0
        self._reset_mask = 0
        self._reset_deadline_s: float | None = None
        self._reset_holds_pose = False
        # |distance| each integrator (right, left, yaw, fore/aft; m, m, rad, m) can have
        # moved since the pending reset was sent, from the wheel speeds (see RESET_TRAVEL_MARGIN)
        self._reset_travel = [0.0, 0.0, 0.0, 0.0]
        # servo frames (the RMP's own 10 ms clock) since the reset was sent, and how many the
        # decision waits for: frames still queued in the transport when the command went out
        # were made before the RMP saw it, whatever our clock says
        self._reset_frames = 0
        self._reset_settle_frames = 0
        self._base_restarted = False
        self.integrator_reset_result: str | None = None
        self._faults_of: Any = None
        self._faults: tuple[str, ...] = ()
        self._closed = False
        self._state = RMPState(stale_after_s=self.stale_after_s)
        # dispatch on id: None = store only; a callable also folds the decoded message
        self._dispatch: dict[int, Any] = {
            ids.HEADER: None, ids.ATTITUDE: None, ids.WHEEL_SPEEDS: self._on_wheel_speeds,
            ids.WHEEL_DISPLACEMENT: None, ids.BODY_DISPLACEMENT: self._on_body_displacement,
            ids.MOTOR_TORQUE: None, ids.POWER: None, ids.COMMAND_ECHO: self._on_command_echo,
            ids.CU_STATUS: None,
        }

    @classmethod
    def open(cls, bus_options: Any, **driver_kwargs: Any) -> RMPDriver:
        """Open the buses described by CLI arguments or a mapping
        (:func:`rmp_can.bus.open_buses`) and return a driver that owns them."""
        from rmp_can.bus import open_buses
        return cls(open_buses(bus_options), owns_bus=True, **driver_kwargs)

    # --- lifecycle ------------------------------------------------------------------------

    def __enter__(self) -> RMPDriver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop using the buses (shutting them down if the driver owns them). Idempotent.
        Does not send anything: call :meth:`stop` first if the robot may be moving."""
        if self._closed:
            return
        self._closed = True
        if self.owns_bus:
            for bus in self.buses:
                try:
                    bus.shutdown()
                except Exception as exc:  # noqa: BLE001 - close must finish
                    log.warning("shutting down %s: %s", bus, exc)

    @property
    def closed(self) -> bool:
        return self._closed

    # --- receiving ------------------------------------------------------------------------

    @property
    def state(self) -> RMPState:
        """The latest snapshot (what the last :meth:`poll` returned)."""
        return self._state

    def is_stale(self) -> bool:
        """Whether the latest state is stale at the driver clock's current time."""
        return self._state.is_stale(self.clock.now())

    @property
    def counters(self) -> dict[str, int]:
        """All counters, including ones not in the state (frames, commands_sent, ...)."""
        return asdict(self._n)

    def poll(self) -> RMPState:
        """Drain the frames the buses hold (without blocking; at most ``max_frames_per_poll``
        per bus) into the state and return it. Raises :class:`TransportError` if a bus fails
        (frames already read are kept)."""
        if self._closed:
            raise TransportError("the RMP driver is closed")
        failure: BaseException | None = None
        try:
            self._drain_primary(self.buses[0])
            for bus in self.buses[1:]:
                self._drain_secondary(bus)
        except can.CanError as exc:
            failure = exc
        if self._dirty:
            self._state = self._build_state()
            self._dirty = False
        if failure is not None:
            raise TransportError(f"receiving from the RMP failed: {failure}") from failure
        return self._state

    def _drain_primary(self, bus: can.BusABC) -> None:
        # The hot path (~10 frames per 10 ms cycle): keep per-frame work to a few attribute
        # reads and dict lookups beyond codec.decode; no logging here.
        receive, matches = _recv_parts(bus)
        dispatch = self._dispatch
        raw = self._raw
        latest = self._latest
        decode = codec.decode
        profile = self.profile
        n = self._n
        count = 0
        limit = self.max_frames_per_poll
        while count < limit:
            msg, already_filtered = receive(0)
            if msg is None:
                break
            count += 1
            if not already_filtered and not matches(msg):
                continue
            if msg.is_error_frame:
                self._on_error_frame(msg)
                continue
            cid = msg.arbitration_id
            handler = dispatch.get(cid, _UNUSED)
            if handler is _UNUSED or msg.is_extended_id:
                if msg.is_extended_id or cid not in _IGNORED_IDS:
                    if cid == ids.SHUTDOWN and not msg.is_extended_id:
                        n.shutdown_frames += 1  # UI box on, motor power off (ACFR-DRV)
                    else:
                        n.unknown_frames += 1
                        self._dirty = True
                continue
            if msg.channel == "B":  # rmp_usb with keep_channel_b=True
                n.duplicates += 1
                continue
            data = msg.data
            if raw.get(cid) == data:  # unchanged payload: same decoded message (pure codec)
                m = latest[cid]
            else:
                try:
                    m = decode(cid, data, profile)
                except CodecError:
                    n.bad_frames += 1
                    self._dirty = True
                    continue
                raw[cid] = bytes(data)
                latest[cid] = m
            if handler is not None:
                handler(m)
        n.frames += count

    def _drain_secondary(self, bus: can.BusABC) -> None:
        n = self._n
        receive, matches = _recv_parts(bus)
        for _ in range(self.max_frames_per_poll):
            msg, already_filtered = receive(0)
            if msg is None:
                break
            if not already_filtered and not matches(msg):
                continue
            if msg.is_error_frame:
                self._on_error_frame(msg)
            else:
                n.duplicates += 1

    def _on_error_frame(self, msg: can.Message) -> None:
        self._n.error_frames += 1
        self._bus_error = describe_error_frame(msg)
        self._dirty = True

    def _on_wheel_speeds(self, m: Any) -> None:
        frames = m.servo_frames
        last = self._last_servo
        if last is not None:
            gap = (frames - last) & 0xFFFF
            if gap == 0:
                self._n.duplicates += 1
            elif gap >= 0x8000:  # counter went backwards: base restarted or reordering
                self._n.counter_restarts += 1
                if 0x10000 - gap > RESTART_MIN_BACKSTEP:
                    # its integrators restarted at zero too: the next reading is a new
                    # reference, not a drive back to where the base was switched on
                    self._base_restarted = True
                    log.warning("the RMP's servo-frame counter went back from %d to %d: the "
                                "base restarted; odometry continues from the new integrators",
                                last, frames)
            elif gap > 1:
                self._n.dropped_cycles += gap - 1
        if self._reset_deadline_s is not None:
            step = 1 if last is None or not 0 < gap < 0x8000 else gap
            self._reset_frames += step
            dt = SERVO_FRAME_S * step
            vl, vr = abs(m.left_wheel_mps), abs(m.right_wheel_mps)
            tr = self._reset_travel
            tr[0] += vr * dt
            tr[1] += vl * dt
            tr[2] += (vl + vr) / self.profile.track_m * dt
            tr[3] += max(vl, vr) * dt
        self._last_servo = frames

    def _on_body_displacement(self, m: Any) -> None:
        fa = round(m.fore_aft_m * self._k_disp)
        yaw = round(m.yaw_rad * self._k_yaw)
        self._fa_counts = fa
        self._yaw_counts = yaw
        if self._reset_holds_pose or self._base_restarted:
            self._base_restarted = False
            self.odometry.rereference(fa, yaw)
        else:
            self.odometry.update(fa, yaw)

    def _on_command_echo(self, m: Any) -> None:
        if not self._ready:
            latest = self._latest
            if not all(i in latest for i in _REQUIRED_FOR_FIRST_CYCLE):
                return
            self._ready = True
        if self._last_servo == self._cycle_servo:
            return  # no new servo frame since the last cycle: duplicate or incomplete
        self._cycle_servo = self._last_servo
        self._n.cycles += 1
        now = self.clock.now()
        self._cycle_t_s = now
        self._dirty = True
        if self._reset_deadline_s is not None and now >= self._reset_deadline_s \
                and self._reset_frames >= self._reset_settle_frames:
            self._resolve_reset()

    def _build_state(self) -> RMPState:
        latest = self._latest
        n = self._n
        counters = {"cycles": n.cycles, "dropped_cycles": n.dropped_cycles,
                    "bad_frames": n.bad_frames, "unknown_frames": n.unknown_frames,
                    "error_frames": n.error_frames, "duplicates": n.duplicates,
                    "bus_error": self._bus_error, "stale_after_s": self.stale_after_s}
        if self._cycle_t_s is None:
            return RMPState._from_fields(counters)
        att = latest[ids.ATTITUDE]
        ws = latest[ids.WHEEL_SPEEDS]
        wd = latest[ids.WHEEL_DISPLACEMENT]
        tq = latest[ids.MOTOR_TORQUE]
        pw = latest[ids.POWER]
        hdr = latest.get(ids.HEADER)
        echo = latest.get(ids.COMMAND_ECHO)
        cu = latest.get(ids.CU_STATUS)
        off = self.offsets
        kd = self._k_disp
        odo = self.odometry
        if off.counts == [0, 0, 0, 0]:
            left_m, right_m = wd.left_wheel_m, wd.right_wheel_m
            fa_m, yaw_rad = self._fa_counts / kd, self._yaw_counts / self._k_yaw
        else:
            left_m = off.apply(1, round(wd.left_wheel_m * kd)) / kd
            right_m = off.apply(0, round(wd.right_wheel_m * kd)) / kd
            fa_m = off.apply(3, self._fa_counts) / kd
            yaw_rad = off.apply(2, self._yaw_counts) / self._k_yaw
        if cu is not self._faults_of:
            self._faults_of = cu
            self._faults = tuple(cu.faults) if cu is not None else ()
        lw, rw = ws.left_wheel_mps, ws.right_wheel_mps
        has_cu = cu is not None
        counters.update({
            "t_s": self._cycle_t_s, "servo_frames": ws.servo_frames,
            "build_id": hdr.build_id if hdr is not None else None,
            "pitch_rad": att.pitch_rad, "pitch_rate_radps": att.pitch_rate_radps,
            "roll_rad": att.roll_rad, "roll_rate_radps": att.roll_rate_radps,
            "left_wheel_mps": lw, "right_wheel_mps": rw, "linear_mps": 0.5 * (lw + rw),
            "yaw_rate_radps": ws.yaw_rate_radps,
            "x_m": odo.x_m, "y_m": odo.y_m, "theta_rad": odo.theta_rad,
            "fore_aft_m": fa_m, "yaw_rad": yaw_rad,
            "left_wheel_m": left_m, "right_wheel_m": right_m,
            "left_torque_nm": tq.left_torque_nm, "right_torque_nm": tq.right_torque_nm,
            "mode": pw.mode, "gain_schedule": pw.gain_schedule,
            "ui_battery_v": pw.ui_battery_v, "base_battery_v": pw.base_battery_v,
            "motors_enabled": cu.motors_enabled if has_cu else False,
            "status_word_1": cu.status_word_1 if has_cu else None,
            "status_word_2": cu.status_word_2 if has_cu else None,
            "faults": self._faults,
            "echo_velocity_counts": echo.velocity_counts if echo is not None else 0,
            "echo_turn_counts": echo.turn_counts if echo is not None else 0,
        })
        return RMPState._from_fields(counters)

    def wait_for_cycle(self, timeout_s: float) -> RMPState:
        """Poll (sleeping ~1 ms on the clock between polls) until a new complete status cycle
        arrives; raises :class:`TransportError` after ``timeout_s`` seconds without one."""
        clock = self.clock
        deadline = clock.now() + timeout_s
        start_cycles = self._n.cycles
        start_frames = self._n.frames
        start_shutdown = self._n.shutdown_frames
        while True:
            state = self.poll()
            if self._n.cycles > start_cycles:
                return state
            now = clock.now()
            if now >= deadline:
                raise TransportError(self._silence_reason(
                    timeout_s, self._n.frames - start_frames,
                    self._n.shutdown_frames - start_shutdown))
            clock.sleep_until(min(now + 0.001, deadline))

    def _silence_reason(self, timeout_s: float, frames: int, shutdown_frames: int) -> str:
        where = ", ".join(str(getattr(b, "channel_info", b)) for b in self.buses)
        msg = f"no complete status cycle from the RMP within {timeout_s:g} s on {where}"
        if shutdown_frames:
            return (f"{msg}: saw {shutdown_frames} shutdown (0x412) frames, which the UI box "
                    "sends when it is on but motor power is off (press the yellow button)")
        if frames == 0:
            return (f"{msg}: nothing received. Is the RMP powered (by USB: connect USB first, "
                    "then power the RMP, else power-cycle it), the cable in, the bitrate "
                    "500000? Try `rmp-can doctor`.")
        return (f"{msg}: {frames} frames received but no cycle completed "
                f"(bad {self._n.bad_frames}, unknown {self._n.unknown_frames}, "
                f"error frames {self._n.error_frames}; last bus error: {self._bus_error}); "
                "check the --model and the bus")

    # --- integrator reset -----------------------------------------------------------------

    @property
    def integrator_reset_pending(self) -> bool:
        """True between :meth:`reset_integrators` and its software-fallback decision."""
        return self._reset_deadline_s is not None

    def _resolve_reset(self) -> None:
        wd = self._latest.get(ids.WHEEL_DISPLACEMENT)
        kd = self._k_disp
        left, right = ((round(wd.left_wheel_m * kd), round(wd.right_wheel_m * kd))
                       if wd is not None else (0, 0))
        raw = (right, left, self._yaw_counts, self._fa_counts)
        tol = tuple(RESET_TOLERANCE + RESET_TRAVEL_MARGIN * t for t in self._reset_travel)
        ok = self.offsets.resolve(self._reset_mask, raw,
                                  (1 / kd, 1 / kd, 1 / self._k_yaw, 1 / kd), tol)
        self.integrator_reset_result = "hardware" if ok else "software"
        if not ok:
            log.warning("integrator reset (mask 0x%X) did not take effect in the RMP; using "
                        "software offsets %s", self._reset_mask, raw)
        self._reset_deadline_s = None
        self._reset_holds_pose = False
        self._dirty = True

    # --- sending --------------------------------------------------------------------------

    def _send(self, can_id: int, data: bytes) -> None:
        if self._closed:
            raise TransportError("the RMP driver is closed")
        msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
        failures: list[tuple[can.BusABC, can.CanError]] = []
        for bus in self.buses:  # every bus, even after one fails: stop() must reach the RMP
            try:
                bus.send(msg)
            except can.CanError as exc:
                failures.append((bus, exc))
        self._n.commands_sent += 1
        if failures:
            where = "; ".join(f"{getattr(b, 'channel_info', b)}: {e}" for b, e in failures)
            raise TransportError(f"sending 0x{can_id:03X} to the RMP failed on {where}") \
                from failures[0][1]

    def send_command(self, cmd: Command) -> Command:
        """Send a prebuilt 0x413 (range-checked by the codec) to every bus."""
        _, data = codec.encode_frame(cmd, self.profile)
        self._send(ids.COMMAND, data)
        self.last_command = cmd
        return cmd

    @property
    def max_linear_mps(self) -> float:
        """Effective speed limit: the smaller of the driver limit and the protocol range."""
        return self._max_v

    @property
    def max_yaw_rate_radps(self) -> float:
        """Effective turn-rate limit: the smaller of the driver limit and the protocol range."""
        return self._max_w

    def make_velocity_command(self, linear_mps: float, yaw_rate_radps: float) -> Command:
        """Pure builder behind :meth:`send_velocity`: clamp to the limits, then encode-ready
        :class:`Command`. Non-finite values raise :class:`CommandRangeError`."""
        try:
            v = float(linear_mps)
            w = float(yaw_rate_radps)
        except (TypeError, ValueError):
            raise CommandRangeError(
                f"velocity command needs numbers, got {linear_mps!r}, {yaw_rate_radps!r}") \
                from None
        if not (math.isfinite(v) and math.isfinite(w)):
            raise CommandRangeError(f"refusing a non-finite velocity command ({v!r} m/s, "
                                    f"{w!r} rad/s); nothing was sent")
        mv, mw = self._max_v, self._max_w
        v = mv if v > mv else -mv if v < -mv else v
        w = mw if w > mw else -mw if w < -mw else w
        return codec.make_velocity_command(v, w, self.profile)

    def send_velocity(self, linear_mps: float, yaw_rate_radps: float) -> Command:
        """Command a forward speed (m/s) and a CCW-positive yaw rate (rad/s).

        Values are clamped to the driver limits and to the protocol ranges (1176 velocity
        counts, 1024 turn counts). Non-finite values raise :class:`CommandRangeError` and
        nothing is sent. Returns the :class:`Command` sent."""
        return self.send_command(self.make_velocity_command(linear_mps, yaw_rate_radps))

    def stop(self) -> Command:
        """Send a zero motion command (to every bus)."""
        return self.send_command(Command(0, 0))

    def shutdown(self) -> None:
        """Send 0x412, which shuts the RMP down immediately. Only when asked for."""
        self._send(ids.SHUTDOWN, bytes(8))

    def send_config(self, config: int | str, param: int) -> Command:
        """Send a configuration command by id or name with zero motion (ACFR style: send
        configuration while stopped)."""
        return self.send_command(codec.make_config_command(config, param, profile=self.profile))

    @staticmethod
    def _fraction_param(name: str, fraction: float, full_scale: int) -> int:
        try:
            f = float(fraction)
        except (TypeError, ValueError):
            raise CommandRangeError(f"{name} must be a number in [0, 1], got {fraction!r}") \
                from None
        if not (math.isfinite(f) and 0.0 <= f <= 1.0):
            raise CommandRangeError(f"{name} must be in [0, 1], got {fraction!r}")
        return int(math.floor(f * full_scale + 1e-9))  # floor: never more than asked

    def set_velocity_scale(self, fraction: float) -> Command:
        """Max velocity scale factor, ``fraction`` in [0, 1] (sent as 0..16, floored)."""
        return self.send_config("velocity_scale",
                                self._fraction_param("velocity scale", fraction, 16))

    def set_acceleration_scale(self, fraction: float) -> Command:
        """Max acceleration scale factor, ``fraction`` in [0, 1] (0..16)."""
        return self.send_config("acceleration_scale",
                                self._fraction_param("acceleration scale", fraction, 16))

    def set_turn_scale(self, fraction: float) -> Command:
        """Max turn-rate scale factor, ``fraction`` in [0, 1] (0..16)."""
        return self.send_config("turn_scale", self._fraction_param("turn scale", fraction, 16))

    def set_current_limit_scale(self, fraction: float) -> Command:
        """Current limit scale factor, ``fraction`` in [0, 1] (0..256; 1.0 sends 256, not
        LIB's 0 of docs/protocol.md pitfall 6)."""
        return self.send_config("current_limit_scale",
                                self._fraction_param("current limit scale", fraction, 256))

    def set_gain_schedule(self, name: str) -> Command:
        """Balance controller gain schedule: ``light``, ``tall`` or ``heavy``."""
        try:
            value = GAIN_VALUES[name]
        except KeyError:
            raise CommandRangeError(f"unknown gain schedule {name!r}; choose "
                                    + ", ".join(GAIN_VALUES)) from None
        return self.send_config("gain_schedule", value)

    def set_balance_lockout(self, locked: bool) -> Command:
        """True: balancing not allowed; False: allowed."""
        return self.send_config("balance_lockout", 1 if locked else 0)

    def set_operational_mode(self, mode: str) -> Command:
        """``tractor``, ``balance`` or ``power_down``."""
        value = MODE_VALUES.get(mode)
        if value is None or value == MODE_VALUES["disabled"]:
            raise CommandRangeError(f"unknown operational mode {mode!r}; choose tractor, "
                                    "balance or power_down")
        return self.send_config("operational_mode", value)

    def reset_integrators(self, mask: int = RESET_ALL, *, software_fallback: bool = True,
                          settle_s: float = RESET_SETTLE_S) -> Command:
        """Reset the integrators in ``mask`` (0x01 right wheel, 0x02 left, 0x04 yaw,
        0x08 fore/aft). Does not block.

        When the mask includes yaw or fore/aft, the odometry pose restarts at (0, 0, 0).
        With ``software_fallback`` (docs/protocol.md, pitfall 7): for ``settle_s`` (~0.25 s)
        the pose is held (the counters may jump to zero at any frame), then the first
        complete cycle that is also ``settle_s`` later on the RMP's own servo-frame clock
        (frames still in the transport's queue were made before the RMP saw the reset)
        decides: every masked integrator within 1e-3 (m or rad) of zero, plus
        what the wheels travelled since this call (the robot may be moving: a balancing base
        sways, a control loop drives at once), means the reset worked; otherwise the current
        values become software offsets. See :attr:`integrator_reset_pending` and
        :attr:`integrator_reset_result` (``"hardware"``/``"software"``; ``"sent"`` without the
        fallback)."""
        cmd = self.send_config(CONFIG_IDS["reset_integrators"], mask)
        touches_pose = bool(mask & (RESET_YAW | RESET_FORE_AFT))
        if touches_pose:
            self.odometry.reset()
        if software_fallback:
            self._reset_mask = mask
            self._reset_deadline_s = self.clock.now() + settle_s
            self._reset_travel = [0.0, 0.0, 0.0, 0.0]
            self._reset_frames = 0
            self._reset_settle_frames = int(round(settle_s / SERVO_FRAME_S))
            self._reset_holds_pose = touches_pose
            self.integrator_reset_result = None
        else:
            self.offsets.resolve(mask, (0, 0, 0, 0), (1.0, 1.0, 1.0, 1.0))
            self.integrator_reset_result = "sent"
        self._dirty = True
        return cmd
