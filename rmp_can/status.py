"""Status assembly: fold received RMP frames into an :class:`RMPState`. Pure: no bus, no clock.

:class:`StatusAssembler` takes ``(can_id, data, t_s)`` triples (the receive time comes from
the caller), so a recorded capture replays into exactly the states the driver saw, and
every freshness and plausibility rule is tested on frames without any bus.

Cycle rule (docs/protocol.md §7): 0x400-0x407 and 0x680 arrive every 10 ms and
**0x407 closes a cycle**. A 0x407 completes a cycle when every required message
(:data:`REQUIRED_IDS`) has been received at least once, and a new servo-frame counter (0x402)
arrived since the previous complete cycle (a replayed or duplicated cycle is not counted
twice; a cycle whose 0x402 was lost is not published: the next counter gap counts it).

Freshness is judged **per message**: a state's ``t_s`` is the receive time of the *oldest*
of the required messages it is built from, so a cycle that lacks one does not refresh it
(the state goes stale after ``stale_after_s`` without, say, 0x401, even if 0x402 and 0x407
keep arriving); the cycle is reported in ``missing`` and counted in ``incomplete_cycles``.
And **on the robot's clock**: frames that arrive late together (a backlog in the adapter
or pty after the host stalled) are dated by the servo-frame counter, not by when they
were read, so old data never passes for fresh.

Sensor faults (sticky until :meth:`StatusAssembler.clear_faults`, so a fault in a cycle the
caller never looked at is not lost):

- ``undecodable``: a frame of a required ID that the codec refuses (wrong length, a mode
  value the protocol does not define);
- ``implausible``: a value the base cannot have (:class:`Plausibility`, limits from the
  model profile and docs/protocol.md, each with its source);
- ``stalled``: motion commanded (:meth:`StatusAssembler.note_command`) or wheel speeds
  reported while all four integrators stay bit-identical for ``stall_window_s`` — a dead
  encoder or a stuck firmware task whose servo counter still counts.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from dataclasses import fields as dataclass_fields
from enum import Enum
from typing import Any

from rmp_can import codec, ids
from rmp_can.errors import CodecError
from rmp_can.messages import ESTOP_OPEN_BITS, MOTORS_ENABLED_BIT, NAMES, RESET_FORE_AFT, RESET_YAW
from rmp_can.odometry import IntegratorOffsets, Odometry
from rmp_can.units import ModelProfile, counter_delta32, get_profile

#: The status messages the state (and so the control loop) depends on: attitude, wheel
#: speeds, both integrator messages, torques, power/mode and the CU status words. 0x400
#: (build id) and 0x407 (command echo, which closes the cycle) are not needed for control.
REQUIRED_IDS: tuple[int, ...] = (ids.ATTITUDE, ids.WHEEL_SPEEDS, ids.WHEEL_DISPLACEMENT,
                                 ids.BODY_DISPLACEMENT, ids.MOTOR_TORQUE, ids.POWER,
                                 ids.CU_STATUS)
_BIT = {cid: 1 << i for i, cid in enumerate(REQUIRED_IDS)}
_ALL_REQUIRED = (1 << len(REQUIRED_IDS)) - 1
#: Known IDs that carry nothing for the state; received silently (not "unknown").
IGNORED_IDS = frozenset({ids.UI_HEARTBEAT, ids.COMMAND})
#: The IDs the state is built from.
STATE_IDS = frozenset({ids.HEADER, *REQUIRED_IDS, ids.COMMAND_ECHO})

RESET_SETTLE_S = 0.25
#: m or rad: an integrator this close to zero is reset (docs/protocol.md pitfall 7)
RESET_TOLERANCE = 1e-3
#: While a reset is being judged the robot may move (a balancing RMP sways; a control loop
#: starts driving at once): an integrator also counts as reset if it holds no more than the
#: distance its wheels covered since the command, times this margin (speed quantisation,
#: the 10 ms frame granularity). A counter the RMP did not reset keeps its old value on top.
RESET_TRAVEL_MARGIN = 1.25
#: A servo-frame counter that goes back by more than this many frames is a restarted base
#: (brown-out, power cycle), not reordering or a delayed frame (a few frames at most).
RESTART_MIN_BACKSTEP = 16
#: How fast the robot-clock baseline may creep up (s per s): 1000 ppm, 20x a cheap crystal's
#: drift, so drift never reads as lag, while a backlog of 0.1 s takes 100 s to be absorbed.
_BASE_CREEP = 1e-3


def _oldest_of(msg_t: dict[int, float]) -> int:
    """The required id received longest ago (the first such in REQUIRED_IDS order on a tie,
    as ``min(REQUIRED_IDS, key=msg_t.__getitem__)``)."""
    a, b, c, d, e, f, g = REQUIRED_IDS
    best, t = a, msg_t[a]
    for cid in (b, c, d, e, f, g):
        tc = msg_t[cid]
        if tc < t:
            best, t = cid, tc
    return best


def message_label(can_id: int) -> str:
    """``"attitude (0x401)"``: how messages are named in reasons and errors."""
    label = _LABELS.get(can_id)
    return label if label is not None else f"{NAMES.get(can_id, 'unknown')} (0x{can_id:03X})"


_LABELS: dict[int, str] = {}
_LABELS.update({cid: message_label(cid) for cid in NAMES})   # built per state: precomputed


class SensorFaultKind(str, Enum):
    """What is wrong with the robot's sensor data (see the module docstring)."""

    UNDECODABLE = "undecodable"
    IMPLAUSIBLE = "implausible"
    STALLED = "stalled"


@dataclass(frozen=True, slots=True)
class SensorFault:
    """One sensor fault: its kind, a one-line detail, and when it was first seen (s)."""

    kind: SensorFaultKind
    detail: str
    t_s: float

    def __str__(self) -> str:
        return f"{self.kind.value}: {self.detail}"


@dataclass(frozen=True, slots=True)
class Plausibility:
    """Limits beyond which a reading is a sensor fault, not the robot. SI units.

    - ``max_pitch_rad`` (0.5 rad, 29 deg): beyond what the base can recover from. The
      largest wheel torque the protocol can even report is 32767 / 1094 = 29.95 N*m per
      wheel (0x405 scale, docs/protocol.md §4); on 0.24 m wheels under a 64 kg base that is
      at most ~3.9 m/s^2, which holds an inverted pendulum up to atan(3.9 / 9.81) = 22 deg.
      Past 0.5 rad the base has fallen (or the sensor is broken); caster models resting on
      their caster lean a few degrees.
    - ``max_wheel_speed_mps``: 1.5x the model's full-scale command (1176 counts = 8 mph =
      3.58 m/s on the RMP 200, docs/protocol.md §6.2), so a wheel spinning free on
      slippery ground still passes.
    - ``base_battery_v`` (36-100 V): the powerbase pack is 72 V nominal, 66 V minimum, read
      76-78 V fully charged (docs/protocol.md §9); half nominal is a dead pack,
      and over 100 V no NiMH/Li pack of this size can read.
    - ``ui_battery_v`` (3-16 V): the UI battery is a 12 V-class pack (captures read 6.4-9.3
      V; ACFR's minimum is 6 V).
    - integrator steps: between two readings, no wheel can travel more than
      ``max_wheel_speed_mps`` x the servo frames elapsed x 10 ms (+ ``step_slack_m``);
      the yaw integrator counts (right - left), so twice that.
    - stall: motion commanded (``stall_linear_mps``/``stall_yaw_radps``) or a wheel speed
      of ``stall_linear_mps`` reported while all four integrators stay bit-identical for
      ``stall_window_s`` (0.3 s). At 0.05 m/s a wheel moves 1.7 mm = 55 counts per 10 ms
      frame, so 0.3 s of identical counts is ~1,600 counts that never came; a command takes
      ~0.15 s to show in the wheels (reported for a later RMP generation) and the balancing
      controller moves the wheels at once, so 0.3 s is twice the response time.
    """

    max_pitch_rad: float = 0.5
    max_wheel_speed_mps: float = 5.36
    base_battery_v: tuple[float, float] = (36.0, 100.0)
    ui_battery_v: tuple[float, float] = (3.0, 16.0)
    step_slack_m: float = 0.01
    stall_window_s: float = 0.3
    stall_linear_mps: float = 0.05
    stall_yaw_radps: float = 0.15

    @classmethod
    def for_profile(cls, profile: str | ModelProfile | None = None) -> Plausibility:
        """The limits of a model (wheel speed from its full-scale command)."""
        p = get_profile(profile)
        return cls(max_wheel_speed_mps=round(1.5 * p.max_linear_mps, 2))


@dataclass(frozen=True)
class RMPState:
    """One snapshot of the robot, built when a status cycle completes. SI units, REP 103.

    ``t_s``: receive time (caller's clock) of the *oldest* required message the state is
    built from (so the state is as fresh as its stalest part); None before the first cycle.
    If the frames themselves are late (a backlog: judged on the robot's servo-frame clock,
    see :meth:`StatusAssembler._data_time`), ``t_s`` is when the robot produced the cycle.
    ``cycle_t_s``: when the last complete cycle closed. ``missing``: labels of the required
    messages the last complete cycle lacked; ``stale_message``: the oldest one (None when the
    whole cycle is late).
    Angles and rates CCW-positive. ``x_m, y_m, theta_rad``: odometry pose since start/reset
    (theta in (-pi, pi]). ``fore_aft_m, yaw_rad, left_wheel_m, right_wheel_m``: the
    integrators (minus software offsets, if the fallback reset adopted any).
    ``status_word_*`` are None until a 0x680 arrives. ``sensor_faults``: sticky sensor faults
    (:class:`SensorFault`). Counters are since the assembler started.
    """

    t_s: float | None = None
    cycle_t_s: float | None = None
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
    estop_open: bool = False
    status_word_1: int | None = None
    status_word_2: int | None = None
    faults: tuple[str, ...] = ()
    sensor_faults: tuple[SensorFault, ...] = ()
    missing: tuple[str, ...] = ()
    stale_message: str | None = None
    echo_velocity_counts: int = 0
    echo_turn_counts: int = 0
    cycles: int = 0
    dropped_cycles: int = 0
    incomplete_cycles: int = 0
    bad_frames: int = 0
    unknown_frames: int = 0
    error_frames: int = 0
    duplicates: int = 0
    bus_error: str | None = None
    stale_after_s: float = 0.1

    @classmethod
    def _from_fields(cls, fields: dict[str, Any]) -> RMPState:
        """The state holding ``fields``: a dict of every field, which nothing else keeps (the
        assembler builds one per poll). The frozen dataclass ``__init__`` sets each of the 45
        fields through ``object.__setattr__``: ~90k instructions a state, a third of what a
        driver+emulator status cycle costs in all; taking over a filled dict costs ~7k."""
        state = object.__new__(cls)
        object.__setattr__(state, "__dict__", fields)
        return state

    def age_s(self, now_s: float) -> float:
        """Seconds since the oldest required message arrived (``inf`` before the first)."""
        return math.inf if self.t_s is None else now_s - self.t_s

    def is_stale(self, now_s: float) -> bool:
        """True with no cycle yet, or when a required message is older than
        ``stale_after_s``."""
        return self.t_s is None or now_s - self.t_s > self.stale_after_s

    def stale_reason(self, now_s: float) -> str | None:
        """A one-line reason when stale (which message, for how long), else None."""
        if self.t_s is None:
            return "no complete status cycle received yet"
        age = now_s - self.t_s
        if age <= self.stale_after_s:
            return None
        lim = f"(limit {1e3 * self.stale_after_s:.0f} ms)"
        # Silence first: when nothing closed a cycle for a good part of the window, that is
        # the cause, even if the last cycle was itself read a little late (frames wait in
        # the receive buffer until the tick polls them, so its data time may be earlier).
        silent_s = now_s - self.cycle_t_s if self.cycle_t_s is not None else age
        if silent_s > 0.5 * self.stale_after_s:
            return (f"no complete status cycle for {1e3 * silent_s:.0f} ms (the newest data "
                    f"{1e3 * age:.0f} ms old) {lim}")
        if self.stale_message is None:
            return (f"the status data is {1e3 * age:.0f} ms old by the robot's servo-frame clock "
                    f"{lim}: frames arrive late (a backlog behind a stalled host or link)")
        return f"no {self.stale_message} for {1e3 * age:.0f} ms {lim}"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict of every field (tuples as lists, faults as text)."""
        d = asdict(self)
        d["faults"] = list(self.faults)
        d["missing"] = list(self.missing)
        d["sensor_faults"] = [str(f) for f in self.sensor_faults]
        return d


@dataclass
class StatusCounters:
    """Frame and cycle counters since the assembler started."""

    cycles: int = 0
    dropped_cycles: int = 0
    incomplete_cycles: int = 0
    bad_frames: int = 0
    unknown_frames: int = 0
    error_frames: int = 0
    duplicates: int = 0
    shutdown_frames: int = 0
    counter_restarts: int = 0


@dataclass
class _Reset:
    mask: int
    deadline_s: float
    holds_pose: bool
    #: servo frames (the RMP's own 10 ms clock) the decision waits for: frames still queued
    #: in the transport when the command went out were made before the RMP saw it
    settle_frames: int = 0
    frames: int = 0
    #: |distance| each integrator (right, left, yaw, fore/aft; m, m, rad, m) can have moved
    #: since the command, from the wheel speeds (see RESET_TRAVEL_MARGIN)
    travel: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


class StatusAssembler:
    """Folds RMP frames into states (see the module docstring).

    :param profile: model profile (scales, plausibility limits).
    :param stale_after_s: a required message older than this makes the state stale.
    :param plausibility: limits (default :meth:`Plausibility.for_profile`).
    """

    def __init__(self, profile: str | ModelProfile = "rmp200", *, stale_after_s: float = 0.1,
                 plausibility: Plausibility | None = None) -> None:
        self.profile = p = get_profile(profile)
        self.stale_after_s = float(stale_after_s)
        self.limits = plausibility if plausibility is not None else Plausibility.for_profile(p)
        self.odometry = Odometry(p)
        self.offsets = IntegratorOffsets()
        self.counters = StatusCounters()
        self.integrator_reset_result: str | None = None
        self._k_disp = p.displacement_counts_per_m
        self._k_yaw = p.yaw_counts_per_rad
        lim = self.limits
        self._max_step_counts = (lim.max_wheel_speed_mps * p.servo_frame_s * self._k_disp)
        self._slack_counts = lim.step_slack_m * self._k_disp
        self._raw: dict[int, bytes] = {}
        self._latest: dict[int, Any] = {}
        self._msg_t: dict[int, float] = {}
        self._seen = 0
        self._ready = False
        self._last_servo: int | None = None
        self._cycle_servo: int | None = None
        self._cycle_t_s: float | None = None
        self._fresh_t_s: float | None = None
        self._oldest: int | None = None
        self._missing: tuple[str, ...] = ()
        self._dirty = False
        self._bus_error: str | None = None
        # integrators, raw counts: right wheel, left wheel, yaw, fore/aft (offsets' order)
        self._fa_counts = 0
        self._yaw_counts = 0
        self._wheel_counts: tuple[int, int] | None = None
        self._bd_counts: tuple[Any, int, int] | None = None
        self._step_ref: dict[int, tuple[int, int, int]] = {}  # id -> (a, b, servo)
        self._reset: _Reset | None = None
        self.reset_raw_counts: tuple[int, int, int, int] | None = None
        self._base_restarted = False
        self._base_restarted_clock = False
        self._servo_unwrapped: float | None = None
        self._offset_base: float | None = None
        self._offset_t_s = 0.0
        self._ints: tuple[int, int, int, int] | None = None
        self._ints_changed_t: float | None = None
        self._motion_since: float | None = None
        self._cmd_moving = False
        self._faults: list[SensorFault] = []
        self._faults_t: tuple[SensorFault, ...] = ()
        self._cu_faults_of: Any = None
        self._cu_faults: tuple[str, ...] = ()
        self._state = RMPState(stale_after_s=self.stale_after_s)

    # --- inputs ---------------------------------------------------------------------------

    def feed(self, can_id: int, data: bytes, t_s: float) -> RMPState | None:
        """Fold one standard-ID frame received at ``t_s``; the new state if it completed a
        cycle, else None."""
        return self.build() if self.accept(can_id, data, t_s) else None

    def accept(self, can_id: int, data: bytes | bytearray, t_s: float) -> bool:
        """Fold one frame without building the state; True if it completed a cycle. The
        driver's hot path off our link (it builds the state once per poll, :meth:`build`);
        one frame of :meth:`accept_frames`."""
        return self.accept_frames(((can_id, data),), t_s) > 0

    def accept_frames(self, frames: Sequence[Any], t_s: float,
                      other: Callable[[Any, float], object] | None = None) -> int:
        """Fold ``(can_id, payload)`` pairs all received at ``t_s``, in order; an item that is
        not a pair (a ``can.Message`` on the link) goes to ``other(item, t_s)``. Returns how
        many cycles they completed. The driver's hot path on a link: one call per poll, and
        an unchanged payload (the cached message: the codec is pure) costs a few dict reads."""
        routes = _ROUTES
        raw = self._raw
        latest = self._latest
        msg_t = self._msg_t
        decoders = _DECODERS
        profile = self.profile
        completed = 0
        for item in frames:
            if type(item) is not tuple:
                if other is None:
                    raise TypeError(f"not a (can_id, payload) pair: {item!r}")
                other(item, t_s)
                continue
            can_id, data = item
            route = routes.get(can_id)
            if route is None:
                if can_id == ids.SHUTDOWN:
                    self.counters.shutdown_frames += 1  # UI box on, motor power off (ACFR-DRV)
                elif can_id not in IGNORED_IDS:
                    self.counters.unknown_frames += 1
                    self._dirty = True
                continue
            bit, check, handler = route
            if raw.get(can_id) == data:
                m = latest[can_id]
            else:
                try:  # 8 bytes: the generated decoder at once; else the codec's own checks
                    m = (decoders[can_id](data, profile, True)
                         if type(data) is bytes and len(data) == 8
                         else _decode(can_id, data, profile))
                except CodecError as exc:
                    self.counters.bad_frames += 1
                    self._dirty = True
                    if bit:
                        self._fault(SensorFaultKind.UNDECODABLE,
                                    f"{message_label(can_id)}: {exc}", t_s)
                    continue
                raw[can_id] = data if type(data) is bytes else bytes(data)
                latest[can_id] = m
                if check is not None:
                    check(self, m, t_s)
            if bit:
                self._seen |= bit
                msg_t[can_id] = t_s
                if handler is not None:
                    handler(self, m)
            elif can_id == _COMMAND_ECHO and self._on_cycle_end(t_s):
                completed += 1
        return completed

    def note_error_frame(self, description: str) -> None:
        """Count a bus error frame (described by the driver)."""
        self.counters.error_frames += 1
        self._bus_error = description
        self._dirty = True

    def note_duplicate(self) -> None:
        """Count a frame that duplicates one already read (the redundant bus, USB channel B)."""
        self.counters.duplicates += 1

    def note_command(self, linear_mps: float, yaw_rate_radps: float) -> None:
        """The motion command just sent (for the stall rule)."""
        lim = self.limits
        self._cmd_moving = (abs(linear_mps) >= lim.stall_linear_mps
                            or abs(yaw_rate_radps) >= lim.stall_yaw_radps)

    def begin_reset(self, mask: int, now_s: float, *, software_fallback: bool = True,
                    settle_s: float = RESET_SETTLE_S) -> None:
        """An integrator reset (mask bits 0x01 right, 0x02 left, 0x04 yaw, 0x08 fore/aft)
        was just sent. With the fallback (docs/protocol.md pitfall 7): for ``settle_s`` the
        pose is held and integrator jumps are expected; then the first complete cycle that is
        also ``settle_s`` later on the robot's servo-frame clock (a backlog in the transport
        holds frames made before the RMP saw the command) decides: every masked integrator
        within 1e-3 (m or rad) of zero, plus what the wheels travelled since the command (the
        robot may move meanwhile: a balancing base sways, a control loop drives at once),
        means the reset worked; else the current values become software offsets
        (:attr:`integrator_reset_result` ``hardware``/``software``)."""
        touches_pose = bool(mask & (RESET_YAW | RESET_FORE_AFT))
        if touches_pose:
            self.odometry.reset()
        self._step_ref.clear()
        if software_fallback:
            self._reset = _Reset(mask, now_s + settle_s, touches_pose,
                                 settle_frames=int(round(settle_s / self.profile.servo_frame_s)))
            self.integrator_reset_result = None
        else:
            self.offsets.resolve(mask, (0, 0, 0, 0), (1.0, 1.0, 1.0, 1.0))
            self.integrator_reset_result = "sent"
        self._dirty = True

    @property
    def integrator_reset_pending(self) -> bool:
        return self._reset is not None

    def clear_faults(self) -> None:
        """Forget the sticky sensor faults (the operator re-armed); the stall rule starts
        its window again."""
        self._faults.clear()
        self._faults_t = ()
        self._motion_since = None
        self._ints_changed_t = None
        self._dirty = True

    # --- per-message handling -------------------------------------------------------------

    def _fault(self, kind: SensorFaultKind, detail: str, t_s: float) -> None:
        if not any(f.kind is kind and f.detail == detail for f in self._faults):
            self._faults.append(SensorFault(kind, detail, t_s))
            self._faults_t = tuple(self._faults)
        self._dirty = True

    def _check_attitude(self, m: Any, t_s: float) -> None:
        lim = self.limits.max_pitch_rad
        if not abs(m.pitch_rad) <= lim:
            self._fault(SensorFaultKind.IMPLAUSIBLE,
                        f"pitch {m.pitch_rad:.2f} rad beyond +-{lim:g} rad (the base has "
                        "fallen, or the sensor is wrong)", t_s)

    def _check_wheel_speeds(self, m: Any, t_s: float) -> None:
        lim = self.limits.max_wheel_speed_mps
        if -lim <= m.left_wheel_mps <= lim and -lim <= m.right_wheel_mps <= lim:
            return                                  # the usual case (NaN fails both tests)
        for side, v in (("left", m.left_wheel_mps), ("right", m.right_wheel_mps)):
            if not abs(v) <= lim:
                self._fault(SensorFaultKind.IMPLAUSIBLE,
                            f"{side} wheel speed {v:.2f} m/s beyond +-{lim:g} m/s", t_s)

    def _check_steps(self, can_id: int, a_counts: int, b_counts: int, factors: tuple[int, int],
                     names: tuple[str, str], t_s: float) -> None:
        servo = self._last_servo
        prev = self._step_ref.get(can_id)
        self._step_ref[can_id] = (a_counts, b_counts, servo if servo is not None else -1)
        if prev is None or self._reset is not None or self._base_restarted:
            return
        frames = 1
        if servo is not None and prev[2] >= 0:
            frames = max(1, (servo - prev[2]) & 0xFFFF)
        base = self._max_step_counts * frames + self._slack_counts
        # the usual case, without the loop: both steps (counter_delta32) within the limit
        da = ((a_counts - prev[0] + _I31) & 0xFFFFFFFF) - _I31
        db = ((b_counts - prev[1] + _I31) & 0xFFFFFFFF) - _I31
        if -factors[0] * base <= da <= factors[0] * base \
                and -factors[1] * base <= db <= factors[1] * base:
            return
        for value, old, factor, name in ((a_counts, prev[0], factors[0], names[0]),
                                         (b_counts, prev[1], factors[1], names[1])):
            allowed = factor * (self._max_step_counts * frames + self._slack_counts)
            step = counter_delta32(value, old)
            if abs(step) > allowed:
                unit_k = self._k_disp if name != "yaw" else self._k_yaw
                unit = "m" if name != "yaw" else "rad"
                self._fault(SensorFaultKind.IMPLAUSIBLE,
                            f"{name} integrator jumped {step / unit_k:.2f} {unit} in "
                            f"{frames} frame(s) (at most {allowed / unit_k:.3f} {unit})", t_s)

    def _check_wheel_displacement(self, m: Any, t_s: float) -> None:
        kd = self._k_disp
        left, right = _round(m.left_wheel_m * kd), _round(m.right_wheel_m * kd)
        self._wheel_counts = (right, left)
        self._check_steps(ids.WHEEL_DISPLACEMENT, left, right, (1, 1),
                          ("left wheel", "right wheel"), t_s)

    def _check_body_displacement(self, m: Any, t_s: float) -> None:
        fa, yaw = _round(m.fore_aft_m * self._k_disp), _round(m.yaw_rad * self._k_yaw)
        self._bd_counts = (m, fa, yaw)          # _on_body_displacement needs them too
        # fore/aft is the mean of the wheels; yaw counts (right - left) wheel counts
        self._check_steps(ids.BODY_DISPLACEMENT, fa, yaw, (1, 2), ("fore/aft", "yaw"), t_s)

    def _check_power(self, m: Any, t_s: float) -> None:
        lim = self.limits
        (blo, bhi), (ulo, uhi) = lim.base_battery_v, lim.ui_battery_v
        if blo <= m.base_battery_v <= bhi and ulo <= m.ui_battery_v <= uhi:
            return
        for name, v, (lo, hi) in (("powerbase battery", m.base_battery_v, lim.base_battery_v),
                                  ("UI battery", m.ui_battery_v, lim.ui_battery_v)):
            if not lo <= v <= hi:
                self._fault(SensorFaultKind.IMPLAUSIBLE,
                            f"{name} {v:.1f} V outside {lo:g}-{hi:g} V", t_s)

    def _on_wheel_speeds(self, m: Any) -> None:
        frames = m.servo_frames
        last = self._last_servo
        if last is not None:
            gap = (frames - last) & 0xFFFF
            if gap == 0:
                self.counters.duplicates += 1
            elif gap >= 0x8000:  # counter went backwards: base restarted or reordering
                self.counters.counter_restarts += 1
                if 0x10000 - gap > RESTART_MIN_BACKSTEP:
                    # its integrators restarted at zero too: the next reading is a new
                    # reference, not a drive back to where the base was switched on
                    self._base_restarted = True
                    self._base_restarted_clock = True
                    self._step_ref.clear()
            elif gap > 1:
                self.counters.dropped_cycles += gap - 1
        reset = self._reset
        if reset is not None:
            step = gap if last is not None and 0 < gap < 0x8000 else 1
            reset.frames += step
            dt = self.profile.servo_frame_s * step
            vl, vr = abs(m.left_wheel_mps) * dt, abs(m.right_wheel_mps) * dt
            tr = reset.travel
            reset.travel = (tr[0] + vr, tr[1] + vl, tr[2] + (vl + vr) / self.profile.track_m,
                            tr[3] + max(vl, vr))
        self._last_servo = frames

    def _on_body_displacement(self, m: Any) -> None:
        seen = self._bd_counts
        if seen is not None and seen[0] is m:
            fa, yaw = seen[1], seen[2]
        else:
            fa = _round(m.fore_aft_m * self._k_disp)
            yaw = _round(m.yaw_rad * self._k_yaw)
        self._fa_counts = fa
        self._yaw_counts = yaw
        if (self._reset is not None and self._reset.holds_pose) or self._base_restarted:
            self._base_restarted = False
            self.odometry.rereference(fa, yaw)
        else:
            self.odometry.update(fa, yaw)

    def _on_cycle_end(self, t_s: float) -> bool:
        if not self._ready:
            if self._seen & _ALL_REQUIRED != _ALL_REQUIRED:
                return False
            self._ready = True
            self._seen = _ALL_REQUIRED
        if self._last_servo == self._cycle_servo:
            return False  # no new servo frame since the last cycle: duplicate or incomplete
        self._cycle_servo = self._last_servo
        n = self.counters
        n.cycles += 1
        seen = self._seen
        self._seen = 0
        if seen != _ALL_REQUIRED:
            n.incomplete_cycles += 1
            self._missing = tuple(message_label(c) for c in REQUIRED_IDS if not seen & _BIT[c])
        elif self._missing:
            self._missing = ()
        msg_t = self._msg_t
        oldest = _oldest_of(msg_t)
        data_t = self._data_time(t_s)
        if data_t < msg_t[oldest]:
            self._oldest = None   # the whole cycle is behind the robot's clock
            self._fresh_t_s = data_t
        else:
            self._oldest = oldest
            self._fresh_t_s = msg_t[oldest]
        self._cycle_t_s = t_s
        self._judge_stall(t_s)
        self._dirty = True
        reset = self._reset
        if reset is not None and t_s >= reset.deadline_s and reset.frames >= reset.settle_frames:
            self._resolve_reset()
        return True

    def _data_time(self, t_s: float) -> float:
        """When the robot produced the cycle just closed, on the caller's clock.

        Receive time alone cannot see a backlog: after this host was descheduled, the frames
        queued in the adapter or the pty arrive together and all look new. The servo-frame
        counter is the robot's own clock (10 ms a frame): ``offset = receive time - robot
        time`` is the transport delay plus a constant; its running minimum (allowed to creep
        up by ``_BASE_CREEP`` per second, which tracks crystal drift between the two clocks
        but not a backlog) is the baseline, and ``robot time + baseline`` the data time. A
        restarted base (counter backwards) starts a new baseline."""
        servo = self._last_servo
        assert servo is not None
        prev = self._servo_unwrapped
        if prev is None or self._base_restarted_clock:
            self._servo_unwrapped = float(servo)
            self._base_restarted_clock = False
            self._offset_base = None
        else:
            gap = (servo - (int(prev) & 0xFFFF)) & 0xFFFF
            self._servo_unwrapped = prev + (gap if gap < 0x8000 else 0)
        robot_t = self._servo_unwrapped * self.profile.servo_frame_s
        offset = t_s - robot_t
        base = self._offset_base
        if base is None:
            base = offset
        else:
            base = min(base + _BASE_CREEP * max(0.0, t_s - self._offset_t_s), offset)
        self._offset_base = base
        self._offset_t_s = t_s
        return robot_t + base

    def _judge_stall(self, t_s: float) -> None:
        wc = self._wheel_counts
        ints = (wc[0], wc[1], self._yaw_counts, self._fa_counts) if wc is not None else None
        if ints != self._ints or self._ints_changed_t is None:
            self._ints = ints
            self._ints_changed_t = t_s
        lim = self.limits
        ws = self._latest.get(ids.WHEEL_SPEEDS)
        moving = self._cmd_moving or (ws is not None and (
            abs(ws.left_wheel_mps) >= lim.stall_linear_mps
            or abs(ws.right_wheel_mps) >= lim.stall_linear_mps))
        if not moving:
            self._motion_since = None
            return
        if self._motion_since is None:
            self._motion_since = t_s
        since = max(self._motion_since, self._ints_changed_t)
        if t_s - since >= lim.stall_window_s and self._reset is None:
            self._fault(SensorFaultKind.STALLED,
                        f"wheel and body integrators unchanged for {t_s - since:.2f} s while "
                        "moving (commanded or reported wheel speed): a dead encoder or a "
                        "stuck firmware task", t_s)

    def _resolve_reset(self) -> None:
        reset = self._reset
        assert reset is not None
        wd = self._latest.get(ids.WHEEL_DISPLACEMENT)
        kd = self._k_disp
        left, right = ((round(wd.left_wheel_m * kd), round(wd.right_wheel_m * kd))
                       if wd is not None else (0, 0))
        raw = (right, left, self._yaw_counts, self._fa_counts)
        tol = tuple(RESET_TOLERANCE + RESET_TRAVEL_MARGIN * d for d in reset.travel)
        ok = self.offsets.resolve(reset.mask, raw,
                                  (1 / kd, 1 / kd, 1 / self._k_yaw, 1 / kd), tol)
        self.integrator_reset_result = "hardware" if ok else "software"
        self.reset_raw_counts = raw
        self._reset = None
        self._dirty = True

    # --- output ---------------------------------------------------------------------------

    @property
    def state(self) -> RMPState:
        """The latest built state (what the last :meth:`build` returned)."""
        return self._state

    @property
    def dirty(self) -> bool:
        """Whether something changed since the last :meth:`build`."""
        return self._dirty

    def build(self) -> RMPState:
        """Build (and keep) the state from everything folded so far."""
        self._state = s = self._build()
        self._dirty = False
        return s

    def _build(self) -> RMPState:
        n = self.counters
        d = _STATE_TEMPLATE.copy()  # every field at its default (see RMPState._from_fields)
        d["cycles"] = n.cycles
        d["dropped_cycles"] = n.dropped_cycles
        d["incomplete_cycles"] = n.incomplete_cycles
        d["bad_frames"] = n.bad_frames
        d["unknown_frames"] = n.unknown_frames
        d["error_frames"] = n.error_frames
        d["duplicates"] = n.duplicates
        d["bus_error"] = self._bus_error
        d["stale_after_s"] = self.stale_after_s
        d["sensor_faults"] = self._faults_t
        if self._cycle_t_s is None:
            return RMPState._from_fields(d)
        latest = self._latest
        att = latest[ids.ATTITUDE]
        ws = latest[ids.WHEEL_SPEEDS]
        wd = latest[ids.WHEEL_DISPLACEMENT]
        tq = latest[ids.MOTOR_TORQUE]
        pw = latest[ids.POWER]
        cu = latest[ids.CU_STATUS]
        hdr = latest.get(ids.HEADER)
        echo = latest.get(ids.COMMAND_ECHO)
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
        if cu is not self._cu_faults_of:
            self._cu_faults_of = cu
            self._cu_faults = tuple(cu.faults)
        lw, rw = ws.left_wheel_mps, ws.right_wheel_mps
        oldest = self._oldest
        sw1, sw2 = cu.status_word_1, cu.status_word_2
        d["t_s"] = self._fresh_t_s
        d["cycle_t_s"] = self._cycle_t_s
        d["servo_frames"] = ws.servo_frames
        d["build_id"] = hdr.build_id if hdr is not None else None
        d["pitch_rad"] = att.pitch_rad
        d["pitch_rate_radps"] = att.pitch_rate_radps
        d["roll_rad"] = att.roll_rad
        d["roll_rate_radps"] = att.roll_rate_radps
        d["left_wheel_mps"] = lw
        d["right_wheel_mps"] = rw
        d["linear_mps"] = 0.5 * (lw + rw)
        d["yaw_rate_radps"] = ws.yaw_rate_radps
        d["x_m"] = odo.x_m
        d["y_m"] = odo.y_m
        d["theta_rad"] = odo.theta_rad
        d["fore_aft_m"] = fa_m
        d["yaw_rad"] = yaw_rad
        d["left_wheel_m"] = left_m
        d["right_wheel_m"] = right_m
        d["left_torque_nm"] = tq.left_torque_nm
        d["right_torque_nm"] = tq.right_torque_nm
        d["mode"] = pw.mode
        d["gain_schedule"] = pw.gain_schedule
        d["ui_battery_v"] = pw.ui_battery_v
        d["base_battery_v"] = pw.base_battery_v
        d["motors_enabled"] = bool(sw1 & MOTORS_ENABLED_BIT)
        d["estop_open"] = bool(sw2 & ESTOP_OPEN_BITS)
        d["status_word_1"] = sw1
        d["status_word_2"] = sw2
        d["faults"] = self._cu_faults
        d["missing"] = self._missing
        d["stale_message"] = _LABELS[oldest] if oldest is not None else None
        d["echo_velocity_counts"] = echo.velocity_counts if echo is not None else 0
        d["echo_turn_counts"] = echo.turn_counts if echo is not None else 0
        return RMPState._from_fields(d)

    def silence_detail(self) -> str:
        """Which required messages were never received (for 'no cycle completed' errors)."""
        never = [message_label(c) for c in REQUIRED_IDS if c not in self._msg_t]
        return "never received: " + ", ".join(never) if never else "all required messages seen"


_decode = codec.decode
_DECODERS = codec.DECODERS
_COMMAND_ECHO = ids.COMMAND_ECHO
#: every RMPState field at its default: _build fills a copy (a copy of a dict is ready-sized;
#: a 45-key literal costs ~4x as many instructions)
_STATE_TEMPLATE: dict[str, Any] = {f.name: f.default for f in dataclass_fields(RMPState)}
_I31 = 1 << 31
#: round() of a float (decoded integrator values are floats) without round()'s method lookup
_round = float.__round__

_Check = Callable[[StatusAssembler, Any, float], None]
_Handler = Callable[[StatusAssembler, Any], None]
_CHECKS: dict[int, _Check] = {
    ids.ATTITUDE: StatusAssembler._check_attitude,
    ids.WHEEL_SPEEDS: StatusAssembler._check_wheel_speeds,
    ids.WHEEL_DISPLACEMENT: StatusAssembler._check_wheel_displacement,
    ids.BODY_DISPLACEMENT: StatusAssembler._check_body_displacement,
    ids.POWER: StatusAssembler._check_power,
}
_HANDLERS: dict[int, _Handler] = {
    ids.WHEEL_SPEEDS: StatusAssembler._on_wheel_speeds,
    ids.BODY_DISPLACEMENT: StatusAssembler._on_body_displacement,
}
#: per state id, what accept does with it in one lookup: (required bit or 0, plausibility
#: check on a new payload or None, handler of every frame of a required id or None)
_ROUTES: dict[int, tuple[int, _Check | None, _Handler | None]] = {
    cid: (_BIT.get(cid, 0), _CHECKS.get(cid), _HANDLERS.get(cid)) for cid in STATE_IDS}

__all__ = ["IGNORED_IDS", "Plausibility", "REQUIRED_IDS", "RMPState", "STATE_IDS", "SensorFault",
           "SensorFaultKind", "StatusAssembler", "StatusCounters", "message_label"]
