"""Cross-validated bandwidths on synthetic data with a known answer."""

import math

import numpy as np
import pytest

from aopi_hw.errors import TuningError
from aopi_hw.learning.tuning import (
    _CVProblem,
    _prepare,
    cv_error,
    heuristic_sigma_inv,
    tune_sigma_inv,
)


def smooth_data(n=400, seed=0, noise=0.05):
    """i.i.d. points, actions a smooth function of z plus noise."""
    rng = np.random.default_rng(seed)
    Z = np.column_stack([rng.uniform(0, 6, n), rng.uniform(-math.pi, math.pi, n), rng.uniform(-math.pi, math.pi, n)])
    A = np.column_stack([np.sin(Z[:, 0]), 0.8 * np.sin(Z[:, 1]) + 0.3 * np.cos(Z[:, 2])])
    return Z, A + noise * rng.normal(size=A.shape)


def correlated_runs(n_runs=12, n_per=60, seed=1):
    """Each run is a dense line through z-space with its own constant action offset."""
    rng = np.random.default_rng(seed)
    Z, A, G = [], [], []
    for r in range(n_runs):
        start = rng.uniform([0, -2.5, -2.5], [4, 2.5, 2.5])
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        t = np.linspace(0, 2.0, n_per)[:, None]
        z = start + t * direction
        bias = rng.normal(0, 0.4, size=2)
        a = np.column_stack([np.sin(z[:, 0]), np.cos(z[:, 1])]) + bias
        Z.append(z)
        A.append(a)
        G.append(np.full(n_per, r))
    return np.vstack(Z), np.vstack(A), np.concatenate(G)


def test_tuned_bandwidth_beats_too_small_and_too_large():
    Z, A = smooth_data()
    res = tune_sigma_inv(Z, A, scheme="loo")
    assert res.scheme == "loo" and res.n_evals >= 2
    assert res.cv_error == pytest.approx(cv_error(Z, A, res.sigma_inv, scheme="loo"), rel=1e-9)
    e_small = cv_error(Z, A, res.sigma_inv * 100.0, scheme="loo")  # kernels 10x narrower
    e_large = cv_error(Z, A, res.sigma_inv / 100.0, scheme="loo")  # kernels 10x wider
    assert e_small > 1.5 * res.cv_error
    assert e_large > 1.5 * res.cv_error
    # normalised error: well below "predict the mean" (1.0) and not below the noise floor
    noise_floor = 0.5 * (0.05**2 / A[:, 0].var() + 0.05**2 / A[:, 1].var())
    assert noise_floor * 0.8 < res.cv_error < 0.2
    assert res.cv_mse.shape == (2,)


def test_loeo_picks_wider_kernels_than_loo_on_correlated_runs():
    Z, A, G = correlated_runs()
    loo = tune_sigma_inv(Z, A, G, scheme="loo")
    loeo = tune_sigma_inv(Z, A, G, scheme="loeo")
    # geometric-mean bandwidth: a smaller sigma_inv means wider kernels
    assert np.prod(loeo.sigma_inv) < np.prod(loo.sigma_inv) / 10.0
    # LOO's choice looks better under LOO but generalises worse to unseen runs
    assert cv_error(Z, A, loeo.sigma_inv, G, scheme="loeo") < cv_error(Z, A, loo.sigma_inv, G, scheme="loeo")
    assert loo.cv_error < loeo.cv_error


def test_gradient_matches_finite_differences():
    Z, A, G = correlated_runs(n_runs=5, n_per=30)
    z, a, g = _prepare(Z, A, G, "loeo", True)
    problem = _CVProblem(z, a, g, True)
    s = np.array([0.7, 3.0, 1.5])
    _, grad, _ = problem.evaluate(s, with_grad=True)
    eps = 1e-6
    for k in range(3):
        step = np.exp(eps * np.eye(3)[k])
        fd = (problem.evaluate(s * step, False)[0] - problem.evaluate(s / step, False)[0]) / (2 * eps)
        assert grad[k] == pytest.approx(fd, rel=1e-5, abs=1e-9)


def test_loeo_masks_the_whole_run():
    # Two identical-looking runs with opposite actions: leaving one run out predicts the other.
    Z = np.array([[1.0, 0.0, 0.0], [1.1, 0.0, 0.0], [1.0, 0.0, 0.0], [1.1, 0.0, 0.0]])
    A = np.array([[1.0, 1.0], [1.0, 1.0], [-1.0, -1.0], [-1.0, -1.0]])
    G = np.array([0, 0, 1, 1])
    e_loeo = cv_error(Z, A, [1.0, 1.0, 1.0], G, scheme="loeo")
    # every prediction is exactly the other run's action: error (2)^2 / (2 var) per component
    assert e_loeo == pytest.approx(2 * 4.0 / (2 * 1.0))
    assert cv_error(Z, A, [1.0, 1.0, 1.0], scheme="loo") < e_loeo


def test_heuristic_start_and_bounds():
    Z, A = smooth_data(100)
    s0 = heuristic_sigma_inv(Z)
    assert s0.shape == (3,) and np.all(s0 > 0)
    res = tune_sigma_inv(Z, A, scheme="loo", bounds=[(0.1, 0.2), (0.1, 0.2), (0.1, 0.2)], max_evals=5)
    assert np.all(res.sigma_inv >= 0.1 - 1e-12) and np.all(res.sigma_inv <= 0.2 + 1e-12)


def test_tuning_errors():
    Z, A = smooth_data(20)
    with pytest.raises(TuningError):
        tune_sigma_inv(Z, A)  # loeo needs groups
    with pytest.raises(TuningError):
        tune_sigma_inv(Z, A, np.zeros(20))  # a single execution
    with pytest.raises(TuningError):
        tune_sigma_inv(Z, A, scheme="kfold")
    with pytest.raises(TuningError):
        cv_error(Z, A, [1.0, 0.0, 1.0], scheme="loo")
    with pytest.raises(TuningError):
        tune_sigma_inv(Z[:2], A[:2], scheme="loo")


# --- the policy's tuning scheme: advice never moves the bandwidths --------------------------

def _mahalanobis_sq(q: np.ndarray, pts: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distances (M, N) between queries and points, angles wrapped."""
    d = q[:, None, :] - pts[None, :, :]
    d[..., 1:] = np.remainder(d[..., 1:] + math.pi, 2 * math.pi) - math.pi
    return np.einsum("mnk,k->mn", d * d, s)


@pytest.fixture(scope="module")
def demo_dataset(tmp_path_factory):
    """4 synthetic demonstrations and one policy execution, recorded on the emulator."""
    from aopi_hw.control.episode import run_episode
    from aopi_hw.control.session import open_sim
    from aopi_hw.control.sources import PolicySource
    from aopi_hw.experiment.evaluation import (
        EXECUTION_RULES,
        IDEAL_REALISM,
        demonstration_goals,
        record_synthetic_demonstrations,
    )
    from aopi_hw.learning.derive import derive_policy
    from aopi_hw.store.dataset import Dataset

    path = tmp_path_factory.mktemp("locality") / "d.db"
    with Dataset.open(path) as ds:
        record_synthetic_demonstrations(ds, demonstration_goals(7, 4), 7, realism=IDEAL_REALISM)
        policy = derive_policy(ds).policy
        with open_sim(seed=99) as s:
            ep = run_episode(s, PolicySource(policy), (3.0, -2.0, -1.0), dataset=ds,
                             teacher="policy", rules=EXECUTION_RULES)
    return path, ep.run_id


def test_contradictory_advice_leaves_far_predictions_unchanged(demo_dataset, tmp_path):
    """Three contradictory pieces of advice on one segment (stop / turn cw / turn ccw):
    the bandwidths do not move, and wherever the demonstrations are while every advice point
    is >= 3.5 Mahalanobis units away, predictions change by less than the stated tolerance
    (0.01 m/s and 0.01 rad/s) -- below the analytic bound n_advice * exp(-3.5**2) * action
    range."""
    import shutil

    from aopi_hw.advise.core import Advising, Selection
    from aopi_hw.learning.derive import derive_policy
    from aopi_hw.learning.tuning import LEGACY_SCHEME
    from aopi_hw.store.dataset import Dataset

    path = tmp_path / "d.db"
    shutil.copy(demo_dataset[0], path)
    run_id = demo_dataset[1]
    with Dataset.open(path, create=False) as ds:
        before = derive_policy(ds)
        legacy_before = derive_policy(ds, scheme=LEGACY_SCHEME).policy.sigma_inv
        z_demo, a_demo, _ = ds.training_set()
        advising = Advising(ds, advisor="adversary", sigma_inv=before.policy.sigma_inv)
        ex = advising.load(run_id)
        seg = Selection(30, min(90, len(ex)))
        for op, param in ((8, None), (2, "cw"), (2, "ccw")):
            advising.commit(ex, op, param, seg)
        after = derive_policy(ds)
        legacy_after = derive_policy(ds, scheme=LEGACY_SCHEME).policy.sigma_inv
        z_all, a_all, g_all = ds.training_set()
    s = before.policy.sigma_inv
    np.testing.assert_array_equal(after.policy.sigma_inv, s)       # advice never tunes
    assert after.tuning is before.tuning                            # cached: not even re-run
    assert not np.allclose(legacy_after, legacy_before), "the old scheme lets advice move them"
    adv = z_all[g_all < 0]
    assert len(adv) == 3 * len(seg)
    far = _mahalanobis_sq(z_demo, adv, s).min(axis=1) >= 3.5 ** 2  # from every advice point
    assert far.sum() > 0.5 * len(z_demo), "most of the demonstrations are far from the segment"
    p0 = before.policy.predict_batch(z_demo[far])
    p1 = after.policy.predict_batch(z_demo[far])
    change = np.abs(p1 - p0).max(axis=0)
    bound = len(adv) * math.exp(-3.5 ** 2) * (a_all.max(axis=0) - a_all.min(axis=0))
    assert np.all(change <= bound + 1e-12), (change, bound)
    assert np.all(bound <= 0.01) and np.all(change <= 0.01)
    # and where the advice is, the policy did change
    near = before.policy.predict_batch(adv) - after.policy.predict_batch(adv)
    assert np.abs(near).max() > 0.1


def test_scheme_tunes_on_demonstrations_only_within_the_bounds():
    from aopi_hw.learning.tuning import (
        DEFAULT_SCHEME,
        WIDTH_BOUNDS,
        TuningScheme,
        tune_dataset,
        widths,
    )

    Z, A, G = correlated_runs()
    G = G + 1                                       # demonstration groups are > 0
    rng = np.random.default_rng(3)
    junk_z = rng.uniform([0, -3, -3], [4, 3, 3], size=(300, 3))
    junk_a = rng.normal(0, 5, size=(300, 2))        # advice that contradicts everything
    Zx, Ax = np.vstack([Z, junk_z]), np.vstack([A, junk_a])
    Gx = np.concatenate([G, -(1 + np.arange(300) // 30)])
    r1 = tune_dataset(Z, A, G, use_cache=False)
    r2 = tune_dataset(Zx, Ax, Gx, use_cache=False)
    np.testing.assert_allclose(r2.sigma_inv, r1.sigma_inv)
    h = widths(r1.sigma_inv)
    for k, (lo, hi) in enumerate(WIDTH_BOUNDS):
        assert lo * (1 - 1e-9) <= h[k] <= hi * (1 + 1e-9)
    r3 = tune_dataset(Zx, Ax, Gx, TuningScheme(targets="all"), use_cache=False)
    assert not np.allclose(r3.sigma_inv, r1.sigma_inv)
    assert DEFAULT_SCHEME.targets == "demonstrations"


def test_target_subsampling_keeps_the_gradient_exact():
    Z, A, G = correlated_runs(n_runs=6, n_per=40)
    z, a, g = _prepare(Z, A, G, "loeo", True)
    problem = _CVProblem(z, a, g, True, stride=7)
    assert problem.t.size == math.ceil(len(z) / 7)
    s = np.array([0.7, 3.0, 1.5])
    _, grad, _ = problem.evaluate(s, with_grad=True)
    eps = 1e-6
    for k in range(3):
        step = np.exp(eps * np.eye(3)[k])
        fd = (problem.evaluate(s * step, False)[0] - problem.evaluate(s / step, False)[0]) / (2 * eps)
        assert grad[k] == pytest.approx(fd, rel=1e-5, abs=1e-9)
    # every target is still predicted without its own run
    full = _CVProblem(z, a, g, True)
    e_sub = cv_error(Z, A, s, G, max_targets=len(z) // 7 + 1)
    assert e_sub == pytest.approx(problem.evaluate(s, False)[0])
    assert abs(e_sub - full.evaluate(s, False)[0]) < 0.5 * full.evaluate(s, False)[0]


def test_threads_give_the_same_bandwidths_bit_for_bit():
    """workers > 1 shares the row blocks on a thread pool (off by default: it loses here);
    the blocks are summed in order, so the result does not depend on it."""
    Z, A, G = correlated_runs()
    one = tune_sigma_inv(Z, A, G, scheme="loeo", workers=1, grid=2,
                         bounds=[(0.1, 50.0), (0.1, 50.0), (0.1, 50.0)])
    two = tune_sigma_inv(Z, A, G, scheme="loeo", workers=3, grid=2,
                         bounds=[(0.1, 50.0), (0.1, 50.0), (0.1, 50.0)])
    assert np.array_equal(one.sigma_inv, two.sigma_inv)
    assert one.cv_error == two.cv_error and one.n_evals == two.n_evals
