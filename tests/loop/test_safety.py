"""Every safety rule, tested alone (the layer is pure)."""

import math

import pytest

from aopi_hw.control.safety import RobotCondition, SafetyLayer
from rmp_can.limits import MotionLimits

OK = RobotCondition(stale=False)


def test_clamps_to_velocity_limits_after_ramping():
    s = SafetyLayer(MotionLimits(1.0, 1.5, 100.0, 100.0), period_s=0.1)
    d = s.filter(5.0, -9.0, OK)
    assert (d.linear_mps, d.yaw_rate_radps) == (1.0, -1.5) and d.limited and not d.stopped


def test_acceleration_limit_per_tick():
    s = SafetyLayer(MotionLimits(2.0, 2.0, 1.5, 3.0), period_s=0.1)
    d1 = s.filter(1.0, 1.0, OK)
    assert d1.linear_mps == pytest.approx(0.15) and d1.yaw_rate_radps == pytest.approx(0.3)
    d2 = s.filter(1.0, 1.0, OK, dt_s=0.2)  # a longer gap allows a larger step
    assert d2.linear_mps == pytest.approx(0.45)


@pytest.mark.parametrize("v,w", [(math.nan, 0.0), (0.0, math.inf), (-math.inf, math.nan)])
def test_non_finite_action_stops(v, w):
    s = SafetyLayer()
    s.filter(0.5, 0.0, OK)
    d = s.filter(v, w, OK)
    assert d.stopped and (d.linear_mps, d.yaw_rate_radps) == (0.0, 0.0) and d.reason == "non_finite_action"


@pytest.mark.parametrize("cond,reason", [
    (RobotCondition(stale=True), "stale_state"),
    (RobotCondition(stale=False, motors_enabled=False), "motors_disabled"),
    (RobotCondition(stale=False, estop=True), "estop"),
])
def test_bad_robot_condition_stops_at_once_bypassing_the_ramp(cond, reason):
    s = SafetyLayer(MotionLimits(1.0, 1.0, 0.1, 0.1), period_s=1 / 30)
    for _ in range(300):
        s.filter(1.0, 0.5, OK)
    assert s.last.linear_mps == pytest.approx(1.0)
    d = s.filter(1.0, 0.5, cond)
    assert d.stopped and d.linear_mps == 0.0 and d.yaw_rate_radps == 0.0 and d.reason == reason


def test_stop_request_stops_and_a_fault_beside_it_still_latches():
    d = SafetyLayer().filter(0.3, 0.0, RobotCondition(stale=False), stop_requested="SIGTERM")
    assert d.stopped and d.reason == "stop_requested:SIGTERM" and d.latched is None
    d = SafetyLayer().filter(0.3, 0.0, RobotCondition(stale=True), stop_requested="SIGTERM")
    assert d.stopped and d.reason == "stale_state" and d.latched is not None


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_limits_validate(bad):
    with pytest.raises(ValueError):
        MotionLimits(max_linear_mps=bad)


def test_one_clamp_for_the_safety_layer_the_driver_and_the_operators():
    """MotionLimits.clamp is the clamp of a velocity command: the safety layer's decision, the
    driver's wire command and the operators' clip agree at and beyond the limits."""
    import numpy as np

    from aopi_hw.learning.operators import clip_actions
    from rmp_can.driver import RMPDriver
    from rmp_can.link import make_link_pair

    lim = MotionLimits(0.8, 0.6, 100.0, 100.0)
    host, far = make_link_pair()
    drv = RMPDriver(host, limits=lim)
    try:
        for v, w in ((2.0, -3.0), (-0.9, 0.61), (0.3, -0.2), (0.8, -0.6)):
            want = lim.clamp(v, w)
            assert want == (max(-0.8, min(0.8, v)), max(-0.6, min(0.6, w)))
            s = SafetyLayer(lim, period_s=1.0)
            d = s.filter(v, w, OK)
            assert (d.linear_mps, d.yaw_rate_radps) == want
            np.testing.assert_array_equal(clip_actions(np.array([[v, w]]), lim)[0], want)
            cmd = drv.make_velocity_command(v, w)
            assert abs(cmd.velocity_counts) / drv.profile.velocity_cmd_counts_per_mps <= 0.8
            assert abs(cmd.turn_counts) / drv.profile.turn_cmd_counts_per_radps <= 0.6
    finally:
        drv.close()
        host.shutdown()
        far.shutdown()
