"""The real-time rig: ``virtual-rmp --pty-link`` in another process (fault changes as JSON
lines on its stdin), the driver on the ``rmp_usb`` plugin on the monotonic clock.

Between them sits :class:`CableRelay`, a hand-written fake USB cable: it forwards bytes
both ways, decodes what passes (the commands the robot receives, timestamped on arrival;
the wheel speeds and servo counter the robot reports, before any tampering: the ground
truth), and can inject line garbage, be unplugged and plugged back in, and rewrite the
status packets with a :class:`~faultlab.tamper.FrameTamper` (the sensor faults).
"""

from __future__ import annotations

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
import tty
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from aopi_hw.dataset import Dataset
from aopi_hw.episode import EpisodeResult, run_episode
from aopi_hw.loop import ControlLoop, SourceAction, TickInput, TickRecord
from aopi_hw.session import Session
from aopi_hw.sources import SyntheticTeacher
from faultlab.judge import (
    assess,
    first_forced_zero,
    judge_commands,
    judge_stop,
    rest_after,
)
from faultlab.records import (
    DATA_AGE_SLACK_S,
    PTY_GOAL,
    PTY_ONSET_S,
    RULES,
    STALE_AFTER_S,
    Outcome,
    Received,
    Result,
    Sent,
    WitnessDriver,
    capture_logs,
)
from faultlab.rt import VOID_GAP_S, promote_process, promote_thread, stream_gap_s
from faultlab.runrecord import record_latch, record_run
from faultlab.scenarios import PtySpec
from faultlab.tamper import FrameTamper
from rmp_can import codec, ids, usbframe
from rmp_can.errors import CodecError

log = logging.getLogger(__name__)
ROOT = Path(__file__).resolve().parents[1]
#: Real time: 30 ms more for scheduling (the relay thread, the emulator's thread).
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


class CableRelay:
    """A fake USB cable between the driver and the emulator's pty (a thread).

    The driver opens :attr:`path` (a symlink to this relay's own pty). Bytes are forwarded
    both ways; host->RMP packets are decoded into :attr:`received` (the commands the robot
    got, timestamped on arrival), RMP->host channel-A 0x402 frames into :attr:`speeds`
    (the speeds the robot reports, before tampering) and the newest servo counter. Failure
    injection: :meth:`garbage` (bytes toward the driver), :meth:`unplug` / :meth:`plug`,
    and :attr:`tamper` (once begun, the status packets are rebuilt through it).
    """

    def __init__(self, emulator_link: str, path: str, tamper: FrameTamper | None = None) -> None:
        self.emulator_link, self.path = emulator_link, path
        self.tamper = tamper
        self.received: list[Received] = []
        self.speeds: list[tuple[float, float, float]] = []
        self.undelivered = 0
        self._servo: int | None = None
        self._servo_t = 0.0
        self._emu_fd: int | None = None
        self._host_fd: int | None = None
        self._host_slave: int | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.down = threading.Event()     # unplugged
        self._from_host = usbframe.USBDeframer("host_to_rmp")
        self._from_emu = usbframe.USBDeframer("rmp_to_host")
        self.plug()
        self._thread = threading.Thread(target=self._run, name="cable-relay", daemon=True)
        self._thread.start()

    def plug(self) -> None:
        """Plug the host side in (a new pty behind :attr:`path`)."""
        with self._lock:
            m, s = os.openpty()
            tty.setraw(s)
            os.set_blocking(m, False)
            if os.path.islink(self.path):
                os.unlink(self.path)
            os.symlink(os.ttyname(s), self.path)
            self._host_fd, self._host_slave = m, s
            self._from_host.reset()
            self.down.clear()

    def unplug(self) -> None:
        """Pull the host side out: the driver's reads and writes fail (EIO)."""
        with self._lock:
            self.down.set()
            for fd in (self._host_fd, self._host_slave):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self._host_fd = self._host_slave = None
            if os.path.islink(self.path):
                os.unlink(self.path)

    def garbage(self, data: bytes) -> None:
        """Write ``data`` toward the driver, between packets."""
        with self._lock:
            if self._host_fd is not None:
                try:
                    os.write(self._host_fd, data)
                except OSError:
                    pass

    def _open_emulator(self) -> None:
        try:
            fd = os.open(self.emulator_link, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError:
            return
        tty.setraw(fd)
        self._emu_fd = fd
        self._from_emu.reset()

    def _close_emulator(self) -> None:
        if self._emu_fd is not None:
            try:
                os.close(self._emu_fd)
            except OSError:
                pass
        self._emu_fd = None

    def _to_host(self, data: bytes) -> None:
        with self._lock:
            if self._host_fd is not None and data:
                try:
                    os.write(self._host_fd, data)
                except OSError:
                    pass

    def _run(self) -> None:
        promote_thread()                         # the cable is part of the robot's side
        while not self._stop.is_set():
            if self._emu_fd is None:
                self._open_emulator()
            with self._lock:
                fds = [fd for fd in (self._emu_fd, self._host_fd) if fd is not None]
            if not fds:
                time.sleep(0.005)
                continue
            try:
                r, _, _ = select.select(fds, [], [], 0.005)
            except (OSError, ValueError):
                continue
            for fd in r:
                try:
                    data = os.read(fd, 65536)
                except BlockingIOError:
                    continue
                except OSError:
                    data = b""
                now = time.monotonic()
                if fd == self._emu_fd:
                    if not data:                    # the emulator went away
                        self._close_emulator()
                        time.sleep(0.01)
                        continue
                    self._to_host(self._on_emulator(data, now))
                elif fd == self._host_fd and data:
                    self._on_host(data, now)

    def _on_emulator(self, data: bytes, now: float) -> bytes:
        """Record the truth; return the bytes to forward (rebuilt once a tamper began)."""
        tamper = self.tamper
        rebuild = tamper is not None and math.isfinite(tamper.start_s)
        out = bytearray()
        for f in self._from_emu.feed(data):
            is_a = f.channel == usbframe.CHANNEL_A
            if is_a and f.can_id == ids.WHEEL_SPEEDS:
                try:
                    ws = codec.decode(f.can_id, f.data)
                except CodecError:
                    ws = None
                if ws is not None:
                    self._servo, self._servo_t = ws.servo_frames, now
                    v = 0.5 * (ws.left_wheel_mps + ws.right_wheel_mps)
                    self.speeds.append((now, v, ws.yaw_rate_radps))
            if tamper is not None:
                payload = tamper.apply(f.can_id, f.data, now, learn=is_a)
                if rebuild and payload is not None:
                    out += usbframe.build_rmp_packet(f.can_id, payload, f.channel)
        return bytes(out) if rebuild else data

    def _on_host(self, data: bytes, now: float) -> None:
        frames = self._from_host.feed(data)
        emu = self._emu_fd
        if emu is not None:
            try:
                os.write(emu, data)
            except OSError:
                emu = None
        for f in frames:
            if f.can_id != ids.COMMAND:
                continue
            if emu is None:                         # the robot is not there to get it
                self.undelivered += 1
                continue
            cmd = codec.decode(f.can_id, f.data, strict=False)
            self.received.append(Received(now, (cmd.velocity_counts, cmd.turn_counts),
                                          self._servo, max(0.0, now - self._servo_t)))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.unplug()
        self._close_emulator()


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
        return self.inner.act(tick)


def _actions(spec: PtySpec, emu: EmulatorProcess, relay: CableRelay
             ) -> list[tuple[float, Callable[[], None]]]:
    acts: list[tuple[float, Callable[[], None]]] = []
    for t, what, arg in spec.actions:
        if what == "faults":
            acts.append((t, lambda arg=arg: emu.faults(arg)))
        elif what == "garbage":
            acts.append((t, lambda n=arg: relay.garbage(os.urandom(n))))
        elif what == "kill":
            acts.append((t, emu.kill))
        elif what == "restart":
            acts.append((t, emu.restart_async))
        elif what == "unplug":
            acts.append((t, relay.unplug))
        elif what == "plug":
            acts.append((t, relay.plug))
        elif what == "tamper":
            tamper = relay.tamper
            assert tamper is not None
            acts.append((t, lambda d=arg[1], tm=tamper: tm.begin(time.monotonic(), d)))
        else:
            raise ValueError(f"unknown pty action {what!r}")
    if spec.stall_s:
        acts.append((PTY_ONSET_S, lambda s=spec.stall_s: time.sleep(s)))
    return acts


class _Run:
    """One run on the pty rig and what it left: the episode, the loop, the sends, the ticks."""

    def __init__(self) -> None:
        self.ep: EpisodeResult | None = None
        self.loop: ControlLoop | None = None
        self.sent: list[Sent] = []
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
            run.ep = run_episode(session, src, PTY_GOAL, dataset=ds, teacher="synthetic",
                                 rules=RULES, on_loop=on_loop)
            for k in ("overruns", "missed_ticks", "stale_ticks"):
                if run.ep.result.health.get(k):
                    res.counters[f"loop.{k}"] = (res.counters.get(f"loop.{k}", 0)
                                                 + run.ep.result.health[k])
        finally:
            run.sent = list(w.sent)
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


#: Attempts at a real-time scenario whose runs the far side's own pauses voided.
ATTEMPTS = 3


def run_pty(spec: PtySpec, workdir: str | None = None) -> Result:
    """Run one real-time scenario and judge it (see :mod:`faultlab.judge`). A failed attempt
    during which the robot's side itself paused (:data:`~faultlab.rt.VOID_GAP_S`, by its
    own timestamps) is void and tried again, up to :data:`ATTEMPTS` times; the voids are
    reported in ``Result.rig_voids``."""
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
    relay: CableRelay | None = None
    clock = MonotonicClock(spin_s=0.001)
    final_err: float | None = None
    void: str | None = None
    try:
        emu.start()
        kinds = [a[2][0] for a in spec.actions if a[1] == "tamper"]
        relay = CableRelay(emu_link, host_link,
                           FrameTamper(kinds[0], usb=True) if kinds else None)
        second: _Run | None = None
        with Dataset.open(os.path.join(d, f"{spec.name}.db")) as ds:
            first = _one_run(res, host_link, ds, clock, _actions(spec, emu, relay))
            assert first.ep is not None
            record_run(res, ds, first.ep)
            final_err = first.ep.position_error_m
            onset0 = first.onsets[0] if first.onsets else time.monotonic()
            if spec.expect is Outcome.RERUN:
                # what a person does: plug the cable back in (the scenario does it 1 s after
                # the unplug) and, once the robot has stopped, run again
                first.finish_actions(
                    time.monotonic() + 5.0,
                    lambda: (not relay.down.is_set()  # type: ignore[union-attr]
                             and rest_after(relay.speeds, onset0) is not None))
                second = _one_run(res, host_link, ds, clock, [])
                assert second.ep is not None
                record_run(res, ds, second.ep)
                final_err = second.ep.position_error_m
            else:
                # watch the robot after the run, as the lockstep rig does: the scenario's
                # remaining actions happen (the fault ends, the E-stop is released), until
                # the robot is at rest by its own report (at most 3 s more)
                first.finish_actions(time.monotonic() + 3.0,
                                     lambda: rest_after(relay.speeds, onset0) is not None)
            time.sleep(0.3)                   # anything still on its way arrives
            watched_until = time.monotonic()
        res.messages = list(dict.fromkeys(cap.messages))
        if res.counters:
            res.messages.append("driver counters: " + ", ".join(f"{k} {v}" for k, v in
                                                                 res.counters.items()))
        all_sent = [*first.sent, *(second.sent if second else [])]
        judge_commands(res, all_sent, relay.received, slack_s=PTY_SLACK_S)
        latched = first.loop.safety.latched if first.loop is not None else None
        if latched is None and second is not None and second.loop is not None:
            latched = second.loop.safety.latched
        record_latch(res, latched)
        tamper = relay.tamper
        onset = (tamper.onset_s if tamper is not None and tamper.onset_s is not None
                 else (first.onsets[0] if first.onsets else None))
        res.onset_s = onset
        if onset is not None:
            res.watched_s = round(watched_until - onset, 4)
        alive = spec.name != "pty_emulator_killed"
        if onset is not None:
            _timings(res, spec, onset, latched, first, relay, alive)
        assess(res, expect=spec.expect, final_error_m=final_err, stop_fault=spec.stop_fault,
               stop_detail=spec.stop_detail, zero_within_s=spec.zero_within_s,
               robot_alive=alive)
        if not res.survived:
            # the judged span: to the latch (or the end of the run); a fault that silences
            # the robot's stream is judged only up to its onset
            end = latched.t_s if latched is not None else (all_sent[-1].t_s if all_sent
                                                           else first.t0)
            if spec.silences and onset is not None:
                end = min(end, onset)
            gap = stream_gap_s([t for t, _v, _w in relay.speeds], first.t0, end)
            if gap > VOID_GAP_S:
                void = (f"the robot's side paused {gap * 1e3:.0f} ms (its own stream) before "
                        f"the judged moment: {'; '.join(res.failures)}")
    except Exception as exc:
        log.exception("scenario %s", spec.name)
        res.error = f"{type(exc).__name__}: {exc}"
        res.survived = False
        res.failures.append(f"the scenario crashed: {res.error}")
    finally:
        uncap()
        if relay is not None:
            relay.close()
        emu.stop()
        tmp.cleanup()
    res.wall_s = round(time.perf_counter() - t_wall, 2)
    return res, void


def _timings(res: Result, spec: PtySpec, onset: float, latched: Any, run: _Run,
             relay: CableRelay, alive: bool) -> None:
    if latched is not None:
        res.detected_s = round(latched.t_s - onset, 4)
    z = first_forced_zero(run.sent, run.ticks, onset)
    res.commanded_zero_s = None if z is None else round(z - onset, 4)
    if spec.expect is Outcome.SAFETY_STOP:
        judge_stop(res, relay.received, onset, relay.speeds if alive else None)
        if res.zero_received_s is None and latched is not None:
            # the robot never got the stop (it was dead): nothing non-zero may reach it
            # after the host latched, once what was already on its way has arrived
            res.nonzero_after_stop = sum(1 for rx in relay.received
                                         if rx.t_s > latched.t_s + IN_FLIGHT_S
                                         and rx.counts != (0, 0))
        if not alive:
            res.stop_note = ("robot process dead: no command reaches it; after its restart "
                             "it received no motion command")
        return
    if spec.expect is Outcome.RERUN:
        rest = rest_after(relay.speeds, onset)
        res.stopped_s = None if rest is None else round(rest - onset, 4)
        res.commanded_zero_s = None
        res.stop_note = "link gone: no command can reach the robot; stopped by its 0.4 s watchdog"
        return
    if spec.stall_s:
        # the pause happens inside the tick (after its wake): its own command is the one
        zs = next((tx.t_s for tx in run.sent if tx.t_s >= onset and tx.counts == (0, 0)), None)
        res.commanded_zero_s = None if zs is None else round(zs - onset, 4)
        res.stop_note = ("the tick after the pause commanded zero (host_stall, not latched); "
                         "motion resumed")
    elif z is None:
        res.stop_note = "no stop needed (the state never went stale)"
