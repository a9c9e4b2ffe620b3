"""Shared test configuration: hypothesis profiles (the CI profile is derandomised), and a
hand-written fake RMP driver for loop-level tests: a unicycle that follows the last command
with a first-order lag, on the injected fake clock. Failure injection: stale state, motors
disabled, E-stop, extra work time per poll (to force overruns), a per-poll hook."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import pytest
from hypothesis import HealthCheck, settings

from rmp_can.clock import FakeClock

settings.register_profile("default", deadline=None, max_examples=200)
settings.register_profile("ci", deadline=None, max_examples=200, derandomize=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("ci" if os.environ.get("CI") else "default")


def _vcan0_unavailable() -> str | None:
    """Why SocketCAN tests cannot run here (None when AF_CAN works and vcan0 is up)."""
    import socket
    if not hasattr(socket, "AF_CAN"):
        return "socket.AF_CAN is not available on this platform"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"cannot open a CAN_RAW socket ({exc}); no SocketCAN in this kernel"
    try:
        s.bind(("vcan0",))
    except OSError as exc:
        return f"vcan0 is not up ({exc}); run tools/setup_vcan.sh"
    finally:
        s.close()
    return None


@pytest.fixture
def vcan0() -> str:
    """The SocketCAN channel for socketcan-marked tests; skips with the reason elsewhere."""
    reason = _vcan0_unavailable()
    if reason:
        pytest.skip(reason)
    return "vcan0"



@dataclass
class FakeState:
    t_s: float | None
    x_m: float = 0.0
    y_m: float = 0.0
    theta_rad: float = 0.0
    left_wheel_mps: float = 0.0
    right_wheel_mps: float = 0.0
    motors_enabled: bool = True
    estop_open: bool = False
    sensor_faults: tuple = ()
    stale_after_s: float = 0.1

    def age_s(self, now_s):
        return math.inf if self.t_s is None else now_s - self.t_s

    def is_stale(self, now_s):
        return self.t_s is None or now_s - self.t_s > self.stale_after_s

    def stale_reason(self, now_s):
        return f"no status for {now_s - (self.t_s or 0.0):.3f} s" if self.is_stale(now_s) else None


@dataclass
class FakeDriver:
    clock: FakeClock
    track_m: float = 0.54
    tau_s: float = 0.15
    sent: list = field(default_factory=list)
    stops: int = 0
    x: float = 0.0
    y: float = 0.0
    th: float = 0.0
    v: float = 0.0
    w: float = 0.0
    cmd: tuple = (0.0, 0.0)
    last_t: float = 0.0
    stale_from_s: float = math.inf      # stop producing status from this time on
    motors_enabled: bool = True
    estop: bool = False
    poll_work_s: float = 0.0            # fake work: advance the clock this much per poll
    stall_at_tick: dict = field(default_factory=dict)  # poll index -> extra seconds
    sensor_faults: tuple = ()           # what the state reports (e.g. a stalled encoder)
    polls: int = 0
    last_cycle_t: float | None = None
    on_poll: object = None              # called with the poll index (scripts a pad by tick)

    def _integrate(self, now):
        dt_total = now - self.last_t
        n = max(1, int(dt_total / 0.005))
        dt = dt_total / n
        for _ in range(n):
            a = 1 - math.exp(-dt / self.tau_s)
            self.v += a * (self.cmd[0] - self.v)
            self.w += a * (self.cmd[1] - self.w)
            self.x += self.v * math.cos(self.th) * dt
            self.y += self.v * math.sin(self.th) * dt
            self.th = math.atan2(math.sin(self.th + self.w * dt), math.cos(self.th + self.w * dt))
        self.last_t = now

    def poll(self):
        now = self.clock.now()
        self._integrate(now)
        if now < self.stale_from_s:
            self.last_cycle_t = now
        if self.on_poll is not None:
            self.on_poll(self.polls)
        extra = self.stall_at_tick.get(self.polls, 0.0) + self.poll_work_s
        self.polls += 1
        if extra:
            self.clock.advance(extra)
        half = self.w * self.track_m / 2
        return FakeState(self.last_cycle_t, self.x, self.y, self.th, self.v - half, self.v + half,
                         self.motors_enabled, self.estop, self.sensor_faults)

    def send_velocity(self, v, w):
        self.sent.append((self.clock.now(), v, w))
        self.cmd = (v, w)

    @property
    def commanded(self):
        return self.cmd

    def stop(self):
        self.stops += 1
        self.cmd = (0.0, 0.0)


@pytest.fixture
def clock():
    return FakeClock(100.0)


@pytest.fixture
def driver(clock):
    return FakeDriver(clock, last_t=clock.now())
