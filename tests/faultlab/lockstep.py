"""The lockstep rig: the emulator in this process on an ``rmp_can.link`` pair, the loop on
the emulator's clock (deterministic, hundreds of times faster than real time).

The clock steps the emulator in 10 ms slices and samples its ground truth (true speed,
whether its command watchdog has tripped) after each. The emulator's port records every
command the robot receives (with the robot's time and newest servo-frame counter) and,
for the sensor faults of :mod:`tests.faultlab.tamper`, rewrites the status frames it sends.
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
import time
from collections.abc import Callable
from typing import Any

from aopi_hw.control.episode import run_episode
from aopi_hw.control.loop import (
    ControlLoop,
    SourceAction,
    TerminationRules,
    TickInput,
    TickRecord,
)
from aopi_hw.control.session import LockstepClock, Session
from aopi_hw.control.sources import SyntheticTeacher
from aopi_hw.store.dataset import Dataset
from rmp_can import codec, ids
from rmp_can.errors import CodecError
from tests.faultlab.judge import (
    assess,
    first_forced_zero,
    judge_commands,
    judge_stop,
    rest_after,
    stale_latencies,
)
from tests.faultlab.records import (
    GOAL,
    ONSET_S,
    RULES,
    STALE_AFTER_S,
    STATUS_PERIOD_S,
    Outcome,
    Received,
    Result,
    WitnessDriver,
    capture_logs,
)
from tests.faultlab.runrecord import record_latch, record_run
from tests.faultlab.scenarios import LockstepSpec
from tests.faultlab.tamper import FrameTamper

log = logging.getLogger(__name__)
#: The emulator's time advances in whole 1 ms steps: it dates what it receives to the step.
EMULATOR_STEP_S = 0.001


class RobotPort:
    """The emulator's port, seen from the robot's side of the wire: records every command
    the emulator receives (the emulator's time, its newest servo-frame counter), and passes
    the status frames it sends through a :class:`~tests.faultlab.tamper.FrameTamper`, if any."""

    def __init__(self, inner: Any, tamper: FrameTamper | None = None) -> None:
        self.inner = inner
        self.tamper = tamper
        self.carries_ui_heartbeat = inner.carries_ui_heartbeat
        self.node: Any = None
        self.received: list[Received] = []

    def poll(self) -> list[tuple[int, bytes]]:
        frames: list[tuple[int, bytes]] = self.inner.poll()
        node = self.node
        for can_id, data in frames:
            if can_id != ids.COMMAND:
                continue
            try:
                cmd: Any = codec.decode(can_id, data, strict=False)
            except CodecError:
                continue
            last_cycle_s = node.t0_s + (node._next_cycle_k - 10) * 0.001
            self.received.append(Received(node.now_s, (cmd.velocity_counts, cmd.turn_counts),
                                          node.firmware.servo_frames,
                                          max(0.0, node.now_s - last_cycle_s)))
        return frames

    def send_frame(self, can_id: int, data: bytes, t_s: float, corrupt: bool = False) -> None:
        if self.tamper is not None:
            out = self.tamper.apply(can_id, data, t_s)
            if out is None:
                return
            data = out
        self.inner.send_frame(can_id, data, t_s, corrupt)

    def send_frames(self, frames: list[tuple[int, bytes]], t_s: float) -> None:
        if self.tamper is None:
            self.inner.send_frames(frames, t_s)
            return
        for can_id, data in frames:
            self.send_frame(can_id, data, t_s)

    def send_error(self, t_s: float) -> None:
        self.inner.send_error(t_s)

    def close(self) -> None:
        self.inner.close()


class SamplingClock(LockstepClock):
    """The lockstep clock, stepping the emulator in 10 ms slices and sampling its ground
    truth ``(t, v, w)`` and its command watchdog after each slice."""

    def __init__(self, node: Any) -> None:
        super().__init__(node)
        self.emulator: Any = node          # the VirtualRMP (ground truth, firmware)
        self.samples: list[tuple[float, float, float]] = []
        self.watchdog_trips = 0
        self._tripped = True           # the emulator starts tripped (nothing commanded yet)
        self.t0_run = self.t

    def sleep_until(self, deadline_s: float) -> None:
        while deadline_s > self.t + 1e-12:
            nxt = min(deadline_s, (math.floor(self.t / STATUS_PERIOD_S + 1e-9) + 1)
                      * STATUS_PERIOD_S)
            self.node.step(nxt)
            self.t = nxt
            gt = self.emulator.ground_truth
            self.samples.append((nxt, float(gt.linear_mps), float(gt.yaw_rate_radps)))
            tripped = bool(self.emulator.firmware.watchdog_tripped)
            if tripped and not self._tripped:
                self.watchdog_trips += 1
            self._tripped = tripped


def open_lockstep(seed: int, faults: Any, tamper: FrameTamper | None = None
                  ) -> tuple[Session, RobotPort, SamplingClock]:
    """``aopi_hw.control.session.open_sim``'s lockstep session with the robot-side port and the
    sampling clock in place, ready (a complete status cycle received, as ``open_robot``
    waits for one)."""
    from rmp_can.driver import RMPDriver
    from rmp_can.link import make_link_pair
    from virtual_rmp.node import CanPort, VirtualRMP

    near, far = make_link_pair("faults")
    port = RobotPort(CanPort(far), tamper)
    node = VirtualRMP(port, seed=seed, faults=faults)
    port.node = node
    clock = SamplingClock(node)
    driver = RMPDriver(near, clock=clock, stale_after_s=STALE_AFTER_S)

    def truth() -> tuple[float, float, float]:
        gt = node.ground_truth
        return (float(gt.x_m), float(gt.y_m), float(gt.theta_rad))

    s = Session(driver, clock, "rmp200", simulated=True, lockstep=True, node=node,
                ground_truth=truth)
    s._closers += [far.shutdown, near.shutdown, node.close, driver.close]
    clock.sleep_until(clock.now() + 0.05)
    driver.wait_for_cycle(2.0)
    return s, port, clock


class Hooked:
    """An action source with scripted events on the run's clock: ``hooks`` maps a time
    (s, the emulator's clock) to a callable run once, before the inner source acts, at the
    first tick at or after it; ``per_tick`` is called every tick (``(t_s) -> None``)."""

    def __init__(self, inner: Any, clock: Any, hooks: dict[float, Callable[[], None]],
                 per_tick: Callable[[float], None] | None = None) -> None:
        self.inner, self.clock = inner, clock
        self.name, self.kind = inner.name, inner.kind
        self._hooks = sorted(hooks.items())
        self._per_tick = per_tick

    def start(self, goal: tuple[float, float, float], t_s: float) -> None:
        self.inner.start(goal, t_s)

    def fire_due(self, now_s: float) -> None:
        """Run the hooks due at ``now_s`` (also after the run: the fault ends, the E-stop is
        released, whether or not the host still listens)."""
        while self._hooks and self._hooks[0][0] <= now_s + 1e-9:
            self._hooks.pop(0)[1]()

    @property
    def last_hook_s(self) -> float | None:
        return self._hooks[-1][0] if self._hooks else None

    def act(self, tick: TickInput) -> SourceAction:
        self.fire_due(self.clock.now())
        act: SourceAction = self.inner.act(tick)
        if self._per_tick is not None:
            self._per_tick(self.clock.now())
        return act


class ScriptedPad:
    """A hand-written pad (an ``InputDevice``): the deadman held and the stick pushed once
    the run starts, confirming liveness at every poll, until :meth:`lose` unplugs it."""

    name = "scripted pad"
    path: str | None = None
    num_axes: int | None = 8
    num_buttons: int | None = 11

    def __init__(self, clock: Any) -> None:
        self.clock = clock
        self.last_alive_s = clock.now()
        self.lost = False
        self._queue: list[tuple[Any, int, float]] = []

    def press_and_push(self) -> None:
        self._queue += [("button", 4, 1.0), ("button", 7, 1.0), ("axis", 1, -0.8),
                        ("axis", 0, -0.2)]

    def lose(self) -> None:
        self.lost = True

    def poll(self) -> list[Any]:
        from aopi_hw.teleop.devices import DeviceLost, InputEvent
        if self.lost:
            raise DeviceLost("scripted pad unplugged (USB cable pulled)")
        now = self.clock.now()
        evs = [InputEvent(k, n, v, now) for k, n, v in self._queue]
        self._queue.clear()
        self.last_alive_s = now
        return evs

    def close(self) -> None:
        pass


def _source(spec: LockstepSpec, clock: SamplingClock, node: Any
            ) -> tuple[Hooked, TerminationRules]:
    from aopi_hw.teleop.mapping import load_preset
    from aopi_hw.teleop.source import TeleopSource

    hooks: dict[float, Callable[[], None]] = {}
    per_tick = None
    if spec.teleop:
        pad = ScriptedPad(clock)
        inner: Any = TeleopSource(pad, load_preset("xbox"), clock=clock)
        hooks[0.3] = pad.press_and_push
        hooks[ONSET_S] = pad.lose
        rules = TerminationRules(timeout_s=20.0, start_grace_s=math.inf)
    else:
        inner = SyntheticTeacher(seed=spec.seed)
        rules = RULES
    if spec.stall:
        at, secs = spec.stall
        hooks[at] = lambda: clock.sleep_until(clock.now() + secs)
    if spec.live:
        assert spec.onset_s is not None
        hooks[spec.onset_s] = lambda: node.update_faults(spec.live)
    if spec.estop:
        pressed, released = spec.estop
        hooks[pressed] = lambda: node.update_faults({"estop": True})
        hooks[released] = lambda: node.update_faults({"estop": False})
    if spec.hog:
        h0, h1, work = spec.hog

        def per_tick(t: float) -> None:
            if h0 <= t < h1:
                clock.sleep_until(clock.now() + work)
    return Hooked(inner, clock, hooks, per_tick), rules


def _watch(clock: SamplingClock, src: Hooked, after_s: float = 2.0) -> None:
    """Watch the robot after the run ends: 2 s, and until 1 s after the scenario's last
    event (an E-stop released, a fault over), which still happen on the robot's time line."""
    end = clock.now() + after_s
    last = src.last_hook_s
    if last is not None:
        end = max(end, last + 1.0)
    while clock.now() < end - 1e-9:
        clock.sleep_until(min(end, clock.now() + STATUS_PERIOD_S))
        src.fire_due(clock.now())


def _counters(res: Result, driver: Any, node: Any, clock: SamplingClock,
              health: dict[str, Any]) -> None:
    st = driver.state
    res.counters = {k: getattr(st, k) for k in (
        "dropped_cycles", "incomplete_cycles", "bad_frames", "error_frames", "duplicates",
        "unknown_frames") if getattr(st, k)}
    if st.bus_error:
        res.counters["bus_error"] = st.bus_error
    cr = driver.counters.get("counter_restarts", 0)
    if cr:
        res.counters["counter_restarts"] = cr
    for k in ("overruns", "missed_ticks", "stale_ticks", "stopped_by_safety"):
        if health.get(k):
            res.counters[f"loop.{k}"] = health[k]
    inj = {k: v for k, v in node.injector.counts.items() if v}
    if inj:
        res.counters["emulator." + "/".join(inj)] = "/".join(map(str, inj.values()))
    if clock.watchdog_trips:
        res.counters["robot.watchdog_trips"] = clock.watchdog_trips


def run_lockstep(spec: LockstepSpec, workdir: str | None = None) -> Result:
    """Run one lockstep scenario and judge it (see :mod:`tests.faultlab.judge`)."""
    from virtual_rmp.faults import FaultConfig

    res = Result(spec.name, "lockstep", spec.fault, expect=spec.expect.value)
    t_wall = time.perf_counter()
    cap, uncap = capture_logs()
    tmp = tempfile.TemporaryDirectory(prefix="faults-") if workdir is None else None
    path = os.path.join(workdir or tmp.name, f"{spec.name}.db")  # type: ignore[union-attr]
    tamper = None
    if spec.tamper:
        tamper = FrameTamper(spec.tamper)
        tamper.begin(spec.onset_s if spec.onset_s is not None else 0.0, spec.tamper_s)
    session: Session | None = None
    final_err: float | None = None
    try:
        session, port, clock = open_lockstep(spec.seed, FaultConfig(**spec.faults), tamper)
        witness = WitnessDriver(session.driver, clock)
        session.driver = witness
        ticks: list[tuple[float, str | None]] = []
        loops: list[ControlLoop] = []
        src, rules = _source(spec, clock, session.node)

        def on_loop(loop: ControlLoop) -> None:
            loops.append(loop)
            rec_tick = loop.on_tick
            assert rec_tick is not None

            def tap(rec: TickRecord) -> None:
                ticks.append((t0_run + rec.t_s, rec.safety_reason))
                rec_tick(rec)
            loop.on_tick = tap

        with Dataset.open(path) as ds:
            t0_run = clock.now()
            ep = run_episode(session, src, GOAL, dataset=ds,
                             teacher="human" if spec.teleop else "synthetic", rules=rules,
                             on_loop=on_loop)
            _watch(clock, src)
            record_run(res, ds, ep)
            final_err = ep.position_error_m
        _counters(res, witness.inner, session.node, clock, ep.result.health)
        res.messages = list(cap.messages)
        if res.counters:
            res.messages.append("counters: " + ", ".join(f"{k} {v}" for k, v in
                                                        res.counters.items()))
        judge_commands(res, witness.sent, port.received, extra_delay_s=spec.extra_delay_s)
        latched = loops[0].safety.latched if loops else None
        record_latch(res, latched)
        onset = ONSET_S if spec.teleop else spec.onset_s
        res.onset_s = onset
        if onset is not None:
            res.watched_s = round(clock.now() - onset, 4)
        if latched is not None and onset is not None:
            res.detected_s = round(latched.t_s - onset, 4)
        _timings(res, spec, onset, latched, witness.sent, ticks, port.received, clock)
        assess(res, expect=spec.expect, final_error_m=final_err, stop_fault=spec.stop_fault,
               stop_detail=spec.stop_detail, zero_within_s=spec.zero_within_s)
    except Exception as exc:  # a scenario that crashes is a failed scenario
        log.exception("scenario %s", spec.name)
        res.crashed(exc)
    finally:
        uncap()
        if session is not None:
            session.close()
        if tmp is not None:
            tmp.cleanup()
    res.wall_s = round(time.perf_counter() - t_wall, 2)
    return res


def _timings(res: Result, spec: LockstepSpec, onset: float | None, latched: Any,
             sent: list[Any], ticks: list[tuple[float, str | None]],
             received: list[Received], clock: SamplingClock) -> None:
    if spec.expect is Outcome.SAFETY_STOP:
        since = onset if onset is not None else (latched.t_s if latched is not None else None)
        if since is None:
            return
        judge_stop(res, received, since, clock.samples, resolution_s=EMULATOR_STEP_S)
        z = first_forced_zero(sent, ticks, since)
        res.commanded_zero_s = None if z is None else round(z - since, 4)
        lat = stale_latencies(sent, ticks)
        if lat:
            res.stale_latency_s = round(lat[0], 4)
            if spec.zero_within_s is None:
                res.stop_note = (f"the host stopped {lat[0] * 1e3:.0f} ms after the data "
                                 "went stale")
        return
    if onset is None:
        res.stop_note = "whole-run fault (absorbed)"
        return
    if spec.expect is Outcome.ABORT:
        judge_stop(res, received, onset, clock.samples, resolution_s=EMULATOR_STEP_S)
        z = first_forced_zero(sent, ticks, onset, final_stop=True)
        res.commanded_zero_s = None if z is None else round(z - onset, 4)
        return
    # a harmless fault: if the host stopped for it, the robot's data were never stale
    if spec.stall:
        zs = next((tx.t_s for tx in sent if tx.t_s >= onset - 1e-9 and tx.counts == (0, 0)),
                  None)
        res.commanded_zero_s = None if zs is None else round(zs - onset, 4)
        if spec.stall[1] >= 0.4:
            wd = rest_after(clock.samples, onset)
            res.stopped_s = None if wd is None else round(wd - onset, 4)
            res.stop_note = ("nothing sent during the pause: the robot's 0.4 s command "
                             "watchdog stopped it; the tick after the pause commanded zero "
                             "(host_stall, not latched); motion resumed")
        else:
            res.stop_note = ("the tick after the pause commanded zero (host_stall: the data "
                             "were fresh when read, not latched); motion resumed")
        return
    z = first_forced_zero(sent, ticks, onset)
    res.commanded_zero_s = None if z is None else round(z - onset, 4)
    res.stop_note = "no stop needed (the state never went stale)" if z is None else ""
