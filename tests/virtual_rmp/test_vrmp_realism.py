"""Realism: the true pose departs from what the wheels (and the encoders) say, by the stated
amounts; seeded; the default stays bit for bit what it was."""

import hashlib
import math
import statistics

import pytest

from rmp_can import ids
from virtual_rmp.params import Realism


def drive(host_factory, linear, yaw, seconds, **kw):
    """Drive, then come to rest; ``(host, rolled_m, encoder_yaw_rad, truth, driving_s)``:
    the wheels' rolling distance (the fore/aft integrator counts travel relative to the body,
    so its pitch term is added back), and how long either wheel rolled above 0.05 m/s."""
    h = host_factory(**kw)
    driving = []

    def note(hh):
        d = hh.node.dynamics                       # the axle's rolling speed (the truth side)
        half = d.params.track_m / 2
        driving.append(max(abs(d.v - half * d.wz), abs(d.v + half * d.wz)) > 0.05)

    h.run(seconds, linear, yaw, each=note)
    h.run(3.0, 0.0, 0.0, each=note)
    bd = h.latest[ids.BODY_DISPLACEMENT]
    rolled = bd.fore_aft_m + h.node.params.wheel_radius_m * h.latest[ids.ATTITUDE].pitch_rad
    return h, rolled, bd.yaw_rad, h.node.ground_truth, 0.01 * sum(driving)


def transcript_digest(host_factory, realism):
    h = host_factory(seed=4, realism=realism)
    h.run(3.0, 0.6, 0.3)
    h.run(2.0, -0.3, -0.5)
    blob = b"".join(m.arbitration_id.to_bytes(2, "big") + bytes(m.data) for m in h.frames)
    return hashlib.sha256(blob + repr(tuple(h.node.ground_truth)).encode()).hexdigest()


#: the default emulator's frames and ground truth for a fixed run: the default Realism must
#: stay bit-identical to no Realism, and the whole transcript the same on every CPU (the
#: LAPACK-derived design is rounded once: virtual_rmp.dynamics.DERIVED_DIGITS). CI checks
#: this digest under several OpenBLAS kernels and numpy SIMD settings (make test-determinism).
#: It changes only when the emulator's behaviour does: then regenerate it, and say why.
DEFAULT_DIGEST = "614dc1e03d9667bc168ef67d1f9227259d5664d9ce88449d3e57594d93ebcb12"


def test_default_is_bit_identical(host_factory):
    plain = transcript_digest(host_factory, None)
    assert transcript_digest(host_factory, Realism()) == plain
    assert plain == DEFAULT_DIGEST


def test_slip_fraction_odometry_over_reads_distance(host_factory):
    h, fa, yaw, gt, _ = drive(host_factory, 0.5, 0.0, 8.0, realism=Realism(slip_fraction=0.02))
    assert fa > 3.5
    assert gt.x_m / fa == pytest.approx(0.98, abs=2e-4)      # the stated 2 %
    assert gt.theta_rad == pytest.approx(0.0, abs=1e-9) and yaw == pytest.approx(0.0, abs=1e-6)


def test_turn_slip_fraction_the_body_turns_less(host_factory):
    h, fa, yaw, gt, _ = drive(host_factory, 0.0, 0.6, 6.0,
                              realism=Realism(turn_slip_fraction=0.05))
    assert yaw > 3.0
    assert gt.theta_rad / yaw == pytest.approx(0.95, abs=1e-4)
    assert math.hypot(gt.x_m, gt.y_m) < 1e-6                   # turned on the spot


def test_gyro_reads_the_true_turn_rate(host_factory):
    h = host_factory(realism=Realism(turn_slip_fraction=0.1))
    h.run(4.0, 0.0, 0.5)
    ws = h.latest[ids.WHEEL_SPEEDS]
    wheels = (ws.right_wheel_mps - ws.left_wheel_mps) / h.profile.track_m
    assert wheels == pytest.approx(0.5, abs=0.01)
    assert ws.yaw_rate_radps == pytest.approx(0.9 * wheels, abs=0.005)
    assert h.node.ground_truth.yaw_rate_radps == pytest.approx(0.45, abs=0.005)


def test_yaw_drift_only_while_driving(host_factory):
    h, fa, yaw, gt, driving_s = drive(host_factory, 0.5, 0.0, 10.0,
                                      realism=Realism(yaw_drift_radps=0.01))
    assert yaw == pytest.approx(0.0, abs=1e-6)                 # the encoders see no turn
    assert 10.0 < driving_s < 11.0
    assert gt.theta_rad == pytest.approx(0.01 * driving_s, abs=0.0002)   # 0.01 rad/s driving
    assert abs(gt.y_m) > 0.1                                   # and the path curved
    still = host_factory(realism=Realism(yaw_drift_radps=0.01))
    still.run(5.0, 0.0, 0.0)
    assert still.node.ground_truth.theta_rad == 0.0


def test_slip_noise_random_walk_matches_its_statistics(host_factory):
    """Per 10 ms each wheel loses an extra N(0, s) of its travel d: the heading error after
    N blocks has std sqrt(N) * d * s * sqrt(2) / track, the distance error sqrt(N/2) * d * s."""
    s, v, seconds = 0.05, 0.5, 6.0
    dth, dd = [], []
    for seed in range(16):
        h, fa, yaw, gt, _ = drive(host_factory, v, 0.0, seconds, seed=seed,
                                  realism=Realism(slip_noise=s))
        dth.append(gt.theta_rad - yaw)
        dd.append(math.hypot(gt.x_m, gt.y_m) - fa)
    n, d, track = seconds * 100, v * 0.01, h.profile.track_m
    want_th = math.sqrt(n) * d * s * math.sqrt(2) / track
    want_d = math.sqrt(n / 2) * d * s
    assert 0.5 * want_th < statistics.pstdev(dth) < 1.6 * want_th
    assert 0.5 * want_d < statistics.pstdev(dd) < 1.6 * want_d
    assert abs(statistics.mean(dth)) < 2 * want_th / 4 + 1e-3  # no bias


def test_realism_is_seeded(host_factory):
    rz = Realism.indoor()

    def truth(seed):
        return tuple(drive(host_factory, 0.6, 0.3, 3.0, seed=seed, realism=rz)[3])

    assert truth(3) == truth(3) and truth(3) != truth(4)


def test_realism_validation():
    for bad in (dict(slip_fraction=-0.1), dict(slip_noise=float("nan")),
                dict(turn_slip_fraction=0.9), dict(yaw_drift_radps=True),
                dict(slip_fraction="0.1")):
        with pytest.raises(ValueError, match="Realism"):
            Realism(**bad)
    assert Realism().is_ideal and not Realism.indoor().is_ideal
    from rmp_can.link import make_link_pair
    from virtual_rmp.node import VirtualRMP
    a, b = make_link_pair()
    with pytest.raises(TypeError, match="Realism"):
        VirtualRMP(b, realism={"slip_fraction": 0.1})
    a.shutdown()
    b.shutdown()
