"""RMPDriver against scripted buses (the in-process link) and recorded frames."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import can
import pytest

from rmp_can import codec, ids
from rmp_can.candump import parse_line
from rmp_can.clock import FakeClock
from rmp_can.driver import RMPDriver, RMPState
from rmp_can.errors import CommandRangeError, ConfigurationError, TransportError
from rmp_can.limits import MotionLimits
from rmp_can.link import make_link_pair
from rmp_can.messages import Command
from rmp_can.units import RMP200

from .conftest import to_messages

CAPTURE = Path(__file__).resolve().parents[2] / "samples" / "rmp200_capture.log"
KD = RMP200.displacement_counts_per_m
KY = RMP200.yaw_counts_per_rad


class Rig:
    """A driver on one end of a link; the test plays the RMP on the other end."""

    def __init__(self, n_buses: int = 1, **driver_kwargs) -> None:
        pairs = [make_link_pair(f"bus{i}") for i in range(n_buses)]
        self.near = [a for a, _ in pairs]
        self.far = [b for _, b in pairs]
        self.clock = driver_kwargs.pop("clock", FakeClock(100.0))
        self.driver = RMPDriver(self.near if n_buses > 1 else self.near[0], clock=self.clock,
                                owns_bus=True, **driver_kwargs)

    def push(self, frames, bus: int = 0, **msg_kwargs) -> None:
        for i, d in frames:
            self.far[bus].send(can.Message(arbitration_id=i, data=d, is_extended_id=False,
                                           **msg_kwargs))

    def sent(self, bus: int = 0) -> list[can.Message]:
        out = []
        while (m := self.far[bus].recv(0)) is not None:
            out.append(m)
        return out

    def close(self) -> None:
        self.driver.close()
        for b in self.far:
            b.shutdown()


@pytest.fixture
def rig():
    made = []

    def make(n_buses: int = 1, **kw) -> Rig:
        r = Rig(n_buses, **kw)
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()


# --- recorded frames ------------------------------------------------------------------------

def test_recorded_capture_decodes_to_a_consistent_state(rig):
    r = rig()
    frames = [parse_line(line) for line in CAPTURE.read_text().splitlines() if line.strip()]
    r.push([(f.can_id, f.data) for f in frames])
    s = r.driver.poll()
    assert s.cycles == 10 and s.dropped_cycles == 0 and s.bad_frames == 0
    assert s.unknown_frames == 2  # the two 0x414
    assert s.t_s == r.clock.now()
    assert s.servo_frames == 0x18DD and s.build_id == 0x07F0
    assert s.mode == "tractor" and s.gain_schedule == "light" and s.motors_enabled
    assert s.base_battery_v == pytest.approx(78.0) and s.ui_battery_v == pytest.approx(9.325)
    # right wheel faster than left: a left (CCW) turn, and the gyro agrees once negated
    assert s.right_wheel_mps > s.left_wheel_mps
    assert s.yaw_rate_radps == pytest.approx(112 / 446.9071, rel=1e-4)
    assert s.linear_mps == pytest.approx((77 + 122) / 2 / 332)
    # the first 0x404 (all zero) set the reference; the pose integrates from there
    assert s.fore_aft_m == pytest.approx(0x381 / KD) and s.yaw_rad == pytest.approx(0x193 / KY)
    assert s.theta_rad == pytest.approx(0x193 / KY)
    assert 0 < s.x_m < 0x381 / KD + 1e-9 and s.y_m > 0
    assert s.echo_velocity_counts == 100 and s.echo_turn_counts == 112
    assert s.faults == () and s.status_word_1 == 0x0080


# --- odometry ---------------------------------------------------------------------------------

def test_first_cycle_sets_the_reference_and_the_pose_stays_zero(rig, cycle):
    r = rig()
    r.push(cycle(1, fore_aft_counts=123_456_789, yaw_counts=-987_654))
    s = r.driver.poll()
    assert (s.x_m, s.y_m, s.theta_rad) == (0.0, 0.0, 0.0)
    assert s.fore_aft_m == pytest.approx(123_456_789 / KD)
    r.push(cycle(2, fore_aft_counts=123_456_789 + 3321, yaw_counts=-987_654))
    s = r.driver.poll()
    assert s.x_m == pytest.approx(3321 / KD) and s.y_m == pytest.approx(0.0)


def test_odometry_is_continuous_across_an_int32_counter_wrap(rig, cycle):
    r = rig()
    start = 2**31 - 1000
    step = 300
    for k in range(8):  # crosses +2^31-1 -> -2^31 between k=3 and k=4
        raw = ((start + k * step + 2**31) % 2**32) - 2**31
        r.push(cycle(k, fore_aft_counts=raw, yaw_counts=0))
        s = r.driver.poll()
    assert s.fore_aft_m < 0  # the raw counter did wrap
    assert s.x_m == pytest.approx(7 * step / KD, abs=1e-12)
    assert s.y_m == pytest.approx(0.0) and s.theta_rad == 0.0


def test_yaw_is_ccw_positive_and_turning_left_moves_y_positive(rig, cycle):
    r = rig()
    frames = cycle(1, yaw_rate_radps=0.5)
    raw = dict(frames)[ids.WHEEL_SPEEDS]
    assert int.from_bytes(raw[4:6], "big", signed=True) < 0  # wire is clockwise-positive
    r.push(frames)
    assert r.driver.poll().yaw_rate_radps == pytest.approx(0.5, abs=1 / 446.9)
    fa = yaw = 0
    for k in range(2, 60):  # forward 1 cm and CCW 0.01 rad per cycle
        fa += round(0.01 * KD)
        yaw += round(0.01 * KY)
        r.push(cycle(k, fore_aft_counts=fa, yaw_counts=yaw, yaw_rate_radps=1.0))
        s = r.driver.poll()
    assert s.theta_rad > 0 and s.y_m > 0 and s.x_m > 0
    # midpoint integration of a circular arc (radius ~1 m, through ~0.58 rad) is exact up to
    # the arc/chord factor (1 + dtheta^2/24 per step)
    step_m, step_rad = round(0.01 * KD) / KD, round(0.01 * KY) / KY
    radius, angle = step_m / step_rad, 58 * step_rad
    assert s.theta_rad == pytest.approx(angle, rel=1e-12)
    assert s.x_m == pytest.approx(radius * math.sin(angle), rel=1e-4)
    assert s.y_m == pytest.approx(radius * (1 - math.cos(angle)), rel=1e-4)


# --- staleness --------------------------------------------------------------------------------

def test_stale_detection_on_a_fake_clock(rig, cycle):
    r = rig(stale_after_s=0.1)
    assert r.driver.poll().t_s is None
    assert r.driver.is_stale() and r.driver.state.is_stale(r.clock.now())
    assert r.driver.state.age_s(r.clock.now()) == math.inf
    r.push(cycle(1))
    s = r.driver.poll()
    assert not r.driver.is_stale()
    r.clock.advance(0.1)
    assert not r.driver.is_stale() and s.age_s(r.clock.now()) == pytest.approx(0.1)
    r.clock.advance(0.001)
    assert r.driver.is_stale() and s.is_stale(r.clock.now())
    r.push(cycle(2))
    assert not r.driver.poll().is_stale(r.clock.now())


def test_a_partial_first_cycle_is_not_published(rig, cycle):
    r = rig()
    frames = cycle(1)
    r.push(frames[5:])  # joined mid-cycle: 0x403.. 0x407 only
    assert r.driver.poll().t_s is None
    r.push(cycle(2))
    assert r.driver.poll().cycles == 1


# --- commands ---------------------------------------------------------------------------------

def _decoded(msgs):
    return [codec.decode(m.arbitration_id, m.data) for m in msgs]


def test_velocity_is_clamped_to_limits_and_protocol_range(rig):
    r = rig(limits=MotionLimits(max_linear_mps=1.0, max_yaw_rate_radps=0.5))
    cmd = r.driver.send_velocity(10.0, -10.0)
    assert (cmd.velocity_counts, cmd.turn_counts) == (332, round(-0.5 * 446.9071))
    assert _decoded(r.sent()) == [cmd]
    r2 = rig(limits=MotionLimits.protocol("rmp200"))
    cmd = r2.driver.send_velocity(1e6, 1e6)
    assert (cmd.velocity_counts, cmd.turn_counts) == (1176, 1024)
    cmd = r2.driver.send_velocity(-1e6, -1e6)
    assert (cmd.velocity_counts, cmd.turn_counts) == (-1176, -1024)
    assert r2.driver.send_velocity(0.5, 0.0).velocity_counts == 166  # golden 0x00A6


@pytest.mark.parametrize("v,w", [(math.nan, 0.0), (0.0, math.inf), (-math.inf, 1.0),
                                 ("fast", 0.0), (None, 0.0)])
def test_non_finite_commands_are_refused_and_nothing_is_sent(rig, v, w):
    r = rig()
    before = r.driver.counters["commands_sent"]
    with pytest.raises(CommandRangeError):
        r.driver.send_velocity(v, w)
    assert r.sent() == [] and r.driver.counters["commands_sent"] == before
    assert r.driver.last_command is None


def test_commands_go_to_every_bus(rig, cycle):
    r = rig(n_buses=2)
    cmd = r.driver.send_velocity(0.2, 0.1)
    assert _decoded(r.sent(0)) == [cmd] and _decoded(r.sent(1)) == [cmd]
    r.driver.stop()
    assert _decoded(r.sent(0)) == [Command(0, 0)] == _decoded(r.sent(1))
    # the status arrives on both buses; it is read from the first, the second's copies ignored
    r.push(cycle(5), bus=0)
    r.push(cycle(5), bus=1)
    s = r.driver.poll()
    assert s.cycles == 1 and s.duplicates == len(cycle(5))


def test_configuration_commands_golden(rig):
    r = rig()
    d = r.driver
    expected = [
        (d.set_velocity_scale, 0.5, (10, 8)), (d.set_velocity_scale, 1.0, (10, 16)),
        (d.set_acceleration_scale, 0.25, (11, 4)), (d.set_turn_scale, 0.99, (12, 15)),
        (d.set_current_limit_scale, 1.0, (14, 256)), (d.set_gain_schedule, "tall", (13, 1)),
        (d.set_balance_lockout, True, (15, 1)), (d.set_balance_lockout, False, (15, 0)),
        (d.set_operational_mode, "balance", (16, 2)),
        (d.set_operational_mode, "power_down", (16, 3)),
    ]
    for method, arg, (cid, param) in expected:
        assert method(arg) == Command(0, 0, cid, param)
    assert _decoded(r.sent()) == [Command(0, 0, c, p) for _, _, (c, p) in expected]
    for method, arg in [(d.set_velocity_scale, 1.5), (d.set_turn_scale, math.nan),
                        (d.set_gain_schedule, "huge"), (d.set_operational_mode, "disabled"),
                        (d.set_operational_mode, "fly")]:
        with pytest.raises(CommandRangeError):
            method(arg)
    assert r.sent() == []
    d.shutdown()
    (m,) = r.sent()
    assert m.arbitration_id == ids.SHUTDOWN and bytes(m.data) == bytes(8)


# --- counting ---------------------------------------------------------------------------------

def test_dropped_cycles_from_servo_frame_gaps_including_the_uint16_wrap(rig, cycle):
    r = rig()
    for servo in (10, 11, 14, 15):
        r.push(cycle(servo))
    s = r.driver.poll()
    assert s.cycles == 4 and s.dropped_cycles == 2
    r2 = rig()
    for servo in (65533, 65535, 0, 2):  # across the uint16 wrap: 65534 and 1 missing
        r2.push(cycle(servo))
    s = r2.driver.poll()
    assert s.cycles == 4 and s.dropped_cycles == 2 and s.servo_frames == 2
    # a counter that jumps backwards (base restarted) is a restart, not 65000 lost cycles
    r2.push(cycle(7))  # 3..6 lost
    s = r2.driver.poll()
    assert s.cycles == 5 and s.dropped_cycles == 6
    assert r2.driver.counters["counter_restarts"] == 0
    r2.push(cycle(3))
    s = r2.driver.poll()
    assert s.cycles == 6 and s.dropped_cycles == 6
    assert r2.driver.counters["counter_restarts"] == 1


def test_a_replayed_cycle_counts_as_duplicate_not_as_a_cycle(rig, cycle):
    r = rig()
    r.push(cycle(3))
    r.push(cycle(3))
    s = r.driver.poll()
    assert s.cycles == 1 and s.duplicates >= 1 and s.dropped_cycles == 0


def test_usb_channel_b_copies_are_ignored(rig, cycle):
    r = rig()
    for i, d in cycle(9):
        r.push([(i, d)], channel="A")
        r.push([(i, d)], channel="B")
    s = r.driver.poll()
    status_frames = [i for i, _ in cycle(9) if i != ids.UI_HEARTBEAT]  # 0x688 is not used
    assert s.cycles == 1 and s.duplicates == len(status_frames)


def test_bad_frames_unknown_ids_and_error_frames_are_counted(rig, cycle):
    r = rig()
    r.push(cycle(1))
    r.push([(ids.ATTITUDE, bytes(4))])                                 # wrong DLC
    r.push([(ids.POWER, bytes.fromhex("0009000000000000"))])           # mode 9: codec error
    r.push([(0x414, bytes.fromhex("AA40000000000000")), (0x123, bytes(8))])
    r.far[0].send(can.Message(arbitration_id=0x401, data=bytes(8), is_extended_id=True))
    r.far[0].send(can.Message(arbitration_id=0x040 | 0x004, data=bytes([0, 0x20, 0, 0, 0, 0, 0, 0]),
                              is_error_frame=True, channel="can0"))
    s = r.driver.poll()
    assert (s.bad_frames, s.unknown_frames, s.error_frames) == (2, 3, 1)
    assert "bus-off" in s.bus_error and "TX error-passive" in s.bus_error
    assert "can0" in s.bus_error
    assert s.mode == "tractor"  # the bad 0x406 did not replace the good one
    r.push(cycle(2))
    assert r.driver.poll().cycles == 2


def test_poll_is_bounded_per_call(rig, cycle):
    r = rig(max_frames_per_poll=4)
    r.push(cycle(1))  # 10 frames
    assert r.driver.poll().cycles == 0
    assert r.driver.poll().cycles == 0
    assert r.driver.poll().cycles == 1


# --- integrator reset -------------------------------------------------------------------------

def test_reset_integrators_falls_back_to_software_offsets(rig, cycle):
    r = rig()
    r.push(cycle(1, fore_aft_counts=50_000, yaw_counts=9_000, left_counts=7, right_counts=8))
    r.driver.poll()
    cmd = r.driver.reset_integrators()
    assert cmd == Command(0, 0, 50, 0x0F) and _decoded(r.sent()) == [cmd]
    assert r.driver.integrator_reset_pending
    servo = 2
    for _ in range(30):  # the RMP ignores the reset and keeps its counters (docs/protocol.md pitfall 7)
        r.clock.advance(0.01)
        r.push(cycle(servo, fore_aft_counts=50_000, yaw_counts=9_000, left_counts=7,
                     right_counts=8))
        servo += 1
        s = r.driver.poll()
    assert not r.driver.integrator_reset_pending
    assert r.driver.integrator_reset_result == "software"
    assert (s.fore_aft_m, s.yaw_rad, s.left_wheel_m, s.right_wheel_m) == (0.0, 0.0, 0.0, 0.0)
    assert (s.x_m, s.y_m, s.theta_rad) == (0.0, 0.0, 0.0)
    r.push(cycle(servo, fore_aft_counts=50_000 + 3321, yaw_counts=9_000, left_counts=7,
                 right_counts=8))
    s = r.driver.poll()
    assert s.fore_aft_m == pytest.approx(3321 / KD) and s.x_m == pytest.approx(3321 / KD)


def test_reset_integrators_accepts_a_hardware_reset(rig, cycle):
    r = rig()
    r.push(cycle(1, fore_aft_counts=50_000, yaw_counts=9_000))
    r.driver.poll()
    r.driver.reset_integrators()
    for servo in range(2, 40):
        r.clock.advance(0.01)
        r.push(cycle(servo, fore_aft_counts=0 if servo > 5 else 50_000, yaw_counts=0))
        s = r.driver.poll()
    assert r.driver.integrator_reset_result == "hardware"
    assert r.driver.offsets.counts == [0, 0, 0, 0]
    assert (s.x_m, s.y_m, s.theta_rad) == (0.0, 0.0, 0.0)  # the jump to 0 was not integrated


# --- waiting, errors, lifecycle ---------------------------------------------------------------

def test_wait_for_cycle_returns_a_cycle_or_times_out_on_the_clock(rig, cycle):
    r = rig()
    r.push(cycle(1))
    assert r.driver.wait_for_cycle(1.0).cycles == 1
    t0 = r.clock.now()
    with pytest.raises(TransportError, match="no complete status cycle from the RMP within 0.5"):
        r.driver.wait_for_cycle(0.5)
    assert r.clock.now() == pytest.approx(t0 + 0.5)


def test_wait_for_cycle_explains_a_ui_only_bus(rig):
    r = rig()
    r.push([(ids.SHUTDOWN, bytes.fromhex("00000000018A0000"))] * 3)
    with pytest.raises(TransportError, match="motor power is off"):
        r.driver.wait_for_cycle(0.05)


class BrokenBus(can.BusABC):
    """A hand-written fake bus whose send and/or receive fail."""

    def __init__(self, fail_send: bool = True, fail_recv: bool = False) -> None:
        self.channel_info = "broken"
        self.fail_send, self.fail_recv = fail_send, fail_recv
        super().__init__(channel="broken")

    def send(self, msg, timeout=None):
        if self.fail_send:
            raise can.CanOperationError("No buffer space available [Error Code 105]")

    def _recv_internal(self, timeout):
        if self.fail_recv:
            raise can.CanOperationError("Network is down")
        return None, False


def test_bus_errors_surface_as_transport_errors_with_the_cause(rig):
    broken = BrokenBus()
    a, b = make_link_pair()
    with RMPDriver([broken, a], clock=FakeClock()) as d:
        with pytest.raises(TransportError) as info:
            d.stop()
        assert isinstance(info.value.__cause__, can.CanOperationError)
        assert b.recv(0) is not None  # the healthy bus still got the stop command
    with RMPDriver(BrokenBus(fail_send=False, fail_recv=True), clock=FakeClock(),
                   owns_bus=True) as d:
        with pytest.raises(TransportError) as info:
            d.poll()
        assert isinstance(info.value.__cause__, can.CanOperationError)
    broken.shutdown()
    a.shutdown()
    b.shutdown()


def test_close_is_idempotent_and_owns_the_bus_only_when_told(cycle):
    a, b = make_link_pair()
    d = RMPDriver(a, clock=FakeClock())
    d.close()
    d.close()
    assert not a._is_shutdown
    with pytest.raises(TransportError):
        d.stop()
    with pytest.raises(TransportError):
        d.poll()
    with RMPDriver(a, clock=FakeClock(), owns_bus=True):
        pass
    assert a._is_shutdown
    b.shutdown()


def test_state_is_frozen_and_json_ready(rig, cycle):
    r = rig()
    r.push(cycle(1, status_word_1=0x0080 | 0x0001, status_word_2=0x0002))
    s = r.driver.poll()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.x_m = 1.0
    d = json.loads(json.dumps(s.to_dict()))
    assert d["faults"] == ["safety_shutdown_1", "estop_open_a"]
    assert set(d) == {f.name for f in dataclasses.fields(RMPState)}
    assert d["t_s"] == r.clock.now() and d["cycles"] == 1


def test_bad_driver_options_are_configuration_errors():
    a, b = make_link_pair()
    for kwargs in ({"stale_after_s": 0}, {"profile": "rmp9000"}, {"max_frames_per_poll": 0}):
        with pytest.raises(ConfigurationError):
            RMPDriver(a, **kwargs)
    with pytest.raises(ConfigurationError):
        RMPDriver([])
    with pytest.raises(ConfigurationError):
        MotionLimits(max_linear_mps=math.nan)
    a.shutdown()
    b.shutdown()


def test_rmp100_profile_scales(rig, cycle):
    from rmp_can.units import RMP100
    r = rig(profile="rmp100", limits=MotionLimits.protocol("rmp100"))
    r.push(cycle(1, left_mps=0.5, right_mps=0.5, profile=RMP100))
    assert r.driver.poll().linear_mps == pytest.approx(0.5, abs=1 / 401)
    assert r.driver.send_velocity(1.0, 0.0).velocity_counts == 401


# --- how the driver reaches a bus, and that it is a plain class ---------------------------

class RecvOnlyBus(can.BusABC):
    """A foreign bus known only by python-can's public API: ``recv`` serves the frames,
    the backend hook must never be called."""

    def __init__(self, frames) -> None:
        self.channel_info = "recv-only"
        self.waiting = to_messages(frames)
        self.recv_timeouts: list[float | None] = []
        super().__init__(channel="recv-only")

    def recv(self, timeout=None):
        self.recv_timeouts.append(timeout)
        return self.waiting.pop(0) if self.waiting else None

    def _recv_internal(self, timeout):
        raise AssertionError("the driver must read foreign buses through recv()")

    def send(self, msg, timeout=None):
        pass


def test_a_foreign_bus_is_read_through_recv_without_blocking(cycle):
    bus = RecvOnlyBus(cycle(1) + cycle(2))
    with RMPDriver(bus, clock=FakeClock(), owns_bus=True) as d:
        assert d.poll().cycles == 2
    assert bus.recv_timeouts and set(bus.recv_timeouts) == {0}


def test_the_driver_methods_can_be_patched_on_the_class():
    """Plain classes (no compiled extension types): mock.patch.object works on them."""
    from unittest import mock

    from rmp_can.status import StatusAssembler

    a, b = make_link_pair()
    sentinel = RMPState(cycles=42)
    with mock.patch.object(RMPDriver, "poll", return_value=sentinel) as poll, \
            mock.patch.object(StatusAssembler, "note_command") as note:
        d = RMPDriver(a, clock=FakeClock())
        assert d.poll() is sentinel
        d.stop()
    assert poll.call_count == 1 and note.call_count == 1
    assert RMPDriver(a, clock=FakeClock()).poll() is not sentinel
    a.shutdown()
    b.shutdown()
