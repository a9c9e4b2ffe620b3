"""The emulated RMP bound to a transport: lockstep ``step(until_s)`` or a real-time thread.

:class:`VirtualRMP` owns a :class:`~virtual_rmp.dynamics.Dynamics`, a
:class:`~virtual_rmp.firmware.Firmware`, a :class:`~virtual_rmp.faults.FaultInjector` and a
:class:`Port` (the transport seam). ``step(until_s)`` reads every pending host frame, then
integrates in 1 ms steps, emitting one status cycle every 10 ms, up to ``until_s`` — no
threads, no wall clock, bit-for-bit repeatable from the seed. :class:`RealTimeRunner` calls
``step`` from a thread against a monotonic clock.

A python-can bus is wrapped in :class:`CanPort`; the pty and socketcand endpoints
(:mod:`virtual_rmp.serve`) are other ports.
"""

from __future__ import annotations

import logging
import math
import threading
from typing import Any, Protocol, runtime_checkable

import can

from rmp_can import ids
from rmp_can.clock import Clock, MonotonicClock
from rmp_can.link import LinkBus
from rmp_can.units import ModelProfile, get_profile
from virtual_rmp.dynamics import Dynamics, GroundTruth
from virtual_rmp.faults import (
    BURST_KINDS,
    STATE_BURSTS,
    FaultConfig,
    FaultInjector,
    Outgoing,
    burst,
)
from virtual_rmp.firmware import Firmware
from virtual_rmp.params import Realism, RMPParams, params_for

log = logging.getLogger(__name__)

STEP_S = 0.001            # internal integration step (1 kHz)
CYCLE_STEPS = 10          # one status cycle every 10 ms
#: CAN error class "bus off" (linux/can/error.h CAN_ERR_BUSOFF) for the error frames we send.
CAN_ERR_BUSOFF = 0x00000040


@runtime_checkable
class Port(Protocol):
    """The transport seam: non-blocking frame I/O in CAN terms. A port whose frames always
    carry 8 data bytes (the RMP's USB) says so with ``fixed_length = True`` (optional)."""

    #: whether the transport carries 0x688 (CAN does; the RMP's USB does not)
    carries_ui_heartbeat: bool

    def poll(self) -> list[tuple[int, bytes]]:
        """All host frames received since the last call, ``(can_id, payload)``; never blocks."""

    def send_frame(self, can_id: int, data: bytes, t_s: float, corrupt: bool = False) -> None:
        """Send one status frame (damaged in the transport's own way if ``corrupt``)."""

    def send_error(self, t_s: float) -> None:
        """Signal a bus error (bus-off) instead of status."""

    def close(self) -> None:
        """Release the transport (idempotent)."""


class CanPort:
    """A python-can bus as a :class:`Port`. Frames are standard 11-bit, DLC 8; a corrupted
    frame has its last byte cut off, so the codec refuses it (a real CAN controller would
    drop a frame whose CRC fails; a truncated one is what reaches a host to be counted).
    On an ``rmp_can.link`` end a status cycle goes over as one batch (no ``can.Message``
    per frame; the link builds them for a receiver that asks)."""

    carries_ui_heartbeat = True

    def __init__(self, bus: can.BusABC, *, own: bool = False) -> None:
        self.bus = bus
        self._own = own            # close the bus on close()
        self._closed = False
        self._send = bus.send
        self._recv = bus.recv
        self._batch = bus.send_frames if isinstance(bus, LinkBus) else None
        self._waiting = bus.waiting if isinstance(bus, LinkBus) else None
        self.sent = 0

    def poll(self) -> list[tuple[int, bytes]]:
        host_ids = ids.HOST_IDS
        out: list[tuple[int, bytes]] = []
        waiting = self._waiting
        if waiting is not None:               # a link end: take what waits in one call
            if not waiting():                 # the usual step: no command since the last
                return out
            for item in self.bus.drain():     # type: ignore[attr-defined]
                if type(item) is tuple:
                    if item[0] in host_ids:
                        out.append((item[0], item[1]))
                elif not (item.is_error_frame or item.is_remote_frame or item.is_extended_id) \
                        and item.arbitration_id in host_ids:
                    out.append((item.arbitration_id, bytes(item.data)))
            return out
        recv = self._recv
        while True:
            msg = recv(0.0)
            if msg is None:
                return out
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                continue
            can_id = msg.arbitration_id
            if can_id in host_ids:
                out.append((can_id, bytes(msg.data)))

    def send_frame(self, can_id: int, data: bytes, t_s: float, corrupt: bool = False) -> None:
        if corrupt:
            data = data[:7]
        try:
            if self._batch is not None:
                self._batch(((can_id, data),), t_s)
            else:
                # positional: timestamp, arbitration_id, is_extended_id, is_remote_frame,
                # is_error_frame, channel, dlc, data (keywords cost ~0.5 us more per frame)
                self._send(can.Message(t_s, can_id, False, False, False, None, len(data), data))
            self.sent += 1
        except can.CanError as exc:
            log.debug("send 0x%03X failed: %s", can_id, exc)

    def send_frames(self, frames: list[tuple[int, bytes]], t_s: float) -> None:
        """A whole clean status cycle (the hot path: one call, no per-frame method)."""
        try:
            if self._batch is not None:
                self._batch(frames, t_s)
            else:
                send, message = self._send, can.Message
                for can_id, data in frames:
                    send(message(t_s, can_id, False, False, False, None, 8, data))
        except can.CanError as exc:
            log.debug("status send failed: %s", exc)
        self.sent += len(frames)

    def send_error(self, t_s: float) -> None:
        try:
            self._send(can.Message(timestamp=t_s, arbitration_id=CAN_ERR_BUSOFF,
                                   is_extended_id=True, is_error_frame=True, data=bytes(8)))
        except can.CanError as exc:
            log.debug("error frame send failed: %s", exc)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self._own:
                self.bus.shutdown()


def as_port(port_or_bus: Any) -> Port:
    """A :class:`Port` for a python-can bus or anything already shaped like a port."""
    if isinstance(port_or_bus, can.BusABC):
        return CanPort(port_or_bus)
    if isinstance(port_or_bus, Port):
        return port_or_bus
    raise TypeError(f"need a python-can bus or a virtual_rmp Port, got {port_or_bus!r}")


class VirtualRMP:
    """An emulated Segway RMP on a bus.

    ``port_or_bus``: a python-can bus (``virtual``, ``rmp_can.link``, ``socketcan`` ...) or a
    :class:`Port`. ``profile``: model name or :class:`~rmp_can.units.ModelProfile`;
    ``mode``: start mode (``disabled``/``tractor``/``balance``/``power_down``);
    ``params``: physical parameters (default: :func:`~virtual_rmp.params.params_for` the
    profile); ``faults``: a :class:`~virtual_rmp.faults.FaultConfig` you may keep and mutate;
    ``t0_s``: the emulator's start time (s). ``close_port``: close the port on :meth:`close`.
    ``realism``: how the true motion departs from the wheels' (wheel slip, heading drift;
    :class:`~virtual_rmp.params.Realism`); None (the default) = not at all.
    """

    def __init__(self, port_or_bus: Any, *, profile: str | ModelProfile = "rmp200",
                 seed: int = 0, mode: str = "balance", params: RMPParams | None = None,
                 faults: FaultConfig | None = None, t0_s: float = 0.0,
                 close_port: bool = False, realism: Realism | None = None) -> None:
        self.profile = get_profile(profile)
        self.params = params if params is not None else params_for(self.profile)
        self.port = as_port(port_or_bus)
        self._close_port = close_port
        self.seed = seed
        self.faults = faults if faults is not None else FaultConfig()
        self.injector = FaultInjector(self.faults, seed)
        if realism is not None and not isinstance(realism, Realism):
            raise TypeError(f"realism must be a virtual_rmp.Realism, got {realism!r}")
        self.realism = realism
        self.dynamics = Dynamics(self.params, self.profile, seed=seed, mode="off",
                                 dt_s=STEP_S, block_steps=CYCLE_STEPS, realism=realism)
        self.firmware = Firmware(self.dynamics, self.profile, self.params, mode=mode,
                                 ui_heartbeat=self.port.carries_ui_heartbeat)
        self.t0_s = float(t0_s)
        self._k = 0                       # 1 ms steps since t0
        self._next_cycle_k = CYCLE_STEPS
        self.cycles = 0
        self.frames_sent = 0
        self._faults_seen = -1            # FaultConfig.version last applied
        self._timed_faults = False
        self._frame_faults = False
        self._missing: frozenset[int] = frozenset()
        self._undecodable: frozenset[int] = frozenset()
        self._clean_cycles = True         # no fault touches a status cycle (_sync_faults)
        self._batch_port = hasattr(self.port, "send_frames")
        self._closed = False

    # --- time ------------------------------------------------------------------------------

    @property
    def now_s(self) -> float:
        """The emulator's time (s): ``t0_s`` plus whole 1 ms steps."""
        return self.t0_s + self._k * STEP_S

    def step(self, until_s: float) -> None:
        """Read pending host frames, then advance to ``until_s`` (s) in 1 ms steps, sending a
        status cycle every 10 ms. Never goes backwards; deterministic."""
        if self._closed:
            raise RuntimeError("VirtualRMP is closed")
        target_k = math.floor((until_s - self.t0_s) / STEP_S + 1e-6)
        self._read()
        k = self._k
        fw, dyn, f = self.firmware, self.dynamics, self.faults
        # a stretch between two cycles is at most one dynamics block (block_steps >= 10)
        advance = dyn._block if dyn.block_steps >= CYCLE_STEPS else dyn.advance
        while k < target_k:
            nk = self._next_cycle_k
            n = (nk if nk < target_k else target_k) - k
            t = self.t0_s + k * STEP_S
            if f.version != self._faults_seen or self._timed_faults:
                self._sync_faults(t)
            fw.tick(t)
            advance(n)
            fw.account(n * STEP_S)
            k += n
            self._k = k
            if k == nk:
                self._next_cycle_k = nk + CYCLE_STEPS
                self._cycle(self.t0_s + k * STEP_S)
        self._k = k
        if self.injector._delayed:
            self._send(self.injector.due(self.now_s))

    def _read(self) -> None:
        frames = self.port.poll()
        if frames:
            t = self.now_s
            handle = self.firmware.handle
            for can_id, data in frames:
                handle(can_id, data, t)

    def _sync_faults(self, t_s: float) -> None:
        """State faults (E-stop, motors off, low battery, stuck or frozen encoders, implausible
        readings, missing or undecodable IDs) take effect at once; re-judged only when the
        faults changed or while any of their time windows exist."""
        f = self.faults
        if f.version == self._faults_seen and not self._timed_faults:
            return
        self._faults_seen = f.version
        self._timed_faults = any(getattr(f, b) for b in STATE_BURSTS)
        self._frame_faults = f.frame_faults_active()
        fw = self.firmware
        fw.estop = f.active("estop", t_s)
        fw.motors_off = f.active("motors_off", t_s)
        fw.low_battery_fault = f.low_battery
        self.dynamics.stuck_wheel = f.stuck_encoder
        sens = fw.sensor_faults
        sens.frozen = f.active("frozen_encoders", t_s)
        implausible = f.active("implausible", t_s)
        sens.pitch_rad = f.report_pitch_rad if implausible else None
        sens.battery_v = f.report_battery_v if implausible else None
        sens.wheel_speed_mps = f.report_wheel_speed_mps if implausible else None
        sens.integrator_jump_m = f.integrator_jump_m if implausible else 0.0
        self._missing = frozenset(f.missing_ids) if f.active("missing", t_s) else frozenset()
        self._undecodable = frozenset(f.undecodable_ids) if f.active("undecodable", t_s) \
            else frozenset()
        self._clean_cycles = not (f.silent or f.silent_bursts or f.bus_off or f.bus_off_bursts
                                  or self._missing or self._undecodable or self._frame_faults)

    def _cycle(self, t_s: float) -> None:
        frames = self.firmware.status_frames()
        self.cycles += 1
        injector = self.injector
        if self._clean_cycles and not (injector._delayed or injector._held):  # the usual one
            self._send_cycle(frames, t_s)
            return
        f = self.faults
        if f.silent or f.silent_bursts and f.is_silent(t_s):
            return
        if f.bus_off or f.bus_off_bursts and f.is_bus_off(t_s):
            self.port.send_error(t_s)
            return
        missing, undecodable = self._missing, self._undecodable
        if missing:
            frames = [fr for fr in frames if fr[0] not in missing]
        if self._frame_faults or injector._delayed or injector._held:
            outgoing = injector.process(frames, t_s)
        elif undecodable:
            outgoing = [Outgoing(i, d, t_s) for i, d in frames]
        else:
            self._send_cycle(frames, t_s)
            return
        if undecodable:
            outgoing = [self._undecodable_form(o) if o.can_id in undecodable else o
                        for o in outgoing]
        self._send(outgoing)

    def _send_cycle(self, frames: list[tuple[int, bytes]], t_s: float) -> None:
        """A clean cycle: in one call where the port takes a batch."""
        if self._batch_port:
            self.port.send_frames(frames, t_s)  # type: ignore[attr-defined]
        else:
            send = self.port.send_frame
            for can_id, data in frames:
                send(can_id, data, t_s)
        self.frames_sent += len(frames)

    def _undecodable_form(self, o: Outgoing) -> Outgoing:
        """A frame the host's codec refuses: the transport's own damage (one byte short on
        CAN, a failing checksum on USB), except 0x406 on USB, whose packets always carry 8
        bytes: there it gets an operational mode no firmware defines."""
        if o.can_id == ids.POWER and getattr(self.port, "fixed_length", False):
            return o._replace(data=b"\xff\xff" + o.data[2:])
        return o._replace(corrupt=True)

    def _send(self, outgoing: list[Outgoing]) -> None:
        send = self.port.send_frame
        for o in outgoing:
            send(o.can_id, o.data, o.t_s, o.corrupt)
        self.frames_sent += len(outgoing)

    # --- views -----------------------------------------------------------------------------

    @property
    def ground_truth(self) -> GroundTruth:
        """True pose and motion: (x_m, y_m, theta_rad, linear_mps, yaw_rate_radps, pitch_rad)."""
        return self.dynamics.ground_truth

    @property
    def mode(self) -> str:
        """Operational mode: disabled, tractor, balance or power_down."""
        return self.firmware.mode

    def update_faults(self, changes: dict[str, Any]) -> None:
        """Change fault settings (validated; see :class:`~virtual_rmp.faults.FaultConfig`).
        ``"<kind>_for_s": d`` adds a window of ``d`` s of that fault starting now, e.g.
        ``{"estop_for_s": 1.0}``; the changes apply all or none."""
        plain: dict[str, Any] = {}
        now = self.now_s
        for key, value in changes.items():
            if key.endswith("_for_s"):
                kind = key[:-len("_for_s")]
                if kind not in BURST_KINDS:
                    raise KeyError(f"unknown fault window {key!r}; known: "
                                   + ", ".join(f"{k}_for_s" for k in BURST_KINDS))
                name = f"{kind}_bursts"
                plain[name] = list(plain.get(name, getattr(self.faults, name))) + \
                    [burst(now, value)]
            else:
                plain[key] = value
        self.faults.update(plain)

    # --- lifetime --------------------------------------------------------------------------

    def close(self) -> None:
        """Stop; closes the port only if ``close_port`` was given. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._close_port:
            self.port.close()

    def __enter__(self) -> VirtualRMP:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RealTimeRunner:
    """Drives a :class:`VirtualRMP` from a monotonic clock in a background thread.

    The emulator's time is ``node.now_s`` at :meth:`start` plus the clock time elapsed since;
    the thread calls ``step`` every ``period_s`` (default 1 ms). Use :attr:`lock` to change
    the node (e.g. its faults) from another thread. Context manager; ``stop`` is idempotent.
    """

    def __init__(self, node: VirtualRMP, clock: Clock | None = None, *,
                 period_s: float = 0.001) -> None:
        self.node = node
        self.clock = clock if clock is not None else MonotonicClock()
        self.period_s = period_s
        self.lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def start(self) -> RealTimeRunner:
        if self._thread is not None:
            return self
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="virtual-rmp", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        clock, node = self.clock, self.node
        c0, n0 = clock.now(), node.now_s
        deadline = c0
        try:
            while not self._stop.is_set():
                deadline += self.period_s
                with self.lock:
                    node.step(n0 + (clock.now() - c0))
                now = clock.now()
                if deadline < now - 0.1:       # fell far behind (suspended?): do not spin
                    deadline = now
                clock.sleep_until(deadline)
        except BaseException as exc:           # surfaced by stop()/error for the caller
            log.exception("real-time runner stopped by an error")
            self.error = exc

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the thread and wait for it (idempotent)."""
        self._stop.set()
        t = self._thread
        if t is not None:
            t.join(timeout_s)
            self._thread = None

    def __enter__(self) -> RealTimeRunner:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
