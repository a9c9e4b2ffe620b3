"""The LWL policy against a plain-loop oracle; tree vs brute; out-of-support behaviour."""

import math

import numpy as np
import pytest

from aopi_hw.errors import OutOfSupportError, PolicyError
from aopi_hw.learning.policy import ACTION_GRID, LWLPolicy, PolicyCache

TWO_PI = 2 * math.pi


def oracle(Z, A, s, z, wrap=True):
    """Eq. (1) written as obviously as possible (small data only)."""
    num = [0.0, 0.0]
    den = 0.0
    for zi, ai in zip(Z, A, strict=True):
        d2 = 0.0
        for k in range(3):
            d = zi[k] - z[k]
            if wrap and k in (1, 2):
                d = math.remainder(d, TWO_PI)  # nearest-angle difference in [-pi, pi]
            d2 += s[k] * d * d
        w = math.exp(-d2)
        den += w
        num[0] += w * ai[0]
        num[1] += w * ai[1]
    return [num[0] / den, num[1] / den]


def data(n, seed=0):
    rng = np.random.default_rng(seed)
    Z = np.column_stack([rng.uniform(0, 10, n), rng.uniform(-math.pi, math.pi, n), rng.uniform(-math.pi, math.pi, n)])
    A = np.column_stack([np.sin(Z[:, 0]) + 0.1 * rng.normal(size=n), np.cos(Z[:, 1]) + Z[:, 2]])
    return Z, A


@pytest.mark.parametrize("wrap", [True, False])
@pytest.mark.parametrize("method", ["brute", "tree"])
def test_matches_oracle(wrap, method):
    Z, A = data(60)
    s = np.array([0.8, 1.5, 0.6])
    pol = LWLPolicy(Z, A, s, wrap_angles=wrap, method=method)
    rng = np.random.default_rng(1)
    Q = Z[rng.integers(0, 60, 25)] + rng.normal(0, 0.3, (25, 3))
    # The tree path truncates within its stated bound: tree_tol * action range.
    atol = 1e-12 if method == "brute" else pol.tree_tol * float(np.ptp(A, axis=0).max()) + 1e-12
    for q in Q:
        want = oracle(Z, A, s, q, wrap)
        np.testing.assert_allclose(pol.predict_with_info(q).kernel_action, want, rtol=1e-10,
                                   atol=atol)
        # the action itself is the estimate rounded to the grid (exactly on it)
        a = pol.predict(q)
        np.testing.assert_allclose(a, want, rtol=1e-10, atol=atol + ACTION_GRID / 2)
        assert np.array_equal(a / ACTION_GRID, np.rint(a / ACTION_GRID))
    # batch and single queries sum alike but scale the queries differently: at most a grid
    # step apart (when an estimate lies on a rounding boundary)
    np.testing.assert_allclose(pol.predict_batch(Q), [pol.predict(q) for q in Q], rtol=0,
                               atol=ACTION_GRID + 1e-12)


def test_wrapping_matters_across_pi():
    # Data just below +pi; a query just above -pi is 0.02 rad away when wrapped.
    Z = np.array([[1.0, math.pi - 0.01, 0.0], [1.0, 0.0, 0.0]])
    A = np.array([[1.0, 0.0], [-1.0, 0.0]])
    q = [1.0, -math.pi + 0.01, 0.0]
    wrapped = LWLPolicy(Z, A, [1.0, 5.0, 1.0]).predict(q)
    plain = LWLPolicy(Z, A, [1.0, 5.0, 1.0], wrap_angles=False, fallback="kernel").predict(q)
    assert wrapped[0] > 0.99
    assert plain[0] < -0.99


def test_angles_outside_range_are_wrapped():
    Z, A = data(40)
    Zs = Z.copy()
    Zs[:, 1] += 4 * math.pi
    s = [1.0, 2.0, 2.0]
    q = np.array([5.0, 0.3, -0.2])
    np.testing.assert_allclose(LWLPolicy(Zs, A, s).predict(q), LWLPolicy(Z, A, s).predict(q + [0, 2 * TWO_PI, -TWO_PI]))


@pytest.mark.parametrize("wrap", [True, False])
@pytest.mark.parametrize("s", [[0.5, 2.0, 2.0], [5.0, 30.0, 10.0], [0.05, 0.2, 0.1]])
def test_tree_equals_brute_within_tolerance(wrap, s):
    Z, A = data(3000, seed=4)
    brute = LWLPolicy(Z, A, s, method="brute", wrap_angles=wrap, fallback="kernel")
    tree = LWLPolicy(Z, A, s, method="tree", wrap_angles=wrap, fallback="kernel")
    rng = np.random.default_rng(5)
    Q = np.column_stack([rng.uniform(-1, 11, 200), rng.uniform(-4, 4, 200), rng.uniform(-4, 4, 200)])
    bound = tree.tree_tol * (A.max(axis=0) - A.min(axis=0)) + 1e-12
    pb, pt = brute.predict_batch(Q), tree.predict_batch(Q)
    assert np.all(np.abs(pb - pt) <= bound)
    for q in Q[:20]:
        ib, it = brute.predict_with_info(q), tree.predict_with_info(q)
        assert np.all(np.abs(ib.action - it.action) <= bound)
        assert ib.out_of_support == it.out_of_support
        assert it.n_evaluated <= ib.n_evaluated


def test_auto_picks_by_size():
    Z, A = data(50)
    assert LWLPolicy(Z, A, [1, 1, 1]).method == "brute"
    assert LWLPolicy(Z, A, [1, 1, 1], method="tree").method == "tree"


def test_out_of_support_fallbacks():
    Z, A = data(50)
    A = A + 5.0  # no action is zero
    s = [1.0, 1.0, 1.0]
    far = [1e6, 0.0, 0.0]
    for method in ("brute", "tree"):
        info = LWLPolicy(Z, A, s, method=method).predict_with_info(far)
        assert info.out_of_support
        np.testing.assert_array_equal(info.action, [0.0, 0.0])
        assert np.all(np.isfinite(info.kernel_action))  # log-sum-exp: no 0/0
        nearest = int(np.argmax(Z[:, 0]))
        np.testing.assert_allclose(info.kernel_action, A[nearest])
        np.testing.assert_allclose(LWLPolicy(Z, A, s, method=method, fallback="nearest").predict(far), A[nearest])
        np.testing.assert_allclose(LWLPolicy(Z, A, s, method=method, fallback="kernel").predict(far), A[nearest])
        with pytest.raises(OutOfSupportError):
            LWLPolicy(Z, A, s, method=method, fallback="raise").predict(far)
        assert LWLPolicy(Z, A, s, method=method, fallback="raise").predict_with_info(far).out_of_support
    batch = LWLPolicy(Z, A, s, fallback="nearest").predict_batch(np.array([far, Z[0]]))
    np.testing.assert_allclose(batch[0], A[nearest])
    with pytest.raises(OutOfSupportError):
        LWLPolicy(Z, A, s, fallback="raise").predict_batch(np.array([far]))


def test_support_radius_boundary():
    Z = np.array([[0.0, 0.0, 0.0]])
    A = np.array([[1.0, 1.0]])
    pol = LWLPolicy(Z, A, [1.0, 1.0, 1.0], support_radius=3.0)
    inside = pol.predict_with_info([2.99, 0.0, 0.0])
    outside = pol.predict_with_info([3.01, 0.0, 0.0])
    assert not inside.out_of_support and outside.out_of_support
    np.testing.assert_allclose(inside.action, [1.0, 1.0])
    assert inside.nearest_distance == pytest.approx(2.99)


def test_in_support_diagnostics():
    Z, A = data(200)
    info = LWLPolicy(Z, A, [0.5, 1.0, 1.0]).predict_with_info(Z[3])
    assert not info.out_of_support
    assert 1.0 <= info.n_effective <= 200
    assert info.nearest_distance == pytest.approx(0.0, abs=1e-12)
    assert info.n_evaluated == 200


def test_empty_policy_stops():
    pol = LWLPolicy(np.zeros((0, 3)), np.zeros((0, 2)), [1, 1, 1])
    info = pol.predict_with_info([1.0, 0.0, 0.0])
    assert info.out_of_support and info.n_effective == 0.0
    np.testing.assert_array_equal(pol.predict([1.0, 0.0, 0.0]), [0.0, 0.0])
    np.testing.assert_array_equal(pol.predict_batch(np.zeros((2, 3))), np.zeros((2, 2)))


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(sigma_inv=[1, 1]),
        dict(sigma_inv=[1, -1, 1]),
        dict(sigma_inv=[1, float("nan"), 1]),
        dict(method="fast"),
        dict(fallback="nope"),
        dict(support_radius=0.0),
        dict(tree_tol=0.5),
    ],
)
def test_rejects_bad_construction(kwargs):
    Z, A = data(10)
    args = dict(sigma_inv=[1, 1, 1])
    args.update(kwargs)
    with pytest.raises(PolicyError):
        LWLPolicy(Z, A, **args)


def test_rejects_bad_data_and_queries():
    Z, A = data(10)
    with pytest.raises(PolicyError):
        LWLPolicy(Z, A[:5], [1, 1, 1])
    Zn = Z.copy()
    Zn[0, 0] = np.nan
    with pytest.raises(PolicyError):
        LWLPolicy(Zn, A, [1, 1, 1])
    pol = LWLPolicy(Z, A, [1, 1, 1])
    with pytest.raises(PolicyError):
        pol.predict([1.0, 2.0])
    with pytest.raises(PolicyError):
        pol.predict([1.0, np.inf, 0.0])
    with pytest.raises(PolicyError):
        pol.predict_batch(np.zeros((3, 2)))


def test_training_arrays_are_read_only():
    Z, A = data(10)
    pol = LWLPolicy(Z, A, [1, 1, 1])
    with pytest.raises(ValueError):
        pol.actions[0, 0] = 3.0
    Z[0, 0] = 99.0  # the policy copied its input
    assert pol.observations[0, 0] != 99.0


class FakeSource:
    def __init__(self):
        self.version = 0
        self.Z, self.A = data(30)

    def training_set(self):
        return self.Z, self.A, np.zeros(len(self.Z), dtype=np.int64)


def test_policy_cache_rebuilds_only_on_version_change():
    src = FakeSource()
    cache = PolicyCache(src, [1.0, 1.0, 1.0])
    p1 = cache.get()
    assert cache.get() is p1 and cache.n_builds == 1
    src.Z, src.A = data(40, seed=2)
    src.version += 1
    p2 = cache.get()
    assert p2 is not p1 and p2.n_points == 40 and cache.n_builds == 2
    cache.set_sigma_inv([2.0, 2.0, 2.0])
    assert cache.get().sigma_inv.tolist() == [2.0, 2.0, 2.0] and cache.n_builds == 3


def test_tree_equals_brute_at_the_angle_seam():
    Z, A = data(3000, seed=9)
    s = [4.0, 20.0, 20.0]
    brute = LWLPolicy(Z, A, s, method="brute", fallback="kernel")
    tree = LWLPolicy(Z, A, s, method="tree", fallback="kernel")
    rng = np.random.default_rng(10)
    seam = [-math.pi + 1e-3, math.pi - 1e-3, math.pi, -math.pi, 3 * math.pi]
    Q = np.column_stack([rng.uniform(0, 10, 100), rng.choice(seam, 100), rng.choice(seam, 100)])
    bound = tree.tree_tol * (A.max(axis=0) - A.min(axis=0)) + 1e-12
    assert np.all(np.abs(brute.predict_batch(Q) - tree.predict_batch(Q)) <= bound)


@pytest.mark.parametrize("margin", [0.3, 1.0, 3.0])
def test_trajectory_queries_equal_brute_force_within_the_tree_bound(margin):
    """A run's consecutive queries from a cached neighbourhood: nearest distance and
    out-of-support flag exact, actions within the tree path's bound of brute force, and
    far fewer ball queries than ticks."""
    Z, A = data(6000, seed=5)
    s = [3.0, 12.0, 1.5]
    tree = LWLPolicy(Z, A, s, method="tree", fallback="zero", support_radius=1.0)
    brute = LWLPolicy(Z, A, s, method="brute", fallback="zero", support_radius=1.0)
    rng = np.random.default_rng(1)
    # a wandering trajectory through and out of the data (angles cross the seam)
    steps = rng.normal(0, [0.03, 0.03, 0.03], size=(1500, 3))
    steps[700:760, 0] += 0.4                     # a jump far out of support and back
    steps[760:820, 0] -= 0.4
    traj = np.array([5.0, 3.0, -3.0]) + np.cumsum(steps, axis=0)
    tq = tree.along_trajectory(margin)
    bound = tree.tree_tol * (A.max(axis=0) - A.min(axis=0)) + 1e-12
    n_oos = 0
    for z in traj:
        a, oos = tq.predict_flagged(z)
        b, oos_b = brute.predict_flagged(z)
        assert oos == oos_b
        n_oos += oos
        assert np.all(np.abs(a - b) <= bound)
    assert 0 < n_oos < len(traj)
    assert tq.queries == len(traj) and tq.refills < len(traj) / 3


def test_policy_source_uses_one_trajectory_session_per_run():
    from aopi_hw.control.sources import PolicySource

    Z, A = data(25_000, seed=2)
    pol = LWLPolicy(Z, A, [1.0, 4.0, 1.0], fallback="kernel")
    assert pol.method == "tree"
    src = PolicySource(pol)
    src.start((0.0, 0.0, 0.0), 0.0)

    class Tick:
        observation = np.array([3.0, 0.5, 0.2])

    src.act(Tick())
    first = src._queries
    src.act(Tick())
    assert src._queries is first and first.queries == 2
    src.start((0.0, 0.0, 0.0), 0.0)
    src.act(Tick())
    assert src._queries is not first
