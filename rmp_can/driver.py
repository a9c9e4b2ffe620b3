"""``RMPDriver``: one poll-based connection to one RMP over any python-can bus.

One tick, one thread: the caller calls :meth:`RMPDriver.poll` (drains what the bus holds,
never blocks), reads the returned :class:`RMPState`, and sends a command. Time comes from an
injected :class:`rmp_can.clock.Clock`, so the same code runs in real time and in lockstep.

The driver keeps the I/O: draining the buses (python-can's public ``recv(timeout=0)``; a
bus that hands over its frames in batches, :class:`FrameBatchBus`, in one call), sending
commands, and the command builders. Folding frames into a state — the cycle rule, per-message
freshness, odometry, the integrator-reset fallback, plausibility and stall detection — is
the pure :class:`rmp_can.status.StatusAssembler`; every frame is stamped with the clock
time of the poll that received it.

Redundant buses: given ``[bus_a, bus_b]``, the driver reads the first (reading one is enough;
the second is drained and its frames counted as duplicates, its error frames still count)
and writes every command to all of them, as hosts of the RMP do.

Nothing here refuses a command because the state is stale or faulty: that decision belongs
to the caller's safety layer; :meth:`stop` must always work.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import asdict, replace
from typing import Any, Protocol, runtime_checkable

import can

from rmp_can import codec, ids
from rmp_can.clock import Clock, MonotonicClock
from rmp_can.errors import CommandRangeError, ConfigurationError, TransportError
from rmp_can.limits import MotionLimits
from rmp_can.messages import CONFIG_IDS, GAIN_VALUES, MODE_VALUES, RESET_ALL, Command
from rmp_can.odometry import IntegratorOffsets, Odometry
from rmp_can.status import (
    RESET_SETTLE_S,
    RESET_TOLERANCE,
    RESTART_MIN_BACKSTEP,
    STATE_IDS,
    Plausibility,
    RMPState,
    StatusAssembler,
)
from rmp_can.units import ModelProfile, get_profile

log = logging.getLogger(__name__)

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
__all__ = ["DEFAULT_MAX_FRAMES_PER_POLL", "FrameBatchBus", "RESET_SETTLE_S",
           "RESET_TOLERANCE", "RESTART_MIN_BACKSTEP", "RMPDriver", "RMPState",
           "describe_error_frame"]


def describe_error_frame(msg: can.Message) -> str:
    """A short text for a python-can error frame (SocketCAN error classes when they apply)."""
    cls = msg.arbitration_id & 0x1FFFFFFF
    parts = [name for bit, name in _ERROR_CLASSES if cls & bit]
    if cls & 0x004 and len(msg.data) > 1:
        parts += [name for bit, name in _CONTROLLER_DETAILS if msg.data[1] & bit]
    what = ", ".join(parts) if parts else f"error frame 0x{cls:X}"
    return f"{what} on {msg.channel}" if msg.channel is not None else what


@runtime_checkable
class FrameBatchBus(Protocol):
    """A bus that also moves standard 11-bit data frames in batches, without a
    ``can.Message`` per frame: :class:`rmp_can.link.LinkBus`, the in-process lockstep link
    (a poll of it is one call, not one ``recv`` per frame). The driver uses these two methods
    on any bus that has them, and python-can's ``recv``/``send`` on every other."""

    def drain_frames(self, max_frames: int | None = None
                     ) -> Sequence[tuple[int, bytes] | can.Message]:
        """Everything waiting (at most ``max_frames``), filtered, without blocking: batch
        frames as ``(can_id, payload)`` pairs, anything sent as a message as itself."""
        ...

    def send_frames(self, frames: Sequence[tuple[int, bytes]], timestamp_s: float) -> None:
        """Send ``(can_id, payload)`` standard data frames stamped ``timestamp_s``."""
        ...


class RMPDriver:
    """A poll-based session with one RMP (see the module docstring).

    :param bus: an open ``can.BusABC``, or ``[bus_a, bus_b]`` for the two redundant buses.
    :param profile: model profile name or object (``rmp200`` default; ``rmp400``, ``rmp100``,
        ``rmp50``) used for every scale factor.
    :param clock: time source (``MonotonicClock()`` default; ``FakeClock`` in tests).
    :param stale_after_s: a required status message older than this makes the state stale
        (default 0.1 s = 10 cycles).
    :param limits: the session's motion limits (:class:`~rmp_can.limits.MotionLimits`);
        commands are clamped to them and to the protocol's ranges.
    :param plausibility: sensor plausibility limits (default: the model's).
    :param owns_bus: shut the buses down on :meth:`close`.
    :param max_frames_per_poll: bound on frames drained per bus per :meth:`poll`.
    """

    def __init__(self, bus: can.BusABC | Sequence[can.BusABC], *,
                 profile: str | ModelProfile = "rmp200", clock: Clock | None = None,
                 stale_after_s: float = 0.1, limits: MotionLimits | None = None,
                 plausibility: Plausibility | None = None, owns_bus: bool = False,
                 max_frames_per_poll: int = DEFAULT_MAX_FRAMES_PER_POLL) -> None:
        buses: list[Any] = list(bus) if isinstance(bus, (list, tuple)) else [bus]  # checked below
        if not buses or not all(isinstance(b, can.BusABC) for b in buses):
            raise ConfigurationError("RMPDriver needs a can.BusABC or a list of them")
        if not (math.isfinite(stale_after_s) and stale_after_s > 0):
            raise ConfigurationError(f"stale_after_s must be > 0, got {stale_after_s!r}")
        if max_frames_per_poll < 1:
            raise ConfigurationError("max_frames_per_poll must be >= 1")
        self.buses: list[can.BusABC] = buses
        #: per bus, itself if it moves frames in batches (FrameBatchBus), else None
        self._batch_buses: list[FrameBatchBus | None] = [
            b if isinstance(b, FrameBatchBus) else None for b in buses]
        self.profile = get_profile(profile)
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.stale_after_s = float(stale_after_s)
        self.limits = limits if limits is not None else MotionLimits()
        self.owns_bus = owns_bus
        self.max_frames_per_poll = int(max_frames_per_poll)
        p = self.profile
        # what the wire may carry: the session's limits within the model's full scale
        self._wire_limits = replace(
            self.limits, max_linear_mps=min(self.limits.max_linear_mps, p.max_linear_mps),
            max_yaw_rate_radps=min(self.limits.max_yaw_rate_radps, p.max_yaw_rate_radps))
        self.status = StatusAssembler(p, stale_after_s=self.stale_after_s,
                                      plausibility=plausibility)
        self.last_command: Command | None = None
        self._frames = 0
        self._commands_sent = 0
        self._reset_mask = 0
        self._closed = False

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
        return self.status.state

    @property
    def odometry(self) -> Odometry:
        return self.status.odometry

    @property
    def offsets(self) -> IntegratorOffsets:
        return self.status.offsets

    def is_stale(self) -> bool:
        """Whether the latest state is stale at the driver clock's current time."""
        return self.status.state.is_stale(self.clock.now())

    @property
    def counters(self) -> dict[str, int]:
        """All counters, including ones not in the state (frames, commands_sent, ...)."""
        d = asdict(self.status.counters)
        d.update(frames=self._frames, commands_sent=self._commands_sent)
        return d

    def clear_faults(self) -> None:
        """Forget the sticky sensor faults (after the operator re-armed)."""
        self.status.clear_faults()

    def poll(self) -> RMPState:
        """Drain the frames the buses hold (without blocking; at most ``max_frames_per_poll``
        per bus) into the state and return it. Raises :class:`TransportError` if a bus fails
        (frames already read are kept)."""
        if self._closed:
            raise TransportError("the RMP driver is closed")
        failure: BaseException | None = None
        try:
            self._drain_primary(self.buses[0], self._batch_buses[0])
            for bus in self.buses[1:]:
                self._drain_secondary(bus)
        except can.CanError as exc:
            failure = exc
        status = self.status
        if status.dirty:
            pending = status.integrator_reset_pending
            status.build()
            if pending and status.integrator_reset_result == "software":
                log.warning("integrator reset (mask 0x%X) did not take effect in the RMP; using "
                            "software offsets %s", self._reset_mask, status.reset_raw_counts)
        if failure is not None:
            raise TransportError(f"receiving from the RMP failed: {failure}") from failure
        return status.state

    def _drain_primary(self, bus: can.BusABC, batch_bus: FrameBatchBus | None) -> None:
        # The hot path (~10 frames per 10 ms cycle): keep per-frame work to a few attribute
        # reads beyond the assembler; no logging here.
        status = self.status
        t = self.clock.now()
        limit = self.max_frames_per_poll
        restarts = status.counters.counter_restarts
        if batch_bus is not None:
            # the pairs fold in one call; a message (sent with send()) goes to _take
            frames = batch_bus.drain_frames(limit)
            status.accept_frames(frames, t, self._take)
            count = len(frames)
        else:
            take = self._take
            count = 0
            while count < limit:
                # python-can's recv(0) returns None at a frame its software filters refuse
                # even when more wait: those wait for the next poll
                msg = bus.recv(timeout=0)
                if msg is None:
                    break
                count += 1
                take(msg, t)
        self._frames += count
        if status.counters.counter_restarts != restarts:
            log.warning("the RMP's servo-frame counter went backwards: if the base restarted, "
                        "odometry continues from the new integrators")

    def _take(self, msg: can.Message, t: float) -> None:
        """One received (and filter-passed) message into the assembler."""
        status = self.status
        if msg.is_error_frame:
            status.note_error_frame(describe_error_frame(msg))
            return
        if msg.is_extended_id:
            status.counters.unknown_frames += 1
            return
        cid = msg.arbitration_id
        if msg.channel == "B" and cid in STATE_IDS:  # rmp_usb with keep_channel_b=True
            status.note_duplicate()
            return
        status.accept(cid, msg.data, t)

    def _drain_secondary(self, bus: can.BusABC) -> None:
        status = self.status
        for _ in range(self.max_frames_per_poll):
            msg = bus.recv(timeout=0)
            if msg is None:
                break
            if msg.is_error_frame:
                status.note_error_frame(describe_error_frame(msg))
            else:
                status.note_duplicate()

    def wait_for_cycle(self, timeout_s: float) -> RMPState:
        """Poll (sleeping ~1 ms on the clock between polls) until a new complete status cycle
        arrives; raises :class:`TransportError` after ``timeout_s`` seconds without one."""
        clock = self.clock
        deadline = clock.now() + timeout_s
        n = self.status.counters
        start_cycles = n.cycles
        start_frames = self._frames
        start_shutdown = n.shutdown_frames
        while True:
            state = self.poll()
            if n.cycles > start_cycles:
                return state
            now = clock.now()
            if now >= deadline:
                raise TransportError(self._silence_reason(
                    timeout_s, self._frames - start_frames,
                    n.shutdown_frames - start_shutdown))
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
        n = self.status.counters
        return (f"{msg}: {frames} frames received but no cycle completed "
                f"({self.status.silence_detail()}; bad {n.bad_frames}, unknown "
                f"{n.unknown_frames}, error frames {n.error_frames}; last bus error: "
                f"{self.status.state.bus_error}); check the --model and the bus")

    # --- integrator reset -----------------------------------------------------------------

    @property
    def integrator_reset_pending(self) -> bool:
        """True between :meth:`reset_integrators` and its software-fallback decision."""
        return self.status.integrator_reset_pending

    @property
    def integrator_reset_result(self) -> str | None:
        """``hardware``/``software`` once decided, ``sent`` without the fallback."""
        return self.status.integrator_reset_result

    # --- sending --------------------------------------------------------------------------

    def _send(self, can_id: int, data: bytes) -> None:
        if self._closed:
            raise TransportError("the RMP driver is closed")
        msg: can.Message | None = None
        failures: list[tuple[can.BusABC, can.CanError]] = []
        # every bus, even after one fails: stop() must reach the RMP
        for bus, batch_bus in zip(self.buses, self._batch_buses, strict=True):
            try:
                if batch_bus is not None:  # the frame itself, no can.Message
                    batch_bus.send_frames(((can_id, data),), self.clock.now())
                    continue
                if msg is None:
                    msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
                bus.send(msg)
            except can.CanError as exc:
                failures.append((bus, exc))
        self._commands_sent += 1
        if failures:
            where = "; ".join(f"{getattr(b, 'channel_info', b)}: {e}" for b, e in failures)
            raise TransportError(f"sending 0x{can_id:03X} to the RMP failed on {where}") \
                from failures[0][1]

    def send_command(self, cmd: Command) -> Command:
        """Send a prebuilt 0x413 (range-checked by the codec) to every bus."""
        _, data = codec.encode_frame(cmd, self.profile)
        self._send(ids.COMMAND, data)
        self.last_command = cmd
        p = self.profile
        self.status.note_command(cmd.velocity_counts / p.velocity_cmd_counts_per_mps,
                                 cmd.turn_counts / p.turn_cmd_counts_per_radps)
        return cmd

    @property
    def commanded(self) -> tuple[float, float]:
        """The last motion command on the wire in SI (m/s, rad/s, CCW-positive): what the
        counts sent mean, after clamping and rounding; (0, 0) before the first."""
        cmd = self.last_command
        if cmd is None:
            return (0.0, 0.0)
        p = self.profile
        return (cmd.velocity_counts / p.velocity_cmd_counts_per_mps,
                cmd.turn_counts / p.turn_cmd_counts_per_radps)

    @property
    def max_linear_mps(self) -> float:
        """Effective speed limit: the smaller of the driver limit and the protocol range."""
        return self._wire_limits.max_linear_mps

    @property
    def max_yaw_rate_radps(self) -> float:
        """Effective turn-rate limit: the smaller of the driver limit and the protocol range."""
        return self._wire_limits.max_yaw_rate_radps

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
        v, w = self._wire_limits.clamp(v, w)
        mv, mw = self._wire_limits.max_linear_mps, self._wire_limits.max_yaw_rate_radps
        cmd = codec.make_velocity_command(v, w, self.profile)
        # rounding to counts must not carry a clamped value past the limit on the wire
        p = self.profile
        vc, tc = cmd.velocity_counts, cmd.turn_counts
        if abs(vc) / p.velocity_cmd_counts_per_mps > mv:
            vc -= 1 if vc > 0 else -1
        if abs(tc) / p.turn_cmd_counts_per_radps > mw:
            tc -= 1 if tc > 0 else -1
        return cmd if (vc, tc) == (cmd.velocity_counts, cmd.turn_counts) else Command(vc, tc)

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
        With ``software_fallback`` (docs/protocol.md pitfall 7): for ``settle_s`` (~0.25 s)
        the pose is held (the counters may jump to zero at any frame), then a complete cycle
        ``settle_s`` later on the RMP's servo-frame clock decides: every masked integrator
        within 1e-3 (m or rad) of zero, plus what the wheels travelled since this call (the
        robot may be moving), means the reset worked; otherwise the current values become
        software offsets (see :meth:`rmp_can.status.StatusAssembler.begin_reset`). See
        :attr:`integrator_reset_pending` and :attr:`integrator_reset_result`
        (``"hardware"``/``"software"``; ``"sent"`` without the fallback)."""
        cmd = self.send_config(CONFIG_IDS["reset_integrators"], mask)
        self._reset_mask = mask
        self.status.begin_reset(mask, self.clock.now(), software_fallback=software_fallback,
                                settle_s=settle_s)
        return cmd
