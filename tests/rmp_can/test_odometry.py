"""Pure dead reckoning: first-frame rule, modular deltas, midpoint heading, wrapping."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from rmp_can.angles import wrap as wrap_angle
from rmp_can.odometry import IntegratorOffsets, Odometry
from rmp_can.units import RMP200, wrap_int32

KD = RMP200.displacement_counts_per_m
KY = RMP200.yaw_counts_per_rad


@given(st.floats(-1e6, 1e6))
def test_wrap_angle_is_in_the_half_open_interval(theta):
    w = wrap_angle(theta)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(theta), abs_tol=1e-6)


def test_wrap_angle_maps_minus_pi_to_pi():
    assert wrap_angle(-math.pi) == math.pi and wrap_angle(math.pi) == math.pi


def test_first_reading_is_the_reference_then_straight_line():
    o = Odometry()
    o.update(1_000_000, 5_000)
    assert (o.x_m, o.y_m, o.theta_rad, o.updates) == (0.0, 0.0, 0.0, 0)
    o.update(1_000_000 + int(KD), 5_000)
    assert math.isclose(o.x_m, 1.0) and o.y_m == 0.0


def test_turning_in_place_wraps_theta_and_does_not_move():
    o = Odometry()
    o.update(0, 0)
    quarter = round(KY * math.pi / 2)
    for k in range(1, 4):
        o.update(0, k * quarter)
    assert (o.x_m, o.y_m) == (0.0, 0.0)
    assert math.isclose(o.theta_rad, -math.pi / 2, abs_tol=1e-4)  # 270 deg CCW = -90 deg


@given(st.integers(-(2**31), 2**31 - 1), st.integers(-(2**31), 2**31 - 1),
       st.lists(st.tuples(st.integers(-3000, 3000), st.integers(-500, 500)), max_size=30))
def test_pose_is_invariant_to_where_the_counters_start(fa0, yaw0, steps):
    """Counters starting anywhere (including just below a wrap) give the same pose."""
    a, b = Odometry(), Odometry()
    fa_a = yaw_a = 0
    a.update(0, 0)
    b.update(fa0, yaw0)
    for dfa, dyaw in steps:
        fa_a += dfa
        yaw_a += dyaw
        a.update(fa_a, yaw_a)
        b.update(wrap_int32(fa0 + fa_a), wrap_int32(yaw0 + yaw_a))
    assert (a.x_m, a.y_m, a.theta_rad) == (b.x_m, b.y_m, b.theta_rad)


def test_reset_restarts_at_zero_with_a_new_reference():
    o = Odometry()
    o.update(0, 0)
    o.update(5000, 100)
    o.reset()
    assert (o.x_m, o.y_m, o.theta_rad) == (0.0, 0.0, 0.0) and not o.has_reference
    o.update(9999, 9999)
    assert (o.x_m, o.y_m, o.theta_rad) == (0.0, 0.0, 0.0)


def test_integrator_offsets_resolve():
    per = (1 / KD, 1 / KD, 1 / KY, 1 / KD)
    off = IntegratorOffsets()
    assert off.resolve(0x0F, (3, -2, 1, 0), per) is True and off.counts == [0, 0, 0, 0]
    assert off.resolve(0x0F, (3, -2, 1, 40_000), per) is False
    assert off.counts == [3, -2, 1, 40_000]
    assert off.apply(3, 40_000 + 10) == 10
    off2 = IntegratorOffsets()
    assert off2.resolve(0x08, (10**6, 10**6, 10**6, 0), per) is True  # only fore/aft checked
