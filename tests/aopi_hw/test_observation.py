"""Observation geometry, angle wrapping and goal parsing."""

import math

import numpy as np
import pytest
from hypothesis import example as _example
from hypothesis import given
from hypothesis import given as _given
from hypothesis import strategies as _st
from hypothesis import strategies as st

from aopi_hw.errors import InvalidGoalError
from aopi_hw.learning.observation import (
    PAPER_GOAL_BOUNDS,
    Goal,
    observe,
    observe_batch,
    parse_goal,
    sample_goals,
)
from rmp_can.angles import wrap_array, wrap_mod

PI = math.pi


@pytest.mark.parametrize(
    "a, expected",
    [(0.0, 0.0), (0.5, 0.5), (PI, PI), (-PI, PI), (3 * PI, PI), (-3 * PI / 2, PI / 2), (2 * PI, 0.0), (7.0, 7.0 - 2 * PI)],
)
def test_wrap_mod_scalars(a: float, expected: float) -> None:
    """The modulo wrap the observation uses (rmp_can.angles.wrap_mod)."""
    out = wrap_mod(a)
    assert isinstance(out, float)
    assert out == pytest.approx(expected, abs=1e-12)


def test_wrap_array_vectorised() -> None:
    a = np.array([-PI, PI, 0.25, -4.0])
    np.testing.assert_allclose(wrap_array(a), [PI, PI, 0.25, -4.0 + 2 * PI], atol=1e-12)


@given(st.floats(min_value=-1e4, max_value=1e4, allow_nan=False))
def test_wrap_mod_range_and_equivalence(a: float) -> None:
    w = wrap_mod(a)
    assert -PI < w <= PI
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)


def test_observe_hand_values() -> None:
    z = observe([0.0, 0.0, 0.0], Goal(3.0, 4.0, PI / 2))
    np.testing.assert_allclose(z, [25.0, math.atan2(4, 3), PI / 2], atol=1e-12)
    # Facing away from the goal: bearing is pi (wrapped into (-pi, pi]).
    z = observe([0.0, 0.0, PI], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(z, [1.0, PI, PI], atol=1e-12)
    # Heading error wraps: thetag - theta = 3 - (-3) = 6 rad -> 6 - 2 pi.
    z = observe([1.0, 1.0, -3.0], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(z, [1.0, wrap_mod(PI / 2 + 3.0), 6.0 - 2 * PI], atol=1e-12)
    # CCW-positive: goal to the robot's left gives a positive bearing.
    assert observe([0.0, 0.0, 0.0], [0.0, 1.0, 0.0])[1] == pytest.approx(PI / 2)


def test_observe_at_goal_bearing_is_zero() -> None:
    z = observe([2.0, -1.0, 1.3], [2.0, -1.0, 0.3])
    np.testing.assert_allclose(z, [0.0, 0.0, -1.0], atol=1e-12)


def test_observe_batch_matches_single() -> None:
    rng = np.random.default_rng(3)
    poses = rng.uniform(-3, 3, size=(20, 3))
    goal = np.array([1.0, -2.0, 0.7])
    z = observe_batch(poses, goal)
    assert z.shape == (20, 3)
    for p, zi in zip(poses, z, strict=True):
        np.testing.assert_allclose(observe(p, goal), zi)


def test_observe_rejects_bad_shapes() -> None:
    with pytest.raises(ValueError):
        observe([0.0, 0.0], [1.0, 1.0, 0.0])
    with pytest.raises(InvalidGoalError):
        observe([0.0, 0.0, 0.0], [1.0, float("nan"), 0.0])


def test_parse_goal_ok() -> None:
    assert parse_goal("1.5, -2,0.25") == Goal(1.5, -2.0, 0.25)


@pytest.mark.parametrize("text", ["", "1,2", "1,2,3,4", "a,2,3", "1,,3", "nan,0,0", "0,inf,0", "0,0,-inf"])
def test_parse_goal_rejects(text: str) -> None:
    with pytest.raises(InvalidGoalError) as info:
        parse_goal(text)
    assert "goal" in str(info.value)


def test_goal_rejects_non_finite() -> None:
    with pytest.raises(InvalidGoalError):
        Goal(0.0, float("inf"), 0.0)


def test_sample_goals_bounds_and_determinism() -> None:
    g1 = sample_goals(np.random.default_rng(7), 500)
    g2 = sample_goals(np.random.default_rng(7), 500)
    np.testing.assert_array_equal(g1, g2)
    b = np.array(PAPER_GOAL_BOUNDS)
    assert np.all(g1 >= b[:, 0]) and np.all(g1 <= b[:, 1])
    assert g1.shape == (500, 3)


_f = _st.floats(-50, 50, allow_nan=False)


@_given(_st.tuples(_f, _f, _st.floats(-20, 20)), _st.tuples(_f, _f, _st.floats(-20, 20)))
@_example((18.0, 17.0, 0.0), (0.0, 1.5, 0.0))  # math.atan2 and np.arctan2 differ by an ulp here
def test_scalar_observe_equals_batch_bit_for_bit(pose, goal):
    from aopi_hw.learning.observation import observe, observe_batch
    a = observe(pose, goal)
    b = observe_batch(np.array([pose]), goal)[0]
    assert np.array_equal(a, b), (a, b)
