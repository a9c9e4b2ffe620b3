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
