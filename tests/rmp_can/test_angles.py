"""rmp_can.angles against every angle wrapping it replaced (issue 17), bit for bit.

The old implementations are copied here verbatim (the ``_old_*`` functions) so the
comparison survives their deletion. Where two old variants differed, the tests below say
which behaviour the new helper keeps and why.
"""

from __future__ import annotations

import math
import struct
import warnings

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rmp_can import angles
from rmp_can.angles import TWO_PI, angle_diff, wrap, wrap_array, wrap_mod

PI = math.pi


# --- the replaced implementations, verbatim --------------------------------------------------

def _old_odometry_wrap_angle(theta_rad: float) -> float:  # rmp_can/odometry.py wrap_angle
    t = math.remainder(theta_rad, 2.0 * math.pi)
    return math.pi if t == -math.pi else t


def _old_policy_wrap_scalar(a: float) -> float:  # aopi_hw/learning/policy.py _wrap_scalar
    r = math.remainder(a, TWO_PI)  # in [-pi, pi]
    return r + TWO_PI if r <= -math.pi else r


def _old_policy_wrap_array(a: np.ndarray) -> np.ndarray:  # aopi_hw/learning/policy.py _wrap_array
    r = np.mod(a + math.pi, TWO_PI) - math.pi
    return np.where(r <= -math.pi, r + TWO_PI, r)


def _old_observation_wrap_angle(a):  # aopi_hw/learning/observation.py wrap_angle
    arr = np.asarray(a, dtype=float)
    r = np.mod(arr + math.pi, TWO_PI) - math.pi  # in [-pi, pi)
    r = np.where(r <= -math.pi, r + TWO_PI, r)
    if r.ndim == 0:
        return float(r)
    return r


def _old_observation_wrap_scalar(a: float) -> float:  # aopi_hw/learning/observation.py _wrap_scalar
    r = (a + math.pi) % TWO_PI - math.pi
    return r + TWO_PI if r <= -math.pi else r


def _old_sources_wrap(a: float) -> float:  # aopi_hw/control/sources.py _wrap
    return float(_old_observation_wrap_angle(a))


def _old_status_line_wrap(a: float) -> float:  # aopi_hw/teleop/status_line.py _wrap
    return math.remainder(a, 2.0 * math.pi) if math.isfinite(a) else a


def _old_run_wrapped(theta: float) -> float:  # aopi_hw/cli/run.py _wrapped
    return math.remainder(theta, 2.0 * math.pi)


# --- inputs ----------------------------------------------------------------------------------

def _edges() -> list[float]:
    out = [0.0, -0.0, 5e-324, -5e-324, 1e-300, -1e-300, 1e-20, -1e-20, 1e-16, -1e-16,
           0.5, -0.5, 1.0, -1.0, 3.0, -3.0, 7.0, -7.0, 1e3, -1e3, 1e6, -1e6, 1e9, -1e9,
           1e15, -1e15, 1e17, -1e17, 1e300, -1e300, 1.7976931348623157e308,
           -1.7976931348623157e308]
    for k in range(-20, 21):
        for base in (PI, TWO_PI, PI / 2, PI / 4):
            v = k * base
            out += [v, math.nextafter(v, math.inf), math.nextafter(v, -math.inf)]
    out += [k * TWO_PI + PI for k in range(-10, 11)]
    out += [k * TWO_PI - PI for k in range(-10, 11)]
    out += [(2 * k + 1) * PI for k in (10**3, 10**6, 10**9, -10**3, -10**6, -10**9)]
    return out


EDGES = _edges()
RNG = np.random.default_rng(17)
RANDOM = np.concatenate([
    RNG.uniform(-4 * PI, 4 * PI, 20000),
    RNG.uniform(-1e6, 1e6, 5000),
    RNG.normal(0.0, 1.0, 5000),
    np.ldexp(RNG.uniform(-1.0, 1.0, 5000), RNG.integers(-60, 200, 5000)),
]).tolist()
VALUES = EDGES + RANDOM
NONFINITE = [math.nan, -math.nan, math.inf, -math.inf]


def _bits(x: float) -> bytes:
    """The IEEE bytes, except every nan is one nan (the sign of a nan carries nothing here)."""
    return b"nan" if math.isnan(x) else struct.pack("<d", x)


def _same(a: float, b: float) -> bool:
    return _bits(a) == _bits(b)


# --- bit identity with the algorithms the tick ran -------------------------------------------

@pytest.mark.parametrize("old", [_old_odometry_wrap_angle, _old_policy_wrap_scalar])
def test_wrap_is_the_old_remainder_wraps_bit_for_bit(old) -> None:
    bad = [v for v in VALUES if not _same(wrap(v), old(v))]
    assert not bad, bad[:5]
    assert _same(wrap(math.nan), old(math.nan))


@pytest.mark.parametrize("old", [_old_observation_wrap_scalar, _old_sources_wrap])
def test_wrap_mod_is_the_old_mod_wraps_bit_for_bit(old) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # numpy: inf mod -> invalid value
        bad = [v for v in VALUES + NONFINITE if not _same(wrap_mod(v), old(v))]
    assert not bad, bad[:5]


def test_wrap_array_is_the_old_array_wraps_bit_for_bit() -> None:
    a = np.array(VALUES + [math.nan])
    new = wrap_array(a)
    assert new.dtype == np.float64 and new.shape == a.shape
    for old in (_old_policy_wrap_array(a), _old_observation_wrap_angle(a)):
        assert np.array_equal(new.view(np.uint64)[:-1], old.view(np.uint64)[:-1])
        assert math.isnan(old[-1]) and math.isnan(new[-1])
    # a column of a 2-d array (the policy wraps z[:, k]) and a scalar (0-d)
    z = a[:-1].reshape(-1, 1).repeat(3, axis=1)
    assert np.array_equal(wrap_array(z[:, 1]).view(np.uint64),
                          _old_policy_wrap_array(z[:, 1]).view(np.uint64))
    assert wrap_array(1.0).shape == () and float(wrap_array(-PI)) == PI


def test_wrap_mod_and_wrap_array_agree_bit_for_bit() -> None:
    """What observe == observe_batch rests on: Python's float % and np.mod round alike."""
    arr = wrap_array(np.array(VALUES))
    bad = [v for v, w in zip(VALUES, arr.tolist(), strict=True) if not _same(wrap_mod(v), w)]
    assert not bad, bad[:5]


@given(st.floats(allow_nan=False, allow_infinity=False))
def test_wrap_mod_and_wrap_array_agree_on_any_float(a: float) -> None:
    assert _same(wrap_mod(a), float(wrap_array(a)))


@given(st.floats(allow_nan=False, allow_infinity=False), st.floats(-1e6, 1e6))
def test_angle_diff_is_the_observations_heading_error(a: float, b: float) -> None:
    assert _same(angle_diff(a, b), _old_observation_wrap_scalar(a - b))


# --- the interval and the edge cases ---------------------------------------------------------

@pytest.mark.parametrize("f", [wrap, wrap_mod])
def test_the_interval_is_minus_pi_open_pi_closed(f) -> None:
    assert f(PI) == PI and f(-PI) == PI
    assert f(TWO_PI) == 0.0 and f(-TWO_PI) == 0.0 and f(3 * PI) == PI
    for v in VALUES:
        w = f(v)
        assert -PI < w <= PI, (v, w)


def test_wrap_is_exact_wrap_mod_rounds() -> None:
    """The one place the two algorithms differ: the ``+ pi`` of the mod form rounds."""
    assert wrap(1e-20) == 1e-20 and wrap_mod(1e-20) == 0.0
    assert math.copysign(1.0, wrap(-0.0)) == -1.0
    assert math.copysign(1.0, wrap_mod(-0.0)) == 1.0
    inside = [v for v in VALUES if -PI < v <= PI]
    assert all(_same(wrap(v), v) for v in inside)          # exact: the identity on (-pi, pi]
    assert not all(_same(wrap_mod(v), v) for v in inside)  # mod: not quite
    # but never by more than an ulp of |a| + pi (a few ulps of the result)
    for v in VALUES:
        d = abs(wrap(v) - wrap_mod(v))
        assert d <= 2 * math.ulp(abs(v) + PI) or abs(d - TWO_PI) <= 2 * math.ulp(abs(v) + PI), v


def test_wrap_is_idempotent_and_absorbs_the_mod_form() -> None:
    """The policy wraps its (already wrapped) query with wrap: a no-op on observations."""
    for v in VALUES:
        w = wrap_mod(v)
        assert _same(wrap(w), w)
        assert _same(wrap(wrap(v)), wrap(v))


@pytest.mark.parametrize("f", [wrap, wrap_mod, angles.wrap_array])
def test_non_finite_gives_nan(f) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for v in NONFINITE:
            assert math.isnan(float(f(v)))


def test_the_display_wraps_are_reconciled_to_the_convention() -> None:
    """status_line._wrap and cli.run._wrapped were bare math.remainder: [-pi, pi], and the
    status line passed +-inf through. They now use wrap: the same value everywhere except
    -pi (shown as +pi, as everywhere else) and +-inf (shown as nan)."""
    for v in VALUES:
        for old in (_old_status_line_wrap, _old_run_wrapped):
            o = old(v)
            assert _same(wrap(v), PI if o == -PI else o)
    assert _old_run_wrapped(-PI) == -PI and wrap(-PI) == PI
    assert _old_status_line_wrap(math.inf) == math.inf and math.isnan(wrap(math.inf))


def test_the_old_names_are_the_new_helpers() -> None:
    """One name per algorithm (issue 27): ``wrap`` (exact) and ``wrap_mod``/``wrap_array``
    (modulo), imported from rmp_can.angles; no module re-exports one as ``wrap_angle``."""
    from aopi_hw.control import sources
    from aopi_hw.learning import observation, policy, tuning
    from rmp_can import odometry

    assert odometry.wrap is wrap
    assert policy.wrap is wrap and policy.wrap_array is wrap_array
    assert observation.wrap_mod is wrap_mod and sources.wrap_mod is wrap_mod
    assert observation.wrap_array is wrap_array and tuning.wrap_array is wrap_array
    # the two old _wrap_scalar (policy: remainder; observation: mod) are gone by that name,
    # and so are the two wrap_angle (odometry: exact; observation: modulo)
    assert not hasattr(policy, "_wrap_scalar") and not hasattr(observation, "_wrap_scalar")
    assert not hasattr(odometry, "wrap_angle") and not hasattr(observation, "wrap_angle")
