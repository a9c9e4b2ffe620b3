"""StatusAssembler on recorded frames, no bus: the cycle rule, per-message freshness, the
sticky sensor faults (undecodable, implausible, stalled) and what must NOT be a fault."""

from __future__ import annotations

import math

import pytest

from rmp_can import ids
from rmp_can.status import Plausibility, SensorFaultKind, StatusAssembler
from rmp_can.units import RMP200

from .conftest import build_cycle

KD = RMP200.displacement_counts_per_m
KY = RMP200.yaw_counts_per_rad


class Robot:
    """A far side in frames: a robot driving straight at ``speed_mps``, one cycle per 10 ms,
    with knobs to break each part of the cycle."""

    def __init__(self, asm: StatusAssembler, speed_mps: float = 0.5,
                 batched: bool = False) -> None:
        self.asm = asm
        self.batched = batched  # a cycle's frames in one accept_frames call (the link path)
        self.speed = speed_mps
        self.t = 0.0
        self.servo = 100
        self.counts = 0.0
        self.frozen_counts: int | None = None
        self.frozen_speed: float | None = None
        self.drop: set[int] = set()
        self.overrides: dict[str, object] = {}
        self.patch: dict[int, bytes] = {}
        self.states = []

    def cycles(self, n: int, poll_every: int = 1) -> None:
        for k in range(n):
            self.t += 0.01
            self.servo += 1
            self.counts += self.speed * 0.01 * KD
            c = round(self.counts) if self.frozen_counts is None else self.frozen_counts
            v = self.speed if self.frozen_speed is None else self.frozen_speed
            kw = dict(left_counts=c, right_counts=c, fore_aft_counts=c, left_mps=v, right_mps=v)
            kw.update(self.overrides)
            frames = [(cid, self.patch.get(cid, data))
                      for cid, data in build_cycle(self.servo, **kw) if cid not in self.drop]
            if self.batched:
                self.asm.accept_frames(frames, self.t)
            else:
                for cid, data in frames:
                    self.asm.accept(cid, data, self.t)
            if (k + 1) % poll_every == 0:
                self.states.append(self.asm.build())

    @property
    def state(self):
        return self.asm.state


@pytest.fixture(params=["accept", "accept_frames"])
def robot(request) -> Robot:
    """Every test of this file runs on both ways in: frame by frame, and a poll's frames in
    one call."""
    return Robot(StatusAssembler("rmp200"), batched=request.param == "accept_frames")


def test_a_healthy_drive_is_fresh_and_fault_free(robot):
    robot.asm.note_command(0.5, 0.0)
    robot.cycles(300)
    s = robot.state
    assert s.cycles == 300 and not s.sensor_faults and not s.missing
    assert not s.is_stale(robot.t) and s.x_m == pytest.approx(1.5, abs=0.01)


def test_feed_returns_a_state_only_when_a_cycle_closes():
    asm = StatusAssembler()
    frames = build_cycle(5)
    got = [asm.feed(i, d, 1.0) for i, d in frames]
    assert got[:-1] == [None] * (len(frames) - 1) and got[-1] is not None
    assert got[-1].cycles == 1 and got[-1].t_s == 1.0


@pytest.mark.parametrize("lost", [ids.ATTITUDE, ids.WHEEL_DISPLACEMENT, ids.BODY_DISPLACEMENT,
                                  ids.MOTOR_TORQUE, ids.POWER, ids.CU_STATUS])
def test_a_cycle_lacking_a_required_message_does_not_refresh_it(robot, lost):
    robot.cycles(10)
    t_lost = robot.t
    robot.drop = {lost}
    robot.cycles(11)
    s = robot.state
    assert s.cycles == 21 and s.incomplete_cycles == 11
    assert any(f"0x{lost:03X}" in m for m in s.missing)
    assert s.t_s == pytest.approx(t_lost)           # the state is as old as its stalest part
    assert s.is_stale(robot.t)                       # 110 ms > 100 ms
    assert f"0x{lost:03X}" in s.stale_reason(robot.t)


def test_only_wheel_speeds_and_echo_arriving_goes_stale(robot):
    robot.cycles(5)
    robot.drop = {ids.HEADER, ids.ATTITUDE, ids.WHEEL_DISPLACEMENT, ids.BODY_DISPLACEMENT,
                  ids.MOTOR_TORQUE, ids.POWER, ids.CU_STATUS}
    robot.cycles(9)
    assert not robot.state.is_stale(robot.t)         # 90 ms: still inside the window
    robot.cycles(2)
    assert robot.state.is_stale(robot.t)
    assert robot.state.cycles == 16                  # cycles counted, but not fresh


def test_the_first_cycle_needs_the_cu_status_too():
    asm = StatusAssembler()
    for i, d in build_cycle(1):
        if i != ids.CU_STATUS:
            asm.accept(i, d, 0.0)
    assert asm.build().t_s is None and "cu_status (0x680)" in asm.silence_detail()


def test_a_replayed_cycle_is_not_fresh(robot):
    robot.cycles(3)
    t = robot.t
    frames = build_cycle(robot.servo)
    for _ in range(20):
        for i, d in frames:
            robot.asm.accept(i, d, t + 0.2)
    s = robot.asm.build()
    assert s.cycles == 3 and s.is_stale(t + 0.2)


@pytest.mark.parametrize("override, text", [
    (dict(pitch_rad=1.5), "pitch 1.50 rad"),
    (dict(left_mps=98.0, right_mps=98.0), "wheel speed 98.00 m/s"),
])
def test_implausible_values_are_sticky_faults(robot, override, text):
    robot.cycles(5)
    robot.overrides = override
    robot.cycles(1, poll_every=1)
    robot.overrides = {}
    robot.cycles(10, poll_every=10)                   # the caller only looked 10 cycles later
    faults = robot.state.sensor_faults
    assert faults and faults[0].kind is SensorFaultKind.IMPLAUSIBLE and text in faults[0].detail


@pytest.mark.parametrize("base_v, ui_v", [(0.0, 9.3), (900.0, 9.3), (78.0, 1.4)])
def test_battery_voltages_the_model_cannot_have(base_v, ui_v):
    from rmp_can import codec
    from rmp_can.messages import Power
    asm = StatusAssembler()
    for i, d in build_cycle(1):
        if i == ids.POWER:
            d = codec.encode_frame(Power("balance", "light", ui_v, base_v), RMP200)[1]
        asm.accept(i, d, 0.0)
    f = asm.build().sensor_faults
    assert f and f[0].kind is SensorFaultKind.IMPLAUSIBLE and "battery" in f[0].detail


def test_an_integrator_jump_of_50_m_is_implausible(robot):
    robot.cycles(5)
    robot.counts += 50 * KD
    robot.cycles(1)
    details = [f.detail for f in robot.state.sensor_faults]
    assert any("integrator jumped 50.00 m" in d for d in details), details


def test_integrator_steps_after_dropped_cycles_are_plausible(robot):
    robot.speed = 3.5                                  # near full speed
    robot.cycles(5)
    robot.drop = {ids.WHEEL_DISPLACEMENT, ids.BODY_DISPLACEMENT}
    robot.cycles(8)                                    # 80 ms of integrator frames lost
    robot.drop = set()
    robot.cycles(2)
    assert not robot.state.sensor_faults


def test_an_integrator_reset_and_a_base_restart_are_not_jumps(robot):
    robot.cycles(50)
    robot.asm.begin_reset(0x0F, robot.t)
    robot.speed = 0.0                                  # reset at rest, as the driver does
    robot.counts = 0.0
    robot.cycles(40)
    assert not robot.state.sensor_faults and robot.asm.integrator_reset_result == "hardware"
    robot.counts = 10 * KD                             # a base that restarted elsewhere
    robot.servo = 3
    robot.cycles(5)
    assert not robot.state.sensor_faults


def test_an_undecodable_frame_of_a_required_id_is_a_fault(robot):
    robot.cycles(3)
    robot.patch = {ids.POWER: b"\x00\x02\x00\x00\x01"}  # 5 bytes
    robot.cycles(1)
    f = robot.state.sensor_faults
    assert f and f[0].kind is SensorFaultKind.UNDECODABLE and "0x406" in f[0].detail
    assert robot.state.bad_frames == 1


def test_an_undecodable_unknown_id_is_only_counted():
    asm = StatusAssembler()
    asm.accept(0x414, b"\xaa\x40", 0.0)
    assert asm.build().unknown_frames == 1 and not asm.state.sensor_faults


def test_frozen_integrators_with_a_live_counter_stall_within_the_window(robot):
    asm = robot.asm
    asm.note_command(0.5, 0.0)
    robot.cycles(100)
    robot.frozen_counts = round(robot.counts)        # encoders die; the counter counts on
    onset = robot.t
    detected = None
    for _ in range(60):
        robot.cycles(1)
        if robot.state.sensor_faults:
            detected = robot.t
            break
    assert detected is not None
    f = robot.state.sensor_faults[0]
    assert f.kind is SensorFaultKind.STALLED
    assert 0.3 <= detected - onset <= 0.32            # the stated window, to a cycle


def test_frozen_counts_with_nonzero_reported_speed_stall_even_without_a_command(robot):
    robot.cycles(20)
    robot.frozen_counts = round(robot.counts)        # wheel speeds still say 0.5 m/s
    robot.cycles(35)
    assert robot.state.sensor_faults[0].kind is SensorFaultKind.STALLED


def test_a_robot_at_rest_does_not_stall(robot):
    robot.speed = 0.0
    robot.cycles(500)                                 # 5 s standing, nothing commanded
    assert not robot.state.sensor_faults


def test_a_command_the_robot_answers_at_once_does_not_stall(robot):
    robot.speed = 0.0
    robot.cycles(50)
    robot.asm.note_command(0.3, 0.0)
    robot.speed = 0.3                                  # the wheels move from the next cycle
    robot.cycles(200)
    assert not robot.state.sensor_faults


def test_clear_faults_forgets_and_restarts_the_stall_window(robot):
    robot.asm.note_command(0.5, 0.0)
    robot.cycles(10)
    robot.frozen_counts = round(robot.counts)
    robot.cycles(40)
    assert robot.state.sensor_faults
    robot.asm.clear_faults()
    robot.frozen_counts = None
    robot.cycles(50)
    assert not robot.state.sensor_faults


def test_plausibility_limits_come_from_the_profile():
    assert Plausibility.for_profile("rmp200").max_wheel_speed_mps == pytest.approx(
        1.5 * RMP200.max_linear_mps, abs=0.01)
    assert math.degrees(Plausibility().max_pitch_rad) < 30


def test_a_backlog_read_late_is_dated_by_the_robots_clock(robot):
    robot.cycles(200)                                 # 2 s of normal traffic
    # the host stalls 0.3 s: 30 cycles queue up and are then all read at one moment
    asm = robot.asm
    frames = []
    for _ in range(30):
        robot.servo += 1
        robot.counts += robot.speed * 0.01 * KD
        c = round(robot.counts)
        frames += build_cycle(robot.servo, left_counts=c, right_counts=c, fore_aft_counts=c,
                              left_mps=robot.speed, right_mps=robot.speed)
    read_at = robot.t + 0.3
    for k in range(len(frames) // 3):                 # the first third of the backlog
        asm.accept(*frames[k], read_at)
    s = asm.build()
    assert s.is_stale(read_at), s.stale_reason(read_at)
    assert "servo-frame clock" in s.stale_reason(read_at)
    for f in frames[len(frames) // 3:]:               # the rest: caught up to 10 ms old
        asm.accept(*f, read_at)
    assert not asm.build().is_stale(read_at)


def test_clock_drift_between_robot_and_host_is_not_lag():
    asm = StatusAssembler()
    t = 0.0
    for servo in range(1, 60_001):                    # 10 min, the host clock 100 ppm fast
        t += 0.01 * (1 + 100e-6)
        for i, d in build_cycle(servo & 0xFFFF):
            asm.accept(i, d, t)
    s = asm.build()
    assert not s.is_stale(t) and s.age_s(t) < 0.02


def test_servo_counter_wraps_without_lag():
    asm = StatusAssembler()
    t = 0.0
    for servo in range(65_500, 65_600):
        t += 0.01
        for i, d in build_cycle(servo & 0xFFFF):
            asm.accept(i, d, t)
    assert asm.build().age_s(t) < 0.02 and asm.state.cycles == 100


def test_a_silent_bus_is_reported_as_silence_not_as_a_backlog(robot):
    """Regression (fault campaign): frames wait in the receive buffer until the tick polls
    them, so the last cycle before a silent bus is often dated a little before it was read;
    the reason must still say that nothing arrives, not blame a backlog."""
    robot.asm.note_command(0.5, 0.0)
    robot.cycles(60, poll_every=3)                   # read every 30 ms: ~0-20 ms in the buffer
    last_read = robot.t
    s = robot.state
    now = last_read + 0.12                           # then nothing at all
    assert s.is_stale(now)
    reason = s.stale_reason(now)
    assert reason.startswith("no complete status cycle for 120 ms"), reason
    assert "backlog" not in reason


def test_accept_frames_folds_exactly_as_accept_on_a_hostile_stream():
    """The driver's per-poll path (accept_frames) against the frame-by-frame rule on the
    emulator's cycles damaged at random: dropped, repeated and truncated frames, bytearray
    payloads, unknown and ignored ids, a payload the codec refuses, polls that split cycles.
    Every state and counter must be the same."""
    import random

    import can

    from rmp_can.link import make_link_pair
    from virtual_rmp.node import VirtualRMP

    near, far = make_link_pair("diff")
    node = VirtualRMP(far, seed=3)
    rng = random.Random(7)
    cycles = []
    node.update_faults({"implausible_bursts": [[4.0, 2.0]], "report_pitch_rad": 0.9,
                        "frozen_encoders_bursts": [[9.0, 2.0]], "reorder_fraction": 0.02})
    for k in range(1500):
        if k % 5 == 0:
            near.send(can.Message(arbitration_id=ids.COMMAND, is_extended_id=False,
                                  data=bytes.fromhex("00a0001000000000")))
        node.step(node.now_s + 0.01)
        cycles.append([(i, d) for i, d, _ in near.drain()])
    frames = []
    for cyc in cycles:
        for cid, data in cyc:
            r = rng.random()
            if r < 0.02:
                continue                                   # lost
            if r < 0.04:
                data = data[:7]                            # truncated: undecodable
            elif r < 0.06:
                data = bytearray(data)
            elif r < 0.07:
                data = b"\xff\xff" + data[2:] if cid == ids.POWER else data
            frames.append((cid, data))
            if r > 0.99:
                frames.append((cid, data))                 # repeated
            if r > 0.995:
                frames.append((0x123, bytes(8)))           # unknown id
    one, many = StatusAssembler("rmp200"), StatusAssembler("rmp200")
    pos, t = 0, 0.0
    while pos < len(frames):
        n = rng.randint(1, 40)
        t += 0.01 * rng.randint(1, 4)
        chunk = frames[pos:pos + n]
        pos += n
        for cid, data in chunk:
            one.accept(cid, data, t)
        many.accept_frames(chunk, t)
        a, b = one.build().to_dict(), many.build().to_dict()
        assert a == b, (pos, {k: (a[k], b[k]) for k in a if a[k] != b[k]})
        assert one.counters == many.counters
    assert one.state.sensor_faults and one.counters.bad_frames > 0  # the stream was hostile
    node.close()
    near.shutdown()
    far.shutdown()
