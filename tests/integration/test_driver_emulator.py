"""The driver (rmp_can.driver) against the emulator (virtual_rmp), one suite over every
transport:

- ``link``: an ``rmp_can.link`` pair in-process, lockstep on a fake clock;
- ``virtual``: python-can's ``virtual`` interface (unique channel per test), lockstep;
- ``socketcan``: two python-can ``socketcan`` buses on the kernel's ``vcan0``, driver and
  emulator in this process, lockstep: each side waits until the kernel has delivered every
  frame the other sent, so the run is the same tick for tick as over the link;
- ``pty``: ``virtual-rmp --pty-link`` as a separate process, the driver on ``rmp_usb``;
  real time;
- ``socketcan-process``: ``virtual-rmp -i socketcan -c vcan0`` as a separate process, real
  time. (Both socketcan rigs skip with the reason where AF_CAN or vcan0 is missing.)

Every motion check is judged on the emulator's own clock: its servo-frame counter, one
frame per 10 ms status cycle, carried in each state. A window starts when the emulator's
0x407 first echoes the command (the emulator's record of having applied it). So a real-time
rig on a slow machine (the QEMU guest of tools/vcan_guest.py runs 10-40x slower than this
host) is judged on the same simulated seconds as a lockstep one; only the commands' cadence
is wall time there, as on a robot.

The checks on speeds (the commanded 0.5 m/s reached; the watchdog not tripping within
0.2 s) also need the emulator to have read each command in time, which in a real-time rig
depends on how busy the machine is: a starved emulator reads its bus late, in one long
step, and its 0.4 s watchdog then trips on commands that were waiting for it. Those are
real-time claims, measured by the benchmarks (tools/bench_loop.py), not judged here: the
lockstep rigs make every check, always; the real-time rigs make the checks that hold
however late the emulator runs (it moves the right way; it stops and stays stopped), always.
No check depends on the machine's load.
"""

from __future__ import annotations

import itertools
import os
import select
import subprocess
import sys
import time
from collections.abc import Callable

import can
import pytest

from rmp_can.clock import FakeClock, MonotonicClock
from rmp_can.driver import RMPDriver, RMPState
from rmp_can.link import make_link_pair
from virtual_rmp.node import VirtualRMP

_channels = itertools.count()
CYCLE_S = 0.01           # one emulator status cycle = one servo frame
#: Real-time rigs drain at most about one cycle (9-10 frames) per poll, so the states a test
#: sees step cycle by cycle even when the driver runs behind the emulator.
REALTIME_FRAMES_PER_POLL = 10
#: Liveness guard for real-time rigs (wall clock): no new cycle for this long is a hang.
STALL_S = 60.0


class CountedBus(can.BusABC):
    """A bus that receives, without blocking, only after the kernel has delivered every
    frame its peer sent (the peer's send count), waiting up to ``timeout_s`` for each:
    lockstep over a real transport whose delivery is asynchronous."""

    def __init__(self, bus: can.BusABC, timeout_s: float = 10.0) -> None:
        self.inner = bus
        self.peer: CountedBus | None = None
        self.sent = 0
        self.received = 0
        self.timeout_s = timeout_s
        self.channel_info = f"counted({bus.channel_info})"
        super().__init__(channel=bus.channel)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        owed = self.peer is not None and self.received < self.peer.sent
        msg = self.inner.recv(self.timeout_s if owed else 0.0)
        if msg is None and owed:
            raise can.CanOperationError(f"{self.peer.sent - self.received} frames sent on "
                                        f"{self.inner.channel_info} were never delivered")
        if msg is not None:
            self.received += 1
        return msg, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        self.sent += 1

    def shutdown(self) -> None:
        if not self._is_shutdown:
            super().shutdown()
            self.inner.shutdown()


def counted_pair(make: Callable[[], can.BusABC]) -> tuple[CountedBus, CountedBus]:
    a, b = CountedBus(make()), CountedBus(make())
    a.peer, b.peer = b, a
    return a, b


class LockstepRig:
    """Driver and emulator in one process; time moves only in :meth:`advance`."""

    realtime = False

    def __init__(self, driver_bus: can.BusABC, rmp_bus: can.BusABC) -> None:
        self.clock = FakeClock(0.0)
        self.node = VirtualRMP(rmp_bus)
        self.driver = RMPDriver(driver_bus, clock=self.clock)
        self._buses = (driver_bus, rmp_bus)

    def advance(self, dt_s: float) -> None:
        self.node.step(self.clock.t + dt_s)
        self.clock.t = self.node.now_s

    def close(self) -> None:
        self.driver.close()
        self.node.close()
        for b in self._buses:
            b.shutdown()


class ProcessRig:
    """virtual-rmp in another process; the driver in real time."""

    realtime = True

    def __init__(self, args: list[str], make_bus) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "virtual_rmp.cli", *args],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        line = self._ready_line(timeout_s=120.0)
        self.ready = line
        self.bus = make_bus(line)
        self.driver = RMPDriver(self.bus, clock=MonotonicClock(), owns_bus=True,
                                max_frames_per_poll=REALTIME_FRAMES_PER_POLL)

    def _ready_line(self, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            r, _, _ = select.select([self.proc.stdout], [], [], 0.2)
            if r:
                line = self.proc.stdout.readline()
                if line.startswith("ready"):
                    return line.strip()
                if not line:
                    break
            if self.proc.poll() is not None:
                break
        err = self.proc.stderr.read() if self.proc.poll() is not None else ""
        self.proc.kill()
        raise RuntimeError(f"virtual-rmp did not become ready: {err}")

    def advance(self, dt_s: float) -> None:
        time.sleep(dt_s)

    def close(self) -> None:
        try:
            self.driver.close()
        finally:
            if self.proc.poll() is None:
                self.proc.terminate()       # SIGTERM: the emulator stops cleanly
                try:
                    assert self.proc.wait(30) == 0
                finally:
                    if self.proc.poll() is None:
                        self.proc.kill()
            for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
                f.close()


@pytest.fixture(params=["link", "virtual", "pty",
                        pytest.param("socketcan", marks=pytest.mark.socketcan),
                        pytest.param("socketcan-process", marks=pytest.mark.socketcan)])
def rig(request, tmp_path):
    kind = request.param
    if kind == "link":
        a, b = make_link_pair("it")
        r = LockstepRig(a, b)
    elif kind == "virtual":
        ch = f"it-{os.getpid()}-{next(_channels)}"
        r = LockstepRig(can.Bus(interface="virtual", channel=ch),
                        can.Bus(interface="virtual", channel=ch))
    elif kind == "pty":
        link = str(tmp_path / "rmp")
        r = ProcessRig(["--pty-link", link],
                       lambda line: can.Bus(interface="rmp_usb", channel=link))
    elif kind == "socketcan":
        chan = request.getfixturevalue("vcan0")  # skips with the reason where it is missing
        r = LockstepRig(*counted_pair(lambda: can.Bus(interface="socketcan", channel=chan)))
    else:
        chan = request.getfixturevalue("vcan0")
        r = ProcessRig(["--interface", "socketcan", "--channel", chan],
                       lambda line: can.Bus(interface="socketcan", channel=chan))
    yield r
    r.close()


def frames_since(state: RMPState, start: RMPState) -> int:
    """Emulator cycles (10 ms each) from ``start`` to ``state`` (16-bit counter)."""
    return (state.servo_frames - start.servo_frames) & 0xFFFF


def run_until(rig, done: Callable[[RMPState], bool], send=None,
              period_s: float = 0.05) -> RMPState:
    """Poll until ``done(state)`` holds for a new cycle's state, calling ``send()`` every
    ``period_s`` of the rig's time (simulated in lockstep; wall time in real-time rigs:
    what feeds the emulator's watchdog on a robot too). Returns that state."""
    every = max(1, round(period_s / CYCLE_S))
    state = rig.driver.poll()
    if not rig.realtime:
        i = 0
        while state.servo_frames is None or not done(state):
            if send is not None and i % every == 0:
                send()
            rig.advance(CYCLE_S)
            state = rig.driver.poll()
            i += 1
        return state
    last_send = -float("inf")
    last_cycle, progress = state.cycles, time.monotonic()
    while True:
        now = time.monotonic()
        if send is not None and now - last_send >= period_s:
            send()
            last_send = now
        if state.cycles != last_cycle:
            last_cycle, progress = state.cycles, now
            if state.servo_frames is not None and done(state):
                return state
        else:
            assert now - progress < STALL_S, "no new status cycle: the emulator stopped?"
            rig.advance(0.005)
        state = rig.driver.poll()


def drive(rig, seconds: float, send=None, since: RMPState | None = None) -> RMPState:
    """Run ``seconds`` of the emulator's time past ``since`` (default: the latest state),
    sending as :func:`run_until`; returns the first state at or past the end."""
    start = since if since is not None else wait_for_cycles(rig, 1)
    n = round(seconds / CYCLE_S)
    return run_until(rig, lambda s: frames_since(s, start) >= n, send)


def command(rig, linear_mps: float, yaw_rate_radps: float, *, repeat: bool = True
            ) -> tuple[Callable[[], object], RMPState]:
    """Send a velocity command (every 50 ms while waiting, or once with ``repeat=False``);
    returns ``(send, echoed)``: the sender and the first state whose 0x407 echoes it (the
    emulator has applied the command by that cycle)."""
    cmd = rig.driver.make_velocity_command(linear_mps, yaw_rate_radps)

    def send() -> None:
        rig.driver.send_command(cmd)

    if not repeat:
        send()
    echoed = run_until(rig, lambda s: (s.echo_velocity_counts, s.echo_turn_counts)
                       == (cmd.velocity_counts, cmd.turn_counts), send if repeat else None)
    return send, echoed


def wait_for_cycles(rig, n: int, timeout_s: float = 120.0):
    deadline = time.monotonic() + timeout_s
    state = rig.driver.poll()
    while state.cycles < n:
        assert time.monotonic() < deadline, "no complete status cycle arrived"
        rig.advance(0.01)
        state = rig.driver.poll()
    return state


def test_full_status_cycle_arrives(rig):
    state = wait_for_cycles(rig, 3)
    assert state.servo_frames is not None and state.servo_frames > 0
    assert state.build_id == 0x07F0
    assert state.mode == "balance"
    assert state.motors_enabled
    assert state.t_s is not None
    assert 75.0 < state.base_battery_v < 79.0
    assert state.bad_frames == 0


def test_velocity_command_moves_robot_and_stop_stops_it(rig):
    wait_for_cycles(rig, 2)
    send, echoed = command(rig, 0.5, 0.0)
    state = drive(rig, 4.0, send, since=echoed)
    later = drive(rig, 1.0, send, since=state)
    assert later.x_m - echoed.x_m > 0.05 and abs(later.y_m) < 0.05
    if not rig.realtime:   # speeds: lockstep only (see the module doc)
        assert state.linear_mps == pytest.approx(0.5, abs=0.05)
        assert state.x_m - echoed.x_m > 0.8
        assert abs(state.y_m) < 0.05
        # the odometry moved at the speed the wheels report, on the emulator's clock
        elapsed_s = frames_since(later, state) * CYCLE_S
        assert (later.x_m - state.x_m) / elapsed_s == pytest.approx(0.5, abs=0.05)
    send, echoed = command(rig, 0.0, 0.0)
    state = drive(rig, 3.0, send, since=echoed)
    assert abs(state.linear_mps) < 0.02
    later = drive(rig, 1.0, send, since=state)
    assert later.x_m == pytest.approx(state.x_m, abs=0.02)


def test_yaw_rate_command_turns_left(rig):
    wait_for_cycles(rig, 2)
    send, echoed = command(rig, 0.0, 0.5)
    state = drive(rig, 3.0, send, since=echoed)
    assert state.theta_rad - echoed.theta_rad > 0.05
    assert abs(state.x_m) < 0.05 and abs(state.y_m) < 0.05
    if not rig.realtime:
        assert state.yaw_rate_radps == pytest.approx(0.5, abs=0.05)
        assert state.theta_rad - echoed.theta_rad > 0.8


def test_watchdog_stops_robot_when_commands_cease(rig):
    wait_for_cycles(rig, 2)
    send, echoed = command(rig, 0.5, 0.0)
    state = drive(rig, 4.0, send, since=echoed)
    strict = not rig.realtime
    if strict:
        assert state.linear_mps == pytest.approx(0.5, abs=0.05)
    # one last, distinguishable command (165 counts, not 166), sent once: its echo marks when
    # the emulator took it, and the emulator's 0.4 s watchdog counts from then
    _, last = command(rig, 0.497, 0.0, repeat=False)
    assert last.echo_velocity_counts == 165
    soon = drive(rig, 0.2, since=last)
    if strict:
        assert soon.linear_mps > 0.3
    state = drive(rig, 3.0, since=last)
    assert abs(state.linear_mps) < 0.02
    assert state.echo_velocity_counts == 165      # 0x407 still echoes the last command
    later = drive(rig, 1.0, since=state)
    assert later.x_m == pytest.approx(state.x_m, abs=0.02)



def test_link_fast_path_gives_the_driver_exactly_what_python_can_messages_give():
    """The driver drains rmp_can.link as (id, data, t) tuples; over python-can's virtual bus
    it gets can.Message objects. Same emulator, same commands: the same states, bit for bit
    (faults included, so bad frames and missing cycles take both paths too)."""
    from virtual_rmp.faults import FaultConfig

    def states(near, far):
        clock = FakeClock(0.0)
        node = VirtualRMP(far, seed=9, faults=FaultConfig(drop_fraction=0.05,
                                                           corrupt_fraction=0.02))
        drv = RMPDriver(near, clock=clock)
        out = []
        for i in range(300):
            if i % 3 == 0:
                drv.send_velocity(0.4 + 0.001 * i, 0.3)
            node.step(clock.t + 0.01 * (1 + i % 4))
            clock.t = node.now_s
            out.append(drv.poll().to_dict())
        drv.close()
        node.close()
        near.shutdown()
        far.shutdown()
        return out

    link = states(*make_link_pair("fast"))
    ch = f"fast-{os.getpid()}"
    virtual = states(can.Bus(interface="virtual", channel=ch),
                     can.Bus(interface="virtual", channel=ch))
    assert link[-1]["cycles"] > 200 and link[-1]["bad_frames"] > 0
    assert link == virtual
