"""Command semantics: the 0.5 m/s round trip, yaw rate and heading, scales, saturation,
the lateral-acceleration limit."""

import math

import pytest

from rmp_can import codec, ids
from rmp_can.units import counter_delta32


def odometry_from_integrators(host, run):
    """Fore/aft distance and yaw (m, rad) from 0x404 over ``run``, modular deltas."""
    host.drain()
    first = codec.integrator_counts(host.latest[ids.BODY_DISPLACEMENT], host.profile)
    run()
    last = codec.integrator_counts(host.latest[ids.BODY_DISPLACEMENT], host.profile)
    return (counter_delta32(last[0], first[0]) / host.profile.displacement_counts_per_m,
            counter_delta32(last[1], first[1]) / host.profile.yaw_counts_per_rad)


@pytest.mark.parametrize("mode", ["balance", "tractor"])
def test_half_metre_per_second_round_trip(host_factory, mode):
    host = host_factory(mode=mode)
    host.run(4.0, 0.5)
    ws = host.latest[ids.WHEEL_SPEEDS]
    assert ws.left_wheel_mps == pytest.approx(0.5, abs=0.01)
    assert ws.right_wheel_mps == pytest.approx(0.5, abs=0.01)
    dist, yaw = odometry_from_integrators(host, lambda: host.run(2.0, 0.5))
    assert dist == pytest.approx(1.0, abs=0.02)         # 2 s at 0.5 m/s
    assert yaw == pytest.approx(0.0, abs=1e-3)
    gt = host.node.ground_truth
    assert gt.linear_mps == pytest.approx(0.5, abs=0.01)
    assert abs(gt.y_m) < 1e-6 and gt.x_m > 2.0


@pytest.mark.parametrize("mode", ["balance", "tractor"])
@pytest.mark.parametrize("yaw_rate", [0.5, -0.8])
def test_yaw_rate_turns_heading_ccw_positive(host_factory, mode, yaw_rate):
    host = host_factory(mode=mode)
    host.run(1.5, 0.0, yaw_rate)
    h0 = host.node.ground_truth.theta_rad
    _, yaw = odometry_from_integrators(host, lambda: host.run(2.0, 0.0, yaw_rate))
    turned = host.node.ground_truth.theta_rad - h0
    assert turned == pytest.approx(2.0 * yaw_rate, rel=0.02)
    assert yaw == pytest.approx(turned, rel=0.01)          # the yaw integrator agrees
    ws = host.latest[ids.WHEEL_SPEEDS]
    assert ws.yaw_rate_radps == pytest.approx(yaw_rate, rel=0.02)   # decoded CCW-positive
    assert (ws.right_wheel_mps - ws.left_wheel_mps) * yaw_rate > 0


def test_forward_and_left_turn_moves_into_positive_y(host):
    host.run(4.0, 0.5, 0.3)
    gt = host.node.ground_truth
    assert gt.y_m > 0.2 and gt.theta_rad > 0.5


def test_lateral_acceleration_limit_at_speed(host):
    host.run(5.0, 3.0, 2.0)          # 3 m/s, 2 rad/s asked: 6 m/s^2 > 0.5 g
    gt = host.node.ground_truth
    a_lat = host.profile.lateral_accel_limit_mps2
    assert gt.yaw_rate_radps == pytest.approx(a_lat / gt.linear_mps, rel=0.03)
    assert gt.yaw_rate_radps < 2.0


def test_velocity_and_turn_scales(host):
    host.send(codec.make_config_command("velocity_scale", 8))
    host.send(codec.make_config_command("turn_scale", 4))
    host.run(4.0, 1.0, 0.8)
    gt = host.node.ground_truth
    assert gt.linear_mps == pytest.approx(0.5, abs=0.01)
    assert gt.yaw_rate_radps == pytest.approx(0.2, abs=0.01)


def test_player_style_duplicated_scale_byte(host):
    host.send_raw(ids.COMMAND, bytes.fromhex("0000000000 0A0808".replace(" ", "")))  # Player: 0x0808 = 8
    host.node.step(0.01)
    assert host.node.firmware.settings.velocity_scale == 8


def test_acceleration_scale_slows_the_ramp(host_factory):
    fast, slow = host_factory(), host_factory()
    slow.send(codec.make_config_command("acceleration_scale", 4))
    fast.run(1.0, 1.0)
    slow.run(1.0, 1.0)
    assert slow.node.ground_truth.linear_mps < 0.6 * fast.node.ground_truth.linear_mps


def test_saturation_at_1176_counts(host):
    host.send_raw(ids.COMMAND, bytes.fromhex("1000000000000000"))   # 4096 counts
    for _ in range(700):
        host.send_raw(ids.COMMAND, bytes.fromhex("1000000000000000"))
        host.node.step(host.node.now_s + 0.01)
    host.drain()
    assert host.node.ground_truth.linear_mps == pytest.approx(1176 / 332, abs=0.02)


def test_reset_integrators_bitfield(host):
    host.run(2.0, 0.5, 0.3)
    host.send(codec.make_config_command("reset_integrators", 0x04 | 0x02))  # yaw + left
    host.node.step(host.node.now_s + 0.01)
    host.drain()
    wd, bd = host.latest[ids.WHEEL_DISPLACEMENT], host.latest[ids.BODY_DISPLACEMENT]
    assert abs(wd.left_wheel_m) < 0.01 and wd.right_wheel_m > 0.3
    assert abs(bd.yaw_rad) < 0.01 and bd.fore_aft_m > 0.3


def test_current_limit_scale_limits_torque(host_factory):
    full, weak = host_factory(mode="tractor"), host_factory(mode="tractor")
    weak.send(codec.make_config_command("current_limit_scale", 64))
    weak.run(0.02)
    assert weak.node.dynamics.torque_limit_nm == pytest.approx(29.0 / 4)
    weak.run(1.0, 3.0)
    full.run(1.0, 3.0)
    assert max(abs(weak.latest[ids.MOTOR_TORQUE].left_torque_nm), 0) <= 29.0 / 4 + 1e-3


def test_bad_command_frames_are_counted_not_fatal(host):
    host.send_raw(ids.COMMAND, bytes(5))
    host.node.step(0.01)
    assert host.node.firmware.bad_frames == 1
    assert math.isfinite(host.node.now_s)
