"""Balance mode: pitch transients, the lean before accelerating, upright under every command."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rmp_can import ids
from virtual_rmp.dynamics import Dynamics, design_balance_controller
from virtual_rmp.params import RMPParams


def test_lqr_closed_loop_is_stable():
    d = design_balance_controller(RMPParams())
    assert np.all(d.poles.real <= 1e-9)
    assert np.all(np.abs(np.linalg.eigvals(d.Ad + np.outer(d.Bd, -d.K[0]))) <= 1.0 + 1e-12)
    assert d.dt_s == 0.001


def test_lean_before_accelerating_and_pitch_transient(host):
    pitches, wheel = [], []

    def record(h):
        pitches.append(h.latest[ids.ATTITUDE].pitch_rad)
        wheel.append(h.latest[ids.WHEEL_SPEEDS].left_wheel_mps)

    host.run(3.0, 1.0, each=record)
    pitches = np.array(pitches)
    # leans forward (positive pitch) to accelerate; the wheels first roll back (non-minimum phase)
    assert pitches.max() > 0.05
    assert min(wheel[:30]) < -0.01
    # the transient decays: upright again once at speed
    assert abs(pitches[-1]) < 0.01
    # the speed lags the command (the ramp alone would reach 1 m/s at 0.67 s)
    assert host.frames and wheel[66] < 0.9
    # and braking pitches it backwards
    back = []
    host.run(3.0, 0.0, each=lambda h: back.append(h.latest[ids.ATTITUDE].pitch_rad))
    assert min(back) < -0.05


def test_block_stepping_matches_single_steps():
    a, b = Dynamics(), Dynamics()
    for d in (a, b):
        d.mode = "balance"
        d.set_targets(1.2, 0.4, 1.5)
    a.advance(2000)
    for _ in range(2000):
        b.advance(1)
    for x, y in zip(a.ground_truth, b.ground_truth, strict=True):
        assert x == pytest.approx(y, abs=1e-5)   # pose: midpoint rule over 10 ms vs 1 ms
    assert a.encoder_counts()[2] == pytest.approx(b.encoder_counts()[2], abs=2)


@settings(max_examples=12, deadline=None)
@given(v1=st.integers(-1176, 1176), v2=st.integers(-1176, 1176),
       t1=st.integers(-1024, 1024), accel=st.integers(1, 16))
def test_stays_upright_under_any_command(v1, v2, t1, accel):
    d = Dynamics()
    d.mode = "balance"
    worst = 0.0
    a = 1.5 * accel / 16
    for v, t, secs in ((v1, t1, 3.0), (v2, -t1, 3.0), (0, 0, 3.0 + 3.6 / a)):
        d.set_targets(v / 332.0, t / 446.9, a)
        for _ in range(int(secs * 100)):
            d.advance(10)
            worst = max(worst, abs(d.pitch_rad))
            assert abs(d.left_torque_nm) <= 29.0 + 1e-9
    assert worst < 0.35                       # 20 degrees
    assert abs(d.ground_truth.linear_mps) < 0.05


@pytest.mark.parametrize("v", [-3.5, -1.0, 1.0, 3.5])
def test_full_range_steps_grid(v):
    d = Dynamics()
    d.mode = "balance"
    d.set_targets(v, 0.0, 1.5)
    worst = 0.0
    for _ in range(600):
        d.advance(10)
        worst = max(worst, abs(d.pitch_rad))
    assert worst < 0.35
    assert d.ground_truth.linear_mps == pytest.approx(v, abs=0.01)


def test_tractor_mode_has_no_pitch(host_factory):
    h = host_factory(mode="tractor")
    h.run(2.0, 1.0)
    assert h.latest[ids.ATTITUDE].pitch_rad == 0.0
