"""The real-time rig: ``virtual-rmp --pty-link`` in another process (fault changes as JSON
lines on its stdin), the driver on the ``rmp_usb`` plugin on the monotonic clock.

Between them sits a hand-written fake USB cable (:mod:`tests.faultlab.cable`, a process of its
own, like the emulator: the robot's side of the wire never shares the host's interpreter):
it forwards bytes both ways, decodes what passes (the commands the robot receives,
timestamped on arrival; the wheel speeds and servo counter the robot reports, before any
tampering: the ground truth), and can inject line garbage, be unplugged and plugged back
in, and rewrite the status packets with a :class:`~tests.faultlab.tamper.FrameTamper` (the
sensor faults). The host (the loop, the driver) runs in this process, its loop thread
SCHED_FIFO where permitted, as ``aopi run --rt`` runs it on a robot.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from aopi_hw.control.episode import EpisodeResult, run_episode
from aopi_hw.control.loop import ControlLoop, SourceAction, TickInput, TickRecord
from aopi_hw.control.session import Session
from aopi_hw.control.sources import SyntheticTeacher
from aopi_hw.store.dataset import Dataset
from tests.faultlab.cable import CableProcess, Snapshot
from tests.faultlab.judge import (
    assess,
    first_forced_zero,
    judge_commands,
    judge_stop,
    rest_after,
)
from tests.faultlab.records import (
    DATA_AGE_SLACK_S,
    PTY_GOAL,
    PTY_ONSET_S,
    RULES,
    STALE_AFTER_S,
    Outcome,
    Result,
    Sent,
    WitnessDriver,
    capture_logs,
)
from tests.faultlab.rt import (
    VOID_LAG_S,
    delivery_lag_s,
    host_thread_priority,
    promote_process,
    stream_lag_s,
)
from tests.faultlab.runrecord import record_latch, record_run
from tests.faultlab.scenarios import PtySpec

log = logging.getLogger(__name__)
ROOT = Path(__file__).resolve().parents[2]   # the repository root
#: Real time: 30 ms more for scheduling (the cable's and the emulator's processes).
PTY_SLACK_S = DATA_AGE_SLACK_S + 0.03
#: A command already on its way when the host latched may still arrive this much later.
IN_FLIGHT_S = 0.05


class EmulatorProcess:
    """``virtual-rmp --pty-link PATH`` as a child process (SIGKILL-able, restartable)."""

    def __init__(self, link: str, extra: Sequence[str] = ()) -> None:
        self.link, self.extra = link, list(extra)
        self.proc: subprocess.Popen[str] | None = None
        self._restart: threading.Thread | None = None

    def restart_async(self) -> None:
        """Start it again from another thread (the control loop must not wait for it)."""
        self._restart = threading.Thread(target=self.start, name="emulator-restart",
                                         daemon=True)
        self._restart.start()

    def start(self, timeout_s: float = 30.0) -> None:
        self.proc = p = subprocess.Popen(
            [sys.executable, "-m", "virtual_rmp.cli", "--pty-link", self.link, *self.extra],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            cwd=str(ROOT))
        assert p.stdout is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            r, _, _ = select.select([p.stdout], [], [], 0.2)
            if r:
                line = p.stdout.readline()
                if line.startswith("ready"):
                    promote_process(p.pid)       # a robot has a processor of its own
                    return
                if not line:
                    break
            if p.poll() is not None:
                break
        self.kill()
        raise RuntimeError("virtual-rmp did not become ready")

    def faults(self, changes: dict[str, Any]) -> None:
        assert self.proc is not None and self.proc.stdin is not None
        self.proc.stdin.write(json.dumps(changes) + "\n")
        self.proc.stdin.flush()

    def kill(self) -> None:
        p = self.proc
        if p is None:
            return
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
        p.wait(10)
        for f in (p.stdin, p.stdout, p.stderr):
            if f is not None:
                f.close()
        self.proc = None

    def stop(self) -> None:
        if self._restart is not None:
            self._restart.join(30)
            self._restart = None
        p = self.proc
        if p is None:
            return
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                pass
        self.kill()


class _Timed:
    """An action source that runs the scenario's timed actions from the loop's thread."""

    def __init__(self, inner: Any, clock: Any, t0: float,
                 actions: list[tuple[float, Callable[[], None]]]) -> None:
        self.inner, self.clock, self.t0 = inner, clock, t0
        self.name, self.kind = inner.name, inner.kind
        self.actions = sorted(actions, key=lambda a: a[0])
        self.onsets: list[float] = []

    def start(self, goal: tuple[float, float, float], t_s: float) -> None:
        self.inner.start(goal, t_s)

    def act(self, tick: TickInput) -> SourceAction:
        now = self.clock.now()
        while self.actions and self.actions[0][0] <= now - self.t0:
            self.onsets.append(now)
            self.actions.pop(0)[1]()
        act: SourceAction = self.inner.act(tick)
        return act


def _actions(spec: PtySpec, emu: EmulatorProcess, cable: CableProcess
             ) -> list[tuple[float, Callable[[], None]]]:
    acts: list[tuple[float, Callable[[], None]]] = []
    for t, what, arg in spec.actions:
        if what == "faults":
            acts.append((t, functools.partial(emu.faults, arg)))
        elif what == "garbage":
            acts.append((t, functools.partial(cable.garbage, arg)))
        elif what == "kill":
            acts.append((t, emu.kill))
        elif what == "restart":
            acts.append((t, emu.restart_async))
        elif what == "unplug":
            acts.append((t, cable.unplug))
        elif what == "plug":
            acts.append((t, cable.plug))
        elif what == "tamper":
            acts.append((t, functools.partial(cable.begin_tamper, arg[1])))
        else:
            raise ValueError(f"unknown pty action {what!r}")
    if spec.stall_s:
        acts.append((PTY_ONSET_S, functools.partial(time.sleep, spec.stall_s)))
    return acts


class _Run:
    """One run on the pty rig and what it left: the episode, the loop, the sends, the ticks."""

    def __init__(self) -> None:
        self.ep: EpisodeResult | None = None
        self.loop: ControlLoop | None = None
        self.sent: list[Sent] = []
        self.reads: list[tuple[float, int]] = []
        self.ticks: list[tuple[float, str | None]] = []
        self.onsets: list[float] = []
        self.pending: list[tuple[float, Callable[[], None]]] = []   # actions not yet due
        self.t0 = math.nan

    def finish_actions(self, until_s: float, done: Callable[[], bool] = lambda: True) -> None:
        """After the run: the scenario goes on without the host (the fault ends, the E-stop
        is released, the robot restarts, the cable goes back in). Runs the remaining
        actions at their times, then waits until ``done()`` or ``until_s`` (monotonic)."""
        pending = sorted(self.pending, key=lambda a: a[0])
        self.pending = []
        while True:
            now = time.monotonic()
            while pending and pending[0][0] <= now - self.t0:
                self.onsets.append(now)
                pending.pop(0)[1]()
            if not pending and (done() or now >= until_s):
                return
            time.sleep(0.01)


def _one_run(res: Result, host_link: str, ds: Dataset, clock: Any,
             actions: list[tuple[float, Callable[[], None]]]) -> _Run:
    import can

    from rmp_can.driver import RMPDriver

    run = _Run()
    deadline = time.monotonic() + 10.0
    while True:       # the adapter may be coming back: retry opening, as a user would
        try:
            bus = can.Bus(interface="rmp_usb", channel=host_link)
            break
        except can.CanError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)
    driver = RMPDriver(bus, clock=clock, stale_after_s=STALE_AFTER_S, owns_bus=True)
    session = Session(driver, clock, "rmp200", simulated=True, lockstep=False)
    session._closers.append(driver.close)
    with session:
        driver.wait_for_cycle(5.0)
        w = WitnessDriver(driver, clock)
        session.driver = w
        run.t0 = t0 = clock.now()
        src = _Timed(SyntheticTeacher(seed=11), clock, t0, actions)

        def on_loop(loop: ControlLoop) -> None:
            run.loop = loop
            rec_tick = loop.on_tick
            assert rec_tick is not None

            def tap(rec: TickRecord) -> None:
                run.ticks.append((t0 + rec.t_s, rec.safety_reason))
                rec_tick(rec)
            loop.on_tick = tap
        try:
            with host_thread_priority():          # the host as `aopi run --rt` runs it
                run.ep = run_episode(session, src, PTY_GOAL, dataset=ds, teacher="synthetic",
                                     rules=RULES, on_loop=on_loop)
            for k in ("overruns", "missed_ticks", "stale_ticks"):
                if run.ep.result.health.get(k):
                    res.counters[f"loop.{k}"] = (res.counters.get(f"loop.{k}", 0)
                                                 + run.ep.result.health[k])
        finally:
            run.sent = list(w.sent)
            run.reads = list(w.reads)
            run.onsets = list(src.onsets)
            run.pending = list(src.actions)
            st = driver.state
            res.counters.update({k: getattr(st, k) for k in (
                "dropped_cycles", "incomplete_cycles", "bad_frames", "error_frames",
                "duplicates") if getattr(st, k)})
            cr = driver.counters.get("counter_restarts", 0)
            if cr:
                res.counters["counter_restarts"] = cr
            stats = getattr(bus, "stats", None)
            if stats is not None:
                res.counters.update({f"usb.{k}": v for k, v in
                                     (("checksum_errors", stats.checksum_errors),
                                      ("garbage_bytes", stats.garbage_bytes)) if v})
    return run


#: Attempts at a real-time scenario (a failed attempt the rig voided is tried again).
ATTEMPTS = 3


def run_pty(spec: PtySpec, workdir: str | None = None) -> Result:
    """Run one real-time scenario and judge it (see :mod:`tests.faultlab.judge`). A failed attempt
    that says nothing about the host stack (:func:`_void`) is tried again, up to
    :data:`ATTEMPTS` times; the voids are reported in ``Result.rig_voids``."""
    voids: list[str] = []
    for _ in range(ATTEMPTS):
        res, void = _attempt(spec, workdir)
        res.rig_voids = voids
        if res.survived or void is None:
            return res
        voids.append(void)
    return res


def _attempt(spec: PtySpec, workdir: str | None) -> tuple[Result, str | None]:
    from rmp_can.clock import MonotonicClock

    res = Result(spec.name, "pty", spec.fault, expect=spec.expect.value)
    t_wall = time.perf_counter()
    cap, uncap = capture_logs()
    tmp = tempfile.TemporaryDirectory(prefix="faults-pty-")
    d = workdir or tmp.name
    emu_link, host_link = os.path.join(d, "emu"), os.path.join(d, "host")
    emu = EmulatorProcess(emu_link)
    cable: CableProcess | None = None
    clock = MonotonicClock(spin_s=0.001)
    final_err: float | None = None
    void: str | None = None
    try:
        emu.start()
        kinds = [a[2][0] for a in spec.actions if a[1] == "tamper"]
        cable = CableProcess(emu_link, host_link, kinds[0] if kinds else None)
        second: _Run | None = None
        with Dataset.open(os.path.join(d, f"{spec.name}.db")) as ds:
            first = _one_run(res, host_link, ds, clock, _actions(spec, emu, cable))
            assert first.ep is not None
            record_run(res, ds, first.ep)
            final_err = first.ep.position_error_m
            onset0 = first.onsets[0] if first.onsets else time.monotonic()
            if spec.expect is Outcome.RERUN:
                # what a person does: plug the cable back in (the scenario does it 1 s after
                # the unplug) and, once the robot has stopped, run again
                first.finish_actions(
                    time.monotonic() + 5.0,
                    lambda: (not cable.down
                             and cable.rest_since(onset0) is not None))
                second = _one_run(res, host_link, ds, clock, [])
                assert second.ep is not None
                record_run(res, ds, second.ep)
                final_err = second.ep.position_error_m
            else:
                # watch the robot after the run, as the lockstep rig does: the scenario's
                # remaining actions happen (the fault ends, the E-stop is released), until
                # the robot is at rest by its own report (at most 3 s more)
                first.finish_actions(time.monotonic() + 3.0,
                                     lambda: cable.rest_since(onset0) is not None)
            time.sleep(0.3)                   # anything still on its way arrives
            watched_until = time.monotonic()
        seen = cable.snapshot()
        # the run's typed end is the stack's report of a lost link (its caller prints it)
        ends = [f"run ended: {r}" for r in res.run_reason if r.startswith("transport_error")]
        res.messages = list(dict.fromkeys(cap.messages + ends))
        if res.counters:
            res.messages.append("driver counters: " + ", ".join(f"{k} {v}" for k, v in
                                                                 res.counters.items()))
        all_sent = [*first.sent, *(second.sent if second else [])]
        judge_commands(res, all_sent, seen.received, slack_s=PTY_SLACK_S)
        latched = first.loop.safety.latched if first.loop is not None else None
        if latched is None and second is not None and second.loop is not None:
            latched = second.loop.safety.latched
        record_latch(res, latched)
        onset = (seen.tamper_onset_s if seen.tamper_onset_s is not None
                 else (first.onsets[0] if first.onsets else None))
        res.onset_s = onset
        if onset is not None:
            res.watched_s = round(watched_until - onset, 4)
        alive = spec.name != "pty_emulator_killed"
        if onset is not None:
            _timings(res, spec, onset, latched, first, seen, alive)
        assess(res, expect=spec.expect, final_error_m=final_err, stop_fault=spec.stop_fault,
               stop_detail=spec.stop_detail, zero_within_s=spec.zero_within_s,
               robot_alive=alive)
        # the judged span: to the latch (or the end of the run); a fault that silences the
        # robot's stream is judged only up to its onset
        end = latched.t_s if latched is not None else (all_sent[-1].t_s if all_sent
                                                       else first.t0)
        if spec.silences and onset is not None:
            end = min(end, onset)
        res.robot_lag_s = round(stream_lag_s(seen.stream, first.t0, end), 4)
        res.link_lag_s = round(delivery_lag_s(seen.written, first.reads, first.t0, end), 4)
        lost = sum(n for t, n in seen.overflows if t <= end)
        if lost:
            res.counters["rig.host_port_overflow_bytes"] = lost
        if not res.survived:
            void = _void(res, first, second, onset)
    except Exception as exc:
        log.exception("scenario %s", spec.name)
        res.crashed(exc)
    finally:
        uncap()
        if cable is not None:
            cable.close()
        emu.stop()
        tmp.cleanup()
    res.wall_s = round(time.perf_counter() - t_wall, 2)
    return res, void


def _void(res: Result, first: _Run, second: _Run | None, onset: float | None) -> str | None:
    """Why a failed attempt says nothing about the host stack, or None if it does.

    - the robot's side (emulator, cable) fell behind its own clock (``robot_lag_s``), which
      a robot with its own processor cannot;
    - the link held the bytes back (``link_lag_s``: bytes the cable had written, not yet
      readable at a host poll 50 ms later; content-blind, so garbage or corruption, which
      arrive on time, never count): the pty is this machine's kernel, late under load;
    - or the host stopped on stale data while no fault was injected (before the onset, or
      in the second run of a rerun): nothing but the rig or this machine (its kernel
      delivering the pty's bytes late under load) can have delayed the status then.
    A stop for stale data *after* the onset is never void: the fault may be the cause."""
    why = "; ".join(res.failures)
    if res.robot_lag_s is not None and res.robot_lag_s > VOID_LAG_S:
        return (f"the robot's side fell {res.robot_lag_s * 1e3:.0f} ms behind its own clock "
                f"before the judged moment: {why}")
    if res.link_lag_s is not None and res.link_lag_s > VOID_LAG_S:
        return (f"this machine's kernel delivered the cable's bytes {res.link_lag_s * 1e3:.0f} "
                f"ms late to the host's port before the judged moment: {why}")
    for run, faulted in ((first, True), (second, False)):
        latched = run.loop.safety.latched if run is not None and run.loop is not None else None
        if latched is None or latched.fault.value != "stale_state":
            continue
        if not faulted or onset is None or latched.t_s < onset:
            return (f"the host stopped on stale data before any fault ({latched.detail}): "
                    f"the rig or this machine delayed the status: {why}")
    return None


def _timings(res: Result, spec: PtySpec, onset: float, latched: Any, run: _Run,
             seen: Snapshot, alive: bool) -> None:
    if latched is not None:
        res.detected_s = round(latched.t_s - onset, 4)
    z = first_forced_zero(run.sent, run.ticks, onset)
    res.commanded_zero_s = None if z is None else round(z - onset, 4)
    if spec.expect is Outcome.SAFETY_STOP:
        judge_stop(res, seen.received, onset, seen.speeds if alive else None)
        if res.zero_received_s is None and latched is not None:
            # the robot never got the stop (it was dead): nothing non-zero may reach it
            # after the host latched, once what was already on its way has arrived
            res.nonzero_after_stop = sum(1 for rx in seen.received
                                         if rx.t_s > latched.t_s + IN_FLIGHT_S
                                         and rx.counts != (0, 0))
        if not alive:
            res.stop_note = ("robot process dead: no command reaches it; after its restart "
                             "it received no motion command")
        return
    if spec.expect is Outcome.RERUN:
        rest = rest_after(seen.speeds, onset)
        res.stopped_s = None if rest is None else round(rest - onset, 4)
        res.commanded_zero_s = None
        res.stop_note = "link gone: no command can reach the robot; stopped by its 0.4 s watchdog"
        return
    if spec.stall_s:
        # the pause happens inside the tick (after its wake): the command that tick sends,
        # the first after the pause, must be zero (judged by order, not by a window)
        after = next((tx for tx in run.sent if tx.t_s >= onset), None)
        zs = after.t_s if after is not None and after.counts == (0, 0) else None
        res.commanded_zero_s = None if zs is None else round(zs - onset, 4)
        res.stop_note = ("the tick after the pause commanded zero (host_stall, not latched); "
                         "motion resumed")
    elif z is None:
        res.stop_note = "no stop needed (the state never went stale)"
