"""The driver (rmp_can.driver) against the emulator (virtual_rmp), one suite over every
transport:

- ``link``: an ``rmp_can.link`` pair in-process, lockstep on a fake clock;
- ``virtual``: python-can's ``virtual`` interface (unique channel per test), lockstep;
- ``pty``: ``virtual-rmp --pty-link`` as a separate process, the driver on ``rmp_usb``;
  real time with generous timeouts;
- ``socketcan``: ``virtual-rmp -i socketcan -c vcan0`` as a separate process (skipped with
  the reason when AF_CAN or vcan0 is missing).
"""

from __future__ import annotations

import itertools
import os
import select
import subprocess
import sys
import time

import can
import pytest

from rmp_can.clock import FakeClock, MonotonicClock
from rmp_can.driver import RMPDriver
from rmp_can.link import make_link_pair
from virtual_rmp.node import VirtualRMP

_channels = itertools.count()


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
        line = self._ready_line(timeout_s=30.0)
        self.ready = line
        self.bus = make_bus(line)
        self.driver = RMPDriver(self.bus, clock=MonotonicClock(), owns_bus=True)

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
                    assert self.proc.wait(10) == 0
                finally:
                    if self.proc.poll() is None:
                        self.proc.kill()
            for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
                f.close()


@pytest.fixture(params=["link", "virtual", "pty",
                        pytest.param("socketcan", marks=pytest.mark.socketcan)])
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
    else:
        request.getfixturevalue("vcan0")  # skips with the reason where SocketCAN is missing
        r = ProcessRig(["--interface", "socketcan", "--channel", "vcan0"],
                       lambda line: can.Bus(interface="socketcan", channel="vcan0"))
    yield r
    r.close()


def drive(rig, seconds: float, send=None, period_s: float = 0.05):
    """Run ``seconds`` of (simulated or real) time, calling ``send()`` every ``period_s``
    and polling every 10 ms; returns the last state."""
    steps = int(round(seconds / 0.01))
    every = max(1, int(round(period_s / 0.01)))
    state = rig.driver.poll()
    for i in range(steps):
        if send is not None and i % every == 0:
            send()
        rig.advance(0.01)
        state = rig.driver.poll()
    return state


def wait_for_cycles(rig, n: int, timeout_s: float = 20.0):
    deadline = time.monotonic() + timeout_s
    state = rig.driver.poll()
    while state.cycles < n:
        assert time.monotonic() < deadline, "no complete status cycle arrived"
        rig.advance(0.01)
        state = rig.driver.poll()
    return state


def settle_s(rig, sim_s: float) -> float:
    """Real-time rigs get extra time (start-up, scheduling)."""
    return sim_s * (1.5 if rig.realtime else 1.0)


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
    state = drive(rig, settle_s(rig, 4.0), lambda: rig.driver.send_velocity(0.5, 0.0))
    assert state.linear_mps == pytest.approx(0.5, abs=0.05)
    assert state.x_m > 0.8
    assert abs(state.y_m) < 0.05
    state = drive(rig, settle_s(rig, 3.0), rig.driver.stop)
    assert abs(state.linear_mps) < 0.02
    x = state.x_m
    state = drive(rig, 1.0, rig.driver.stop)
    assert state.x_m == pytest.approx(x, abs=0.02)


def test_yaw_rate_command_turns_left(rig):
    wait_for_cycles(rig, 2)
    state = drive(rig, settle_s(rig, 3.0), lambda: rig.driver.send_velocity(0.0, 0.5))
    assert state.yaw_rate_radps == pytest.approx(0.5, abs=0.05)
    assert state.theta_rad > 0.8


def test_watchdog_stops_robot_when_commands_cease(rig):
    wait_for_cycles(rig, 2)
    state = drive(rig, settle_s(rig, 4.0), lambda: rig.driver.send_velocity(0.5, 0.0))
    assert state.linear_mps == pytest.approx(0.5, abs=0.05)
    # no commands: the emulator's 0.4 s watchdog ramps to zero
    state = drive(rig, 0.2)
    assert state.linear_mps > 0.3
    state = drive(rig, settle_s(rig, 3.0))
    assert abs(state.linear_mps) < 0.02
    assert state.echo_velocity_counts == 166      # 0x407 still echoes the last command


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
