"""Issue 14's evidence: the real host stack (``aopi run -i rmp_usb -c <pty>`` in its own
process) against a robot written here, for each fault class.

The far side is not the emulator: :class:`HandRobot` below is a small differential-drive
robot that speaks the RMP USB protocol on a pty — 18-byte packets, every message on
channel A then B, a status cycle every 10 ms (0x400, 0x401, 0x680, 0x402-0x407) with
consistent kinematics (wheel speeds, integrators and servo-frame counter agree), reading
the host's 0x413 commands (motion, the integrator reset, a 0.4 s command watchdog). It uses
``rmp_can``'s codec and USB framing to build bytes and nothing else of ours. 1.5 s after
the host first commands motion it starts a fault, and it records when each cycle went out,
when the fault began, and when each command arrived.

Judged on those recorded timestamps, for every fault class: the first zero command within
0.25 s of the onset (the stall: 0.4 s, its 0.3 s window + a tick), no non-zero command
after it for the rest of the run and after it (an E-stop released 1 s later included: the
robot stays stopped), one ``*** SAFETY STOP: <fault>: <detail>`` line on stderr and exit
status 3, and the run's record: the EpisodeResult says ``safety_stop`` with the latched
fault, the dataset holds the run as ``safety_stop`` (never ``complete``) with the end reason
and detail in its columns, and its last point's ``extra.safety`` names the fault.

The host runs as a script runs it on a robot: ``aopi run --arm now --rt`` (on a real bus
nothing moves until armed; ``--rt`` asks for SCHED_FIFO, mlockall and a frozen GC, each
applied or refused, never fatal: the 0.25 s windows are a real-time property, and on this
shared 2-core machine an unprivileged host's ticks wake up to 200 ms late under load).
Real time (marked ``realtime``): the robot thread runs SCHED_FIFO where permitted, since a
real robot has its own processor and never pauses because the host's machine is busy; a
run in which the robot itself still fell behind its own clock before the onset
(``tests.faultlab.rt.stream_lag_s`` on its recorded cycle times) is void and retried.
"""

from __future__ import annotations

import json
import math
import os
import select
import shutil
import struct
import subprocess
import sys
import threading
import time
import tty
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from aopi_hw.cli.run import EXIT_SAFETY_STOP
from rmp_can import codec, ids
from rmp_can.messages import (
    Attitude,
    BodyDisplacement,
    CommandEcho,
    CUStatus,
    Header,
    MotorTorque,
    Power,
    WheelDisplacement,
    WheelSpeeds,
)
from rmp_can.units import RMP200
from rmp_can.usbframe import CHANNEL_A, CHANNEL_B, USBDeframer, build_rmp_packet
from tests.faultlab.rt import VOID_LAG_S, stream_lag_s

pytestmark = pytest.mark.realtime

ROOT = Path(__file__).resolve().parents[2]
PERIOD_S = 0.01                    # one status cycle per servo frame
FAULT_AFTER_MOTION_S = 1.5
WINDOW_S = 0.25
STALL_WINDOW_S = 0.4
ATTEMPTS = 3
MOTORS_ENABLED, BALANCE_MODE, ESTOP_BITS = 0x0080, 0x0100, 0x0202
TRACK_M = RMP200.track_m


@dataclass
class Arrival:
    t_s: float                      # monotonic, when the robot read it
    velocity_counts: int
    turn_counts: int
    config_id: int


@dataclass
class HandRobot:
    """A robot on a pty (see the module docstring). ``fault``: the class to start 1.5 s after
    the first motion command, for ``fault_s`` seconds (None: for good)."""

    link: str
    fault: str
    fault_s: float | None = None
    commands: list[Arrival] = field(default_factory=list)
    cycle_times: list[float] = field(default_factory=list)
    stream: list[tuple[float, int]] = field(default_factory=list)   # (sent, servo counter)
    onset_s: float | None = None
    released_s: float | None = None

    def __post_init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        os.symlink(os.ttyname(self.slave), self.link)
        self._deframer = USBDeframer("host_to_rmp")
        self._stop = threading.Event()
        # the robot's body: pose, speeds, what it was told
        self.v = self.w = 0.0
        self.target = (0.0, 0.0)
        self.echo = (0, 0)
        self.last_command_s = -math.inf
        self.first_motion_s: float | None = None
        self.left_m = self.right_m = self.yaw_rad = 0.0
        self.servo = 1000
        self.t_robot = 0.0
        self._frozen: tuple[float, float, float, float, float] | None = None
        self._thread = threading.Thread(target=self._run, name="hand-robot", daemon=True)

    # --- life --------------------------------------------------------------------------

    def start(self) -> HandRobot:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass
        if os.path.islink(self.link):
            os.unlink(self.link)

    def _run(self) -> None:
        try:   # a robot has a processor of its own: do not let the host's machine pause it
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(20))
        except (AttributeError, OSError):
            pass
        deadline = time.monotonic()
        while not self._stop.is_set():
            deadline += PERIOD_S
            while (remaining := deadline - time.monotonic()) > 0:
                select.select([self.master], [], [], remaining)   # wake for commands too
                self._read()
            self._read()
            self._cycle(time.monotonic())

    # --- the host's commands ------------------------------------------------------------

    def _read(self) -> None:
        try:
            data = os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return
        now = time.monotonic()
        for f in self._deframer.feed(data):
            if f.can_id != ids.COMMAND:
                continue
            cmd = codec.decode(f.can_id, f.data, RMP200, strict=False)
            self.commands.append(Arrival(now, cmd.velocity_counts, cmd.turn_counts,
                                         cmd.config_id))
            self.last_command_s = now
            self.echo = (cmd.velocity_counts, cmd.turn_counts)
            self.target = (cmd.velocity_counts / RMP200.velocity_cmd_counts_per_mps,
                           cmd.turn_counts / RMP200.turn_cmd_counts_per_radps)
            if self.target != (0.0, 0.0) and self.first_motion_s is None:
                self.first_motion_s = now
            if cmd.config_id == 50:          # reset integrators (mask: right, left, yaw, f/a)
                m = cmd.config_param
                self.right_m = 0.0 if m & 1 else self.right_m
                self.left_m = 0.0 if m & 2 else self.left_m
                self.yaw_rad = 0.0 if m & 4 else self.yaw_rad

    # --- one status cycle ---------------------------------------------------------------

    def _fault_active(self, now: float) -> bool:
        if self.first_motion_s is None or now < self.first_motion_s + FAULT_AFTER_MOTION_S:
            return False
        if self.onset_s is None:
            self.onset_s = now
        if self.fault_s is not None and now >= self.onset_s + self.fault_s:
            if self.released_s is None:
                self.released_s = now
            return False
        return True

    def _move(self, now: float) -> None:
        stopped_by_robot = (now - self.last_command_s > 0.4          # its command watchdog
                            or (self.fault == "estop" and self.onset_s is not None
                                and self.released_s is None))
        tv, tw = (0.0, 0.0) if stopped_by_robot else self.target
        a = 1.0 - math.exp(-PERIOD_S / 0.15)
        self.v += a * (tv - self.v)
        self.w += a * (tw - self.w)
        half = self.w * TRACK_M / 2
        self.left_m += (self.v - half) * PERIOD_S
        self.right_m += (self.v + half) * PERIOD_S
        self.yaw_rad += self.w * PERIOD_S
        self.t_robot += PERIOD_S
        self.servo = (self.servo + 1) & 0xFFFF

    def _cycle(self, now: float) -> None:
        self._move(now)
        faulty = self._fault_active(now)
        kind = self.fault if faulty else None
        half = self.w * TRACK_M / 2
        lw, rw, w = self.v - half, self.v + half, self.w
        left_m, right_m, yaw = self.left_m, self.right_m, self.yaw_rad
        if kind == "frozen_encoders":       # the counter counts on, the encoders are dead
            if self._frozen is None:
                self._frozen = (lw, rw, w, left_m, right_m)
            lw, rw, w, left_m, right_m = self._frozen
            yaw = (right_m - left_m) / TRACK_M
        elif kind == "wheel_speed_98":
            lw = rw = 98.0
        elif kind == "integrator_jump_50m":  # (for good: a jump stays a jump)
            left_m, right_m = left_m + 50.0, right_m + 50.0
        sw1, sw2 = MOTORS_ENABLED | BALANCE_MODE, 0
        if kind == "estop":
            sw1, sw2 = BALANCE_MODE, ESTOP_BITS
        elif kind == "motors_off":
            sw1 = BALANCE_MODE
        battery = {"battery_0v": 0.0, "battery_900v": 900.0}.get(kind or "", 74.0)
        pitch = 1.5 if kind == "pitch_1p5" else 0.02 * math.sin(2 * math.pi * self.t_robot)
        frames = [
            codec.encode_frame(Header(2032, (0x0504, 0x0D35, self.servo * 2 & 0xFFFF)), RMP200),
            codec.encode_frame(Attitude(pitch, 0.0, 0.0, 0.0), RMP200),
            codec.encode_frame(CUStatus(0x0002, sw1, sw2, 0), RMP200),
            codec.encode_frame(WheelSpeeds(lw, rw, w, self.servo), RMP200),
            codec.encode_frame(WheelDisplacement(left_m, right_m), RMP200),
            codec.encode_frame(BodyDisplacement(0.5 * (left_m + right_m), yaw), RMP200),
            codec.encode_frame(MotorTorque(0.4 * self.v, 0.4 * self.v), RMP200),
            codec.encode_frame(Power("balance", "light", 8.0, battery), RMP200),
            codec.encode_frame(CommandEcho(*self.echo), RMP200),
        ]
        if kind == "undecodable_0x406":     # USB packets always carry 8 bytes: a mode of 9
            frames[7] = (ids.POWER, struct.pack(">HHHH", 9, 0, 528, 296))
        if kind == "partial_ids":
            frames = [f for f in frames if f[0] in (ids.WHEEL_SPEEDS, ids.COMMAND_ECHO)]
        elif kind == "cu_status_lost":
            frames = [f for f in frames if f[0] != ids.CU_STATUS]
        out = bytearray()
        for can_id, data in frames:
            out += build_rmp_packet(can_id, data, CHANNEL_A)
            out += build_rmp_packet(can_id, data, CHANNEL_B)
        try:
            os.write(self.master, out)
        except OSError:
            pass                              # nobody reads: the host is gone
        self.cycle_times.append(now)
        self.stream.append((now, self.servo))

    # --- what the robot saw -------------------------------------------------------------

    def motion_after(self, t_s: float) -> list[Arrival]:
        return [c for c in self.commands if c.t_s >= t_s and c.config_id == 0]


@dataclass(frozen=True)
class FaultClass:
    kind: str
    safety_fault: str              # the SafetyFault value that must latch
    detail: str                    # a word of the stop's detail
    window_s: float = WINDOW_S
    fault_s: float | None = None   # released after this long


CLASSES = [
    FaultClass("frozen_encoders", "sensor_fault", "stalled", STALL_WINDOW_S),
    FaultClass("partial_ids", "stale_state", "no "),
    FaultClass("cu_status_lost", "stale_state", "cu_status (0x680)"),
    FaultClass("pitch_1p5", "sensor_fault", "pitch 1.50 rad"),
    FaultClass("battery_0v", "sensor_fault", "powerbase battery 0.0 V"),
    FaultClass("battery_900v", "sensor_fault", "powerbase battery 900.0 V"),
    FaultClass("wheel_speed_98", "sensor_fault", "wheel speed 98.00 m/s"),
    FaultClass("integrator_jump_50m", "sensor_fault", "integrator jumped 50."),
    FaultClass("undecodable_0x406", "sensor_fault", "undecodable: power (0x406)"),
    FaultClass("estop", "estop", "E-stop", fault_s=1.0),
    FaultClass("motors_off", "motors_disabled", "motors disabled", fault_s=1.0),
]


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    """A dataset with synthetic demonstrations (recorded on the lockstep emulator: the
    policy only needs data; the robot it then drives is the hand-written one)."""
    from aopi_hw.experiment.evaluation import demonstration_goals, record_synthetic_demonstrations
    from aopi_hw.store.dataset import Dataset

    path = tmp_path_factory.mktemp("demos") / "demos.db"
    with Dataset.open(path) as ds:
        record_synthetic_demonstrations(ds, demonstration_goals(3, 4), seed=3)
    return path


@dataclass
class Attempt:
    robot: HandRobot
    proc: subprocess.CompletedProcess[str]
    void: str | None
    dataset: Path


def _attempt(fc: FaultClass, demos: Path, workdir: Path) -> Attempt:
    link = str(workdir / "rmp")
    dataset = workdir / "d.db"
    shutil.copy(demos, dataset)
    robot = HandRobot(link, fc.kind, fc.fault_s).start()
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "aopi_hw.cli", "run", "-i", "rmp_usb", "-c", link,
             "--arm", "now", "--rt", "--goal", "2.5,-0.8,-0.5", "--dataset", str(dataset), "--json"],
            check=False, capture_output=True, text=True, timeout=120, cwd=str(ROOT))
        # the robot goes on after the host exited: the E-stop is released, and it listens
        done = time.monotonic()
        until = done + 1.5
        if fc.fault_s is not None and robot.onset_s is not None:
            until = max(until, robot.onset_s + fc.fault_s + 1.5)
        while time.monotonic() < until:
            time.sleep(0.05)
    finally:
        robot.stop()
    void = None
    if robot.cycle_times:
        end = robot.onset_s if robot.onset_s is not None else robot.cycle_times[-1]
        lag = stream_lag_s(robot.stream, robot.cycle_times[0], end)
        if lag > VOID_LAG_S:
            void = f"the robot fell {1e3 * lag:.0f} ms behind its own clock before the onset"
    if robot.onset_s is None and "stale_state" in proc.stderr:
        # the host stopped on stale data before the robot started any fault: nothing but
        # this machine (its kernel carrying the pty's bytes, under load) can have delayed them
        void = "the host stopped on stale data before any fault"
    return Attempt(robot, proc, void, dataset)


@pytest.mark.parametrize("fc", CLASSES, ids=[c.kind for c in CLASSES])
def test_the_host_stops_and_stays_stopped(fc, demos, tmp_path):
    from aopi_hw.store.dataset import Dataset

    voids = []
    for k in range(ATTEMPTS):
        work = tmp_path / f"a{k}"
        work.mkdir()
        a = _attempt(fc, demos, work)
        if a.void is None:
            break
        voids.append(a.void)
    robot, proc = a.robot, a.proc
    assert proc.returncode == EXIT_SAFETY_STOP, (proc.stderr, voids)
    onset = robot.onset_s
    assert onset is not None, "the host never drove the robot: no fault was started"
    before = [c for c in robot.commands if c.t_s < onset and c.config_id == 0]
    assert sum(1 for c in before if (c.velocity_counts, c.turn_counts) != (0, 0)) >= 20, \
        "the host barely drove before the fault: the test proves nothing"
    after = robot.motion_after(onset)
    zero = next((c for c in after if (c.velocity_counts, c.turn_counts) == (0, 0)), None)
    assert zero is not None, "the robot never received a zero command after the onset"
    latency = zero.t_s - onset
    later = [c for c in after if c.t_s > zero.t_s and (c.velocity_counts, c.turn_counts) != (0, 0)]
    print(f"{fc.kind}: first zero {1e3 * latency:.0f} ms after the onset; {len(later)} non-zero "
          f"after it; robot listened {robot.cycle_times[-1] - onset:.1f} s after the onset; "
          f"voids {len(voids)}")
    assert latency <= fc.window_s, (latency, voids)
    assert later == [], f"non-zero commands after the stop: {later[:3]}"
    if fc.fault_s is not None:         # released: the robot listened on for >= 1 s after
        assert robot.released_s is not None
        assert robot.cycle_times[-1] >= robot.released_s + 1.0
    # a clear one-line reason on stderr, printed loudly by `aopi run`
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("*** SAFETY STOP")]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"*** SAFETY STOP: {fc.safety_fault}") and fc.detail in lines[0]
    # ... and in the run's record
    out = json.loads(proc.stdout)
    assert out["status"] == "safety_stop" and out["end_reason"] == "safety_stop"
    assert out["end_detail"].startswith(fc.safety_fault) and fc.detail in out["end_detail"]
    assert out["success"] is False
    with Dataset.open(a.dataset, create=False) as ds:
        run = ds.run(out["run_id"])
        assert run.status == "safety_stop"                      # never a normal execution
        assert run.end_reason == "safety_stop" and run.end_detail.startswith(fc.safety_fault)
        assert fc.detail in run.end_detail
        extra = ds.points(out["run_id"]).extra
        assert extra[-1]["safety"] == fc.safety_fault
