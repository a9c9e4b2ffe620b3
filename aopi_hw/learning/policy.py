"""Locally weighted learning (LWL) policy: the paper's equation (1).

Given training observations ``z_i`` (N, 3) and actions ``a_i`` (N, 2), the action for a query
``z`` is the kernel-weighted average::

    a(z) = sum_i w_i a_i / sum_i w_i,   w_i = exp(-d_i**2),
    d_i**2 = sum_k sigma_inv[k] * delta_k(z_i, z)**2

with ``delta_0`` the plain difference of squared distances (m**2) and ``delta_1``, ``delta_2``
the differences of the two angles (rad), *wrapped* to (-pi, pi] when ``wrap_angles=True``
(the paper's plain Euclidean difference when ``False``). ``d_i`` is the Mahalanobis distance;
``sigma_inv`` has units 1/m**4, 1/rad**2, 1/rad**2.

Numerics: the weights are evaluated as ``exp(d_min**2 - d_i**2)`` (log-sum-exp), so the
largest weight is exactly 1 and there is never a 0/0 however far the query is from the data.

Out of support: when the nearest training point is farther than ``support_radius``
(Mahalanobis units, default 3.0, i.e. its unnormalised weight is below exp(-9) ~ 1.2e-4) the
prediction is flagged ``out_of_support`` and the returned action is the ``fallback``:
``"zero"`` (stop; the default), ``"nearest"`` (action of the nearest point), ``"kernel"`` (the
log-sum-exp estimate anyway) or ``"raise"`` (``predict`` raises
:class:`~aopi_hw.errors.OutOfSupportError`; ``predict_with_info`` still only reports).

Tree path: a :class:`scipy.spatial.cKDTree` over the scaled coordinates
``u_k = sqrt(sigma_inv[k]) * z_k``; the angle dimensions are periodic boxes of size
``2*pi*sqrt(sigma_inv[k])`` (cKDTree ``boxsize``; 0 = not periodic for dim 0). For a query we
find the nearest distance ``d_min`` and sum only over the points the tree returns within
``r**2 = d_min**2 + ln(N / tree_tol)``. Every omitted point then weighs less than
``tree_tol / N`` of the nearest one, so the result differs from brute force by at most
``tree_tol * (max_i a_i - min_i a_i)`` per action component (plus rounding).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, DTypeLike
from scipy.spatial import cKDTree

from aopi_hw.errors import OutOfSupportError, PolicyError
from rmp_can.angles import wrap, wrap_array

__all__ = [
    "ACTION_GRID",
    "ANGLE_DIMS",
    "AUTO_TREE_MIN_POINTS",
    "DEFAULT_SUPPORT_RADIUS",
    "DEFAULT_TREE_TOL",
    "LWLPolicy",
    "PolicyCache",
    "Predictor",
    "Prediction",
    "TrajectoryQueries",
    "TrainingSource",
    "per_dim_sq_diffs",
]

log = logging.getLogger(__name__)

TWO_PI = 2.0 * math.pi
#: Observation dimensions that are angles (rad) and wrap when ``wrap_angles=True``.
ANGLE_DIMS = (1, 2)
#: Default support radius in Mahalanobis units (nearest weight exp(-9) ~ 1.2e-4).
DEFAULT_SUPPORT_RADIUS = 3.0
#: Default relative truncation tolerance of the tree path (see module doc).
DEFAULT_TREE_TOL = 1e-9
#: ``method="auto"`` uses the tree from this many training points on. Measured with
#: ``tools/bench_policy.py`` data (CV-tuned bandwidths narrowed as N**(2/7)): per query, brute
#: 111 us vs tree 105 us at 10,000 points, 225 vs 158 us at 20,000, 248 vs 126 us at 30,000.
#: The crossover moves up when kernels are wider than CV would choose.
AUTO_TREE_MIN_POINTS = 20_000
#: :class:`TrajectoryQueries` builds its own tree for brute-force policies from this size on
#: (below it one brute-force query costs ~30 us, as little as the cached path).
TRAJECTORY_TREE_MIN_POINTS = 4_000
#: Rows per block in batch brute-force prediction (bounds temporary memory to ~8 MB).
_BLOCK_ELEMS = 1 << 20
#: Lowest relative log-weight evaluated: exp(-250) ~ 3e-109, so weights, their squares and
#: products stay far from the denormal range (which is ~20x slower to compute with).
#: The effect on a prediction is below N * 3e-109 relative.
_MIN_LOG_WEIGHT = -250.0
#: The grid (m/s, rad/s) the actions of :meth:`LWLPolicy.predict`, ``predict_flagged`` and
#: ``predict_batch`` are rounded to: 2**-20 ~ 9.5e-7, over 2,000 times finer than the
#: velocity and turn commands on the wire (1/332 m/s, 1/447 rad/s). The rounding is exact
#: (a power of two and ``rint``), and it absorbs the last-bit differences of libm's and
#: numpy's exp between CPUs (docs/learning.md, "Determinism"): actions that differ by
#: ~1e-16 land on the same grid point unless they straddle a rounding boundary (about one
#: query in 10**9). ``predict_with_info`` reports the unrounded estimate.
ACTION_GRID = 2.0**-20
_PER_GRID = 2.0**20


def _on_grid(a: np.ndarray) -> np.ndarray:
    """``a`` rounded to :data:`ACTION_GRID` (exact: scaling by powers of two and ``rint``)."""
    return np.rint(a * _PER_GRID) * ACTION_GRID

Method = Literal["auto", "brute", "tree"]
Fallback = Literal["zero", "nearest", "kernel", "raise"]
_FALLBACKS = ("zero", "nearest", "kernel", "raise")


@dataclass(frozen=True)
class Prediction:
    """One prediction with its diagnostics.

    ``action``: the action to use, (2,) ``[translational_mps, rotational_radps]`` (fallback
    applied when out of support). ``kernel_action``: the log-sum-exp LWL estimate itself.
    ``out_of_support``: nearest point farther than the support radius. ``n_effective``:
    Kish effective sample size ``(sum w)**2 / sum w**2`` in [1, N] (0 for an empty policy).
    ``nearest_distance``: Mahalanobis distance to the nearest point (inf when empty).
    ``n_evaluated``: number of points whose kernel was evaluated (N on the brute path).
    """

    action: np.ndarray
    kernel_action: np.ndarray
    out_of_support: bool
    n_effective: float
    nearest_distance: float
    n_evaluated: int


def per_dim_sq_diffs(
    zq: np.ndarray, z: np.ndarray, wrap_angles: bool = True, dtype: DTypeLike = np.float64
) -> np.ndarray:
    """Unscaled squared per-dimension differences, shape (3, M, N), between zq (M,3) and z (N,3).

    Angle dimensions use the wrapped difference when ``wrap_angles`` (inputs must already be
    wrapped to (-pi, pi]); ``d2 = sum_k sigma_inv[k] * out[k]`` is the squared Mahalanobis
    distance of the policy. ``dtype`` is the result's float type.
    """
    out: np.ndarray = np.empty((3, zq.shape[0], z.shape[0]), dtype=dtype)
    for k in range(3):
        d = np.subtract(zq[:, k, None], z[None, :, k], out=out[k])
        if wrap_angles and k in ANGLE_DIMS:
            np.abs(d, out=d)
            np.minimum(d, TWO_PI - d, out=d)
        np.multiply(d, d, out=d)
    return out


class LWLPolicy:
    """The LWL policy of eq. (1) over fixed training data (see the module doc).

    Parameters
    ----------
    observations: (N, 3) training observations ``[m**2, rad, rad]``; N >= 0.
    actions: (N, 2) training actions ``[mps, radps]``.
    sigma_inv: (3,) positive finite diagonal of Sigma^-1 (1/m**4, 1/rad**2, 1/rad**2).
    wrap_angles: wrap angle differences (True) or the paper's plain difference (False).
    method: ``"brute"``, ``"tree"`` or ``"auto"`` (tree from :data:`AUTO_TREE_MIN_POINTS`).
    fallback: action when out of support, see the module doc.
    support_radius: Mahalanobis radius (> 0) beyond which a query is out of support.
    tree_tol: relative truncation tolerance of the tree path, in (0, 1e-3].

    Instances are immutable after construction and safe to share between threads.
    """

    def __init__(
        self,
        observations: ArrayLike,
        actions: ArrayLike,
        sigma_inv: ArrayLike,
        *,
        wrap_angles: bool = True,
        method: Method = "auto",
        fallback: Fallback = "zero",
        support_radius: float = DEFAULT_SUPPORT_RADIUS,
        tree_tol: float = DEFAULT_TREE_TOL,
        leafsize: int = 16,
    ) -> None:
        z = np.array(observations, dtype=float, ndmin=2)
        a = np.array(actions, dtype=float, ndmin=2)
        if z.size == 0:
            z = z.reshape(0, 3)
        if a.size == 0:
            a = a.reshape(0, 2)
        if z.ndim != 2 or z.shape[1] != 3:
            raise PolicyError(f"observations must have shape (N, 3), got {z.shape}")
        if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] != z.shape[0]:
            raise PolicyError(f"actions must have shape ({z.shape[0]}, 2), got {a.shape}")
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(a))):
            raise PolicyError("observations and actions must be finite")
        s = np.array(sigma_inv, dtype=float)
        if s.shape != (3,) or not np.all(np.isfinite(s)) or np.any(s <= 0):
            raise PolicyError(f"sigma_inv must be 3 positive finite numbers, got {sigma_inv!r}")
        if method not in ("auto", "brute", "tree"):
            raise PolicyError(f"method must be 'auto', 'brute' or 'tree', got {method!r}")
        if fallback not in _FALLBACKS:
            raise PolicyError(f"fallback must be one of {_FALLBACKS}, got {fallback!r}")
        if not (math.isfinite(support_radius) and support_radius > 0):
            raise PolicyError(f"support_radius must be > 0, got {support_radius!r}")
        if not (0 < tree_tol <= 1e-3):
            raise PolicyError(f"tree_tol must be in (0, 1e-3], got {tree_tol!r}")

        if wrap_angles:
            z = z.copy()
            for k in ANGLE_DIMS:
                z[:, k] = wrap_array(z[:, k])
        self._z = z
        self._a = np.ascontiguousarray(a)
        self._a.setflags(write=False)
        self._z.setflags(write=False)
        self.sigma_inv: np.ndarray = s
        self.sigma_inv.setflags(write=False)
        self.wrap_angles = bool(wrap_angles)
        self.fallback: Fallback = fallback
        self.support_radius = float(support_radius)
        self.tree_tol = float(tree_tol)
        n = z.shape[0]
        self.method: Literal["brute", "tree"] = (
            ("tree" if n >= AUTO_TREE_MIN_POINTS else "brute") if method == "auto" else method
        )
        self._root_s = np.sqrt(s)
        # Periods of the scaled coordinates (0 = not periodic).
        self._period = np.zeros(3)
        if self.wrap_angles:
            for k in ANGLE_DIMS:
                self._period[k] = TWO_PI * self._root_s[k]
        u = z * self._root_s
        if self.wrap_angles:
            # Shift angles to [0, L) so the same coordinates serve the periodic cKDTree.
            for k in ANGLE_DIMS:
                col = np.mod(u[:, k] + math.pi * self._root_s[k], self._period[k])
                u[:, k] = np.where(col >= self._period[k], 0.0, col)
        self._tree: cKDTree | None = None
        if self.method == "tree" and n > 0:
            boxsize = self._period if self.wrap_angles else None
            # Reorder the data in the tree's leaf order so a ball's points are close together
            # in memory (gathering them is then cache-friendly), then build on that order.
            perm = cKDTree(u, leafsize=leafsize, boxsize=boxsize).indices
            u, self._z, self._a = u[perm], self._z[perm], self._a[perm]
            self._z.setflags(write=False)
            self._a.setflags(write=False)
            self._tree = cKDTree(u, leafsize=leafsize, boxsize=boxsize)
        # Contiguous scaled columns, and the actions as rows (2, N) for the kernel's sums.
        self._cols = tuple(np.ascontiguousarray(u[:, k]) for k in range(3))
        self._AT = np.ascontiguousarray(self._a.T)
        self._periodic = bool(self.wrap_angles)
        self._L1, self._L2 = float(self._period[1]), float(self._period[2])
        self._support_d2 = self.support_radius**2
        self._ln_trunc = math.log(max(n, 1) / self.tree_tol)
        self._zero = np.zeros(2)
        self._zero.setflags(write=False)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_dataset(cls, source: TrainingSource, sigma_inv: ArrayLike,
                     **kwargs: object) -> LWLPolicy:
        """Build from a store's current training set
        (``source.training_set() -> (Z, A, groups)``)."""
        z, a, _groups = source.training_set()
        return cls(z, a, sigma_inv, **kwargs)  # type: ignore[arg-type]

    @property
    def n_points(self) -> int:
        """Number of training points N."""
        return int(self._z.shape[0])

    @property
    def observations(self) -> np.ndarray:
        """Read-only training observations (N, 3), angles wrapped if ``wrap_angles``
        (in the tree's leaf order on the tree path)."""
        return self._z

    @property
    def actions(self) -> np.ndarray:
        """Read-only training actions (N, 2), row-aligned with :attr:`observations`."""
        return self._a

    # ------------------------------------------------------------------ queries
    def _scale_query(self, z: ArrayLike) -> tuple[float, float, float]:
        if isinstance(z, np.ndarray) and z.shape == (3,):
            q0, q1, q2 = z.tolist()
        else:
            arr = np.asarray(z, dtype=float)
            if arr.shape != (3,):
                raise PolicyError(f"a query observation must have shape (3,), got {arr.shape}")
            q0, q1, q2 = arr.tolist()
        if not (math.isfinite(q0) and math.isfinite(q1) and math.isfinite(q2)):
            raise PolicyError(f"a query observation must be finite, got {[q0, q1, q2]}")
        r = self._root_s
        if self.wrap_angles:
            q1 = (wrap(q1) + math.pi) * r[1]  # exact: the identity on a wrapped observation
            q2 = (wrap(q2) + math.pi) * r[2]
            # wrap_scalar's (-pi, pi] maps to (0, L]; the tree wants [0, L).
            if q1 >= self._period[1]:
                q1 = 0.0
            if q2 >= self._period[2]:
                q2 = 0.0
            return q0 * r[0], q1, q2
        return q0 * r[0], q1 * r[1], q2 * r[2]

    def _sq_dists(self, q: tuple[float, float, float], idx: np.ndarray | None,
                  cols: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        c0, c1, c2 = self._cols if cols is None else cols
        if idx is not None:
            c0, c1, c2 = np.take(c0, idx), np.take(c1, idx), np.take(c2, idx)
        d2 = c0 - q[0]
        d2 *= d2
        for c, qk in ((c1, q[1]), (c2, q[2])):
            t = c - qk
            if self._periodic:
                np.abs(t, out=t)
                np.minimum(t, (self._L1 if c is c1 else self._L2) - t, out=t)
            t *= t
            d2 += t
        return d2

    def _kernel(self, d2: np.ndarray, idx: np.ndarray | None, full: bool,
                at: np.ndarray | None = None) -> Prediction | tuple[np.ndarray, bool]:
        """Log-sum-exp weighted mean over squared distances ``d2`` (overwritten).

        ``full``: build a :class:`Prediction`; else only (action, out_of_support), the
        control-loop fast path. ``at``: the actions as rows (2, n), already gathered.

        The sums are numpy's pairwise sums along a row of elementwise products, not a BLAS
        gemv/dot: their order, and so their last bits, do not depend on the CPU's BLAS
        kernel (docs/learning.md, "Determinism").
        """
        if at is None:
            at = self._AT if idx is None else np.take(self._AT, idx, axis=1)
        i_min = int(d2.argmin())
        d2_min = float(d2[i_min])
        np.subtract(d2_min, d2, out=d2)
        np.maximum(d2, _MIN_LOG_WEIGHT, out=d2)
        w = np.exp(d2, out=d2)
        sw = float(np.add.reduce(w))
        kernel = np.add.reduce(at * w, axis=1) / sw
        oos = d2_min > self._support_d2
        action = kernel
        if oos:
            if self.fallback == "zero":
                action = self._zero.copy()
            elif self.fallback == "nearest":
                action = at[:, i_min].copy()
        if not full:
            return _on_grid(action), oos
        n_eff = sw * sw / float(np.add.reduce(w * w))
        return Prediction(action, kernel, oos, n_eff, math.sqrt(d2_min), int(d2.shape[0]))

    def _empty_prediction(self) -> Prediction:
        return Prediction(self._zero.copy(), self._zero.copy(), True, 0.0, math.inf, 0)

    def _predict_one(self, z: ArrayLike, full: bool) -> Prediction | tuple[np.ndarray, bool]:
        q = self._scale_query(z)
        if self._z.shape[0] == 0:
            p = self._empty_prediction()
            return p if full else (p.action, True)
        if self._tree is None:
            return self._kernel(self._sq_dists(q, None), None, full)
        d_min, i_min = self._tree.query(q, k=1)
        r = math.sqrt(d_min * d_min + self._ln_trunc)
        # sparse_distance_matrix against a one-point tree returns indices *and* distances as
        # arrays built in C: about twice as fast as query_ball_point's Python list followed
        # by recomputing the distances. The periodic metric is the data tree's (self's), so the
        # one-point tree needs no boxsize, and is cheapest built unbalanced and uncompacted.
        probe = cKDTree(np.array([q]), balanced_tree=False, compact_nodes=False)
        pairs = self._tree.sparse_distance_matrix(probe, r, output_type="ndarray")
        if pairs.shape[0] == 0:  # only through rounding at the ball's edge
            idx = np.array([i_min], dtype=np.intp)
            return self._kernel(self._sq_dists(q, idx), idx, full)
        d = pairs["v"]
        return self._kernel(d * d, pairs["i"], full)

    def predict_with_info(self, z: ArrayLike) -> Prediction:
        """Predict for one observation (3,) and report diagnostics; never raises out of support."""
        p = self._predict_one(z, True)
        assert isinstance(p, Prediction)
        return p

    def along_trajectory(self, margin: float = 1.0) -> TrajectoryQueries:
        """A query session for consecutive, nearby observations (one execution): the same
        answers as :meth:`predict_flagged` within the tree path's tolerance, cheaper on large
        data sets (see :class:`TrajectoryQueries`). Not thread-safe; make one per run."""
        return TrajectoryQueries(self, margin)

    def predict_flagged(self, z: ArrayLike) -> tuple[np.ndarray, bool]:
        """(action (2,), out_of_support) for one observation: the control tick's fast path
        (no diagnostics; the fallback applied, never raises out of support)."""
        action, oos = self._predict_one(z, False)  # type: ignore[misc]
        return action, bool(oos)

    def predict(self, z: ArrayLike) -> np.ndarray:
        """The action (2,) ``[translational_mps, rotational_radps]`` for one observation (3,).

        Out of support the fallback is returned (or OutOfSupportError raised for ``"raise"``).
        """
        action, oos = self._predict_one(z, False)  # type: ignore[misc]
        if oos and self.fallback == "raise":
            p = self.predict_with_info(z)
            raise OutOfSupportError(
                f"query {np.asarray(z).tolist()} is {p.nearest_distance:.3g} Mahalanobis units "
                f"from the nearest of {self.n_points} points "
                f"(support radius {self.support_radius:g})"
            )
        return action

    def predict_batch(self, zq: ArrayLike) -> np.ndarray:
        """Actions (M, 2) for observations (M, 3); same results as repeated :meth:`predict`."""
        q = np.asarray(zq, dtype=float)
        if q.ndim != 2 or q.shape[1] != 3:
            raise PolicyError(f"query observations must have shape (M, 3), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise PolicyError("query observations must be finite")
        m, n = q.shape[0], self.n_points
        out = np.zeros((m, 2))
        if m == 0:
            return out
        if n == 0:
            if self.fallback == "raise":
                raise OutOfSupportError("the policy has no training points")
            return out
        if self._tree is not None:
            for i in range(m):
                out[i] = self.predict(q[i])
            return out
        zq_w = q.copy()
        if self.wrap_angles:
            for k in ANGLE_DIMS:
                zq_w[:, k] = wrap_array(zq_w[:, k])
        s = self.sigma_inv
        rows = max(1, _BLOCK_ELEMS // n)
        for start in range(0, m, rows):
            blk = zq_w[start : start + rows]
            dd = per_dim_sq_diffs(blk, self._z, self.wrap_angles)
            d2 = s[0] * dd[0] + s[1] * dd[1] + s[2] * dd[2]
            d2_min = d2.min(axis=1)
            w = np.exp(np.maximum(d2_min[:, None] - d2, _MIN_LOG_WEIGHT))
            # row sums of elementwise products (not a BLAS gemm): the same bits on every CPU
            kernel = np.stack([np.add.reduce(w * at, axis=1) for at in self._AT],
                              axis=1) / np.add.reduce(w, axis=1)[:, None]
            oos = d2_min > self._support_d2
            if np.any(oos):
                if self.fallback == "raise":
                    raise OutOfSupportError(f"{int(oos.sum())} of the queries are out of support")
                if self.fallback == "zero":
                    kernel[oos] = 0.0
                elif self.fallback == "nearest":
                    kernel[oos] = self._a[np.argmin(d2[oos], axis=1)]
            out[start : start + rows] = _on_grid(kernel)
        return out

    def __repr__(self) -> str:
        return (
            f"LWLPolicy(n_points={self.n_points}, sigma_inv={self.sigma_inv.tolist()}, "
            f"method={self.method!r}, wrap_angles={self.wrap_angles}, fallback={self.fallback!r})"
        )


class TrajectoryQueries:
    """Answers a run's consecutive queries from a cached candidate set.

    The tree path sums over the ball ``B(q) = {i : d_i(q) <= r(q)}``,
    ``r(q)**2 = d_min(q)**2 + ln(N / tree_tol)``. Around a centre ``c`` (the query that
    filled the cache) this keeps ``C = {i : d_i(c) <= R}`` with
    ``R = sqrt((d_min(c) + margin)**2 + ln(N / tree_tol)) + margin``. For every later query
    ``q`` within ``margin`` (Mahalanobis units, periodic metric) of ``c``, the triangle
    inequality gives ``d_min(q) <= d_min(c) + margin``, so ``q``'s nearest point and its whole
    ball ``B(q)`` lie in ``C``: the nearest distance (and so the out-of-support flag) is
    exact, and the sum over ``C`` contains every point the tree path sums (and a few more, so
    it is at least as close to brute force). A query farther than ``margin`` from ``c``
    refills the cache around itself. A robot moves ~0.1-0.2 units per 30 Hz tick, so one
    ball query serves several ticks; a query more than ``margin / 3`` from the previous one
    (kernels so narrow that each tick jumps) is answered by the policy's own path instead.
    A brute-force policy of at least :data:`TRAJECTORY_TREE_MIN_POINTS` points gets its own
    tree here (built once per session, ~10 ms at 10,000 points); smaller ones are queried
    directly.
    """

    def __init__(self, policy: LWLPolicy, margin: float = 1.0) -> None:
        if not (math.isfinite(margin) and margin > 0):
            raise PolicyError(f"margin must be > 0, got {margin!r}")
        self.policy = policy
        self.margin = float(margin)
        self._tree = policy._tree
        if self._tree is None and policy.n_points >= TRAJECTORY_TREE_MIN_POINTS:
            u = np.column_stack(policy._cols)
            self._tree = cKDTree(u, leafsize=16,
                                 boxsize=policy._period if policy.wrap_angles else None)
        self._centre: tuple[float, float, float] | None = None
        self._last: tuple[float, float, float] | None = None
        self._cols: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._at: np.ndarray | None = None     # the candidates' actions as rows (2, n)
        self.refills = 0
        self.queries = 0

    def _distance(self, q: tuple[float, float, float], c: tuple[float, float, float]) -> float:
        p = self.policy
        d0 = q[0] - c[0]
        d1, d2 = abs(q[1] - c[1]), abs(q[2] - c[2])
        if p._periodic:
            d1, d2 = min(d1, p._L1 - d1), min(d2, p._L2 - d2)
        return math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)

    def _refill(self, q: tuple[float, float, float]) -> None:
        p = self.policy
        assert self._tree is not None
        d_min, _ = self._tree.query(q, k=1)
        radius = math.sqrt((d_min + self.margin) ** 2 + p._ln_trunc) + self.margin
        probe = cKDTree(np.array([q]), balanced_tree=False, compact_nodes=False)
        idx = self._tree.sparse_distance_matrix(probe, radius, output_type="ndarray")["i"]
        idx = np.sort(idx)
        self._cols = tuple(np.take(c, idx) for c in p._cols)  # type: ignore[assignment]
        self._at = np.take(p._AT, idx, axis=1)
        self._centre = q
        self.refills += 1

    def predict_flagged(self, z: ArrayLike) -> tuple[np.ndarray, bool]:
        """(action (2,), out_of_support) for one observation; see the class doc."""
        p = self.policy
        if self._tree is None:
            return p.predict_flagged(z)
        q = p._scale_query(z)
        self.queries += 1
        last, self._last = self._last, q
        if last is not None and self._distance(q, last) > self.margin / 3:
            # moving too fast through the data for a cache to pay: ask the policy itself
            return p.predict_flagged(z)
        if self._centre is None or self._distance(q, self._centre) > self.margin:
            self._refill(q)
        assert self._cols is not None and self._at is not None
        d2 = p._sq_dists(q, None, self._cols)
        action, oos = p._kernel(d2, None, False, self._at)  # type: ignore[misc]
        return action, bool(oos)


class Predictor(Protocol):
    """What an action source asks of a policy each tick: the action at one observation and
    whether it lay out of support (:class:`LWLPolicy`, :class:`TrajectoryQueries`, a
    scripted stand-in in tests)."""

    def predict_flagged(self, z: ArrayLike) -> tuple[np.ndarray, bool]: ...


class TrainingSource(Protocol):
    """What a policy needs from a store: a change counter and the current training set."""

    @property
    def version(self) -> int: ...

    def training_set(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


class PolicyCache:
    """A lazily re-derived policy: rebuilt only when ``source.version`` changes.

    ``sigma_inv`` may be replaced with :meth:`set_sigma_inv` (also forces a rebuild);
    ``policy_kwargs`` are passed to :class:`LWLPolicy`.
    """

    def __init__(self, source: TrainingSource, sigma_inv: ArrayLike,
                 **policy_kwargs: object) -> None:
        self._source = source
        self._sigma_inv = np.asarray(sigma_inv, dtype=float)
        self._kwargs = policy_kwargs
        self._policy: LWLPolicy | None = None
        self._version: int | None = None
        self.n_builds = 0

    def set_sigma_inv(self, sigma_inv: ArrayLike) -> None:
        """Use new bandwidths from the next :meth:`get` on."""
        self._sigma_inv = np.asarray(sigma_inv, dtype=float)
        self._policy = None

    def get(self) -> LWLPolicy:
        """The policy for the source's current data (re-derived if the data changed)."""
        version = self._source.version
        if self._policy is None or version != self._version:
            self._policy = LWLPolicy.from_dataset(self._source, self._sigma_inv, **self._kwargs)
            self._version = version
            self.n_builds += 1
            log.debug("policy re-derived at dataset version %d: %r", version, self._policy)
        return self._policy
