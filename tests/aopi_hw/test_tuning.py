"""Cross-validated bandwidths on synthetic data with a known answer."""

import math

import numpy as np
import pytest

from aopi_hw.errors import TuningError
from aopi_hw.tuning import _CVProblem, _prepare, cv_error, heuristic_sigma_inv, tune_sigma_inv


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
    problem = _CVProblem(z, a, g, True, np.float64)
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
