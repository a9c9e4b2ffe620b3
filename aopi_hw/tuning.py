"""Cross-validated bandwidths (Sigma^-1) for the LWL policy.

The CV error of a bandwidth vector ``s = sigma_inv`` is the normalised mean squared error of
held-out predictions::

    E(s) = mean_i  sum_c  (pred_c(z_i; s) - a_ic)**2 / (2 * Var_c)

with ``Var_c`` the variance of action component c over the data (so E = 1 means "as bad as
predicting the mean" and both components count equally despite their units). ``pred(z_i)`` is
the eq. (1) estimate from every point *except*:

* ``scheme="loeo"`` (default): the points of the same execution/run as i (``groups[i]``).
  Points of one run are strongly correlated; keeping them lets CV reward bandwidths so small
  that each point is predicted from its own run's neighbours.
* ``scheme="loo"``: point i only (the paper-style point-wise leave-one-out).

The minimisation runs over ``log(s)`` with L-BFGS-B and the analytic gradient, from a
heuristic start (:func:`heuristic_sigma_inv`) within bounds of +-``log_span`` around it.
The N x N kernel is evaluated in row blocks; per-dimension squared differences are cached
while they fit in :data:`CACHE_BYTES`, so one evaluation at N = 3000 is a few tens of ms.
"""

from __future__ import annotations

import logging
import math
import os
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import minimize

from aopi_hw.errors import TuningError
from aopi_hw.policy import ANGLE_DIMS, per_dim_sq_diffs

__all__ = ["CACHE_BYTES", "TuningResult", "cv_error", "heuristic_sigma_inv", "tune_sigma_inv"]

log = logging.getLogger(__name__)

Scheme = Literal["loeo", "loo"]
#: Memory budget (bytes) for cached per-dimension squared differences.
CACHE_BYTES = 320 * 1024 * 1024
#: Rows per kernel block (bounds the temporaries to a few MB each).
_BLOCK_ELEMS = 1 << 16
_MIN_LOG_WEIGHT = -700.0
# float32: exp(-40) ~ 4e-18 keeps w * d far above the denormal range (~1e-38), which is
# ~10x slower to compute with; the truncation error is < N * 4e-18 relative.
_MIN_LOG_WEIGHT_F32 = -40.0


@dataclass(frozen=True)
class TuningResult:
    """Outcome of :func:`tune_sigma_inv`.

    ``sigma_inv``: chosen (3,) bandwidths (1/m**4, 1/rad**2, 1/rad**2). ``cv_error``: the
    normalised CV error E at it (>= 0; 1 = predicting the mean). ``cv_mse``: raw CV mean
    squared error per action component ((m/s)**2, (rad/s)**2). ``n_evals``: objective
    evaluations. ``scheme``: "loeo" or "loo". ``initial``: the start point. ``success`` and
    ``message``: the optimiser's report.
    """

    sigma_inv: np.ndarray
    cv_error: float
    cv_mse: np.ndarray
    n_evals: int
    scheme: str
    initial: np.ndarray
    success: bool
    message: str


def _prepare(
    observations: ArrayLike, actions: ArrayLike, groups: ArrayLike | None, scheme: str, wrap_angles: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    z = np.array(observations, dtype=float)
    a = np.array(actions, dtype=float)
    if z.ndim != 2 or z.shape[1] != 3 or a.shape != (z.shape[0], 2):
        raise TuningError(f"need observations (N, 3) and actions (N, 2), got {z.shape} and {a.shape}")
    if z.shape[0] < 3:
        raise TuningError(f"cross-validation needs at least 3 points, got {z.shape[0]}")
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(a))):
        raise TuningError("observations and actions must be finite")
    if scheme not in ("loeo", "loo"):
        raise TuningError(f"scheme must be 'loeo' or 'loo', got {scheme!r}")
    if scheme == "loo":
        g = np.arange(z.shape[0])
    else:
        if groups is None:
            raise TuningError("scheme 'loeo' needs groups (the run id of every point)")
        g = np.asarray(groups)
        if g.shape != (z.shape[0],):
            raise TuningError(f"groups must have shape ({z.shape[0]},), got {g.shape}")
        if np.unique(g).size < 2:
            raise TuningError("leave-one-execution-out needs at least 2 distinct groups")
    if wrap_angles:
        for k in ANGLE_DIMS:
            z[:, k] = np.mod(z[:, k] + math.pi, 2 * math.pi) - math.pi
    return z, a, g


def heuristic_sigma_inv(observations: ArrayLike, wrap_angles: bool = True) -> np.ndarray:
    """A start for tuning: ``s_k = 1 / (2 h_k**2)``, ``h_k = 1.06 * std_k * N**(-1/7)``.

    (Silverman's rule for d = 3; the std of an angle dim is taken on wrapped values and the
    result is floored so a constant dimension gets a finite, harmless bandwidth.)
    """
    z = np.array(observations, dtype=float)
    if z.ndim != 2 or z.shape[1] != 3 or z.shape[0] < 1:
        raise TuningError(f"observations must have shape (N >= 1, 3), got {z.shape}")
    if wrap_angles:
        for k in ANGLE_DIMS:
            z[:, k] = np.mod(z[:, k] + math.pi, 2 * math.pi) - math.pi
    std = np.maximum(z.std(axis=0), 1e-3)
    h = 1.06 * std * z.shape[0] ** (-1.0 / 7.0)
    return 1.0 / (2.0 * h * h)


class _CVProblem:
    """Blocked N x N kernel with cached squared differences; value and gradient of E.

    The points are sorted by group so the held-out entries of a row are one contiguous
    column range (masked by slicing, not by an N x N boolean matrix). ``dtype`` float32 is
    used while optimising (half the memory traffic; the gradient is still accurate to ~1e-5)
    and float64 for the reported values.
    """

    def __init__(self, z: np.ndarray, a: np.ndarray, g: np.ndarray, wrap_angles: bool, dtype: type) -> None:
        order = np.argsort(g, kind="stable")
        self.z, self.a, self.g = z[order], a[order], g[order]
        self.wrap, self.dtype = wrap_angles, np.dtype(dtype)
        n = z.shape[0]
        self.a1 = np.column_stack([self.a, np.ones(n)]).astype(self.dtype)
        var = self.a.var(axis=0)
        self.lam = 1.0 / (2.0 * np.where(var > 0, var, 1.0))
        # Column range [start, end) of each point's group.
        _, first, counts = np.unique(self.g, return_index=True, return_counts=True)
        pos = np.searchsorted(first, np.arange(n), side="right") - 1
        self.g_start, self.g_end = first[pos], first[pos] + counts[pos]
        rows = max(1, _BLOCK_ELEMS // n)
        self.blocks = [(i, min(i + rows, n)) for i in range(0, n, rows)]
        fits = 3 * n * n * self.dtype.itemsize <= CACHE_BYTES
        self.cache: dict[int, np.ndarray] | None = {} if fits else None
        self.min_log_w = _MIN_LOG_WEIGHT if self.dtype == np.float64 else _MIN_LOG_WEIGHT_F32
        self.n_evals = 0

    def _diffs(self, bi: int) -> np.ndarray:
        if self.cache is not None and bi in self.cache:
            return self.cache[bi]
        lo, hi = self.blocks[bi]
        d = per_dim_sq_diffs(self.z[lo:hi], self.z, self.wrap, self.dtype)
        if self.cache is not None:
            self.cache[bi] = d
        return d

    def _held_out(self, lo: int, hi: int) -> list[tuple[slice, slice]]:
        """(row slice within the block, column slice) pairs covering the held-out entries."""
        out = []
        i = lo
        while i < hi:
            gs, ge = int(self.g_start[i]), int(self.g_end[i])
            j = min(ge, hi)
            out.append((slice(i - lo, j - lo), slice(gs, ge)))
            i = j
        return out

    def _block(self, bi: int, s: np.ndarray, with_grad: bool) -> tuple[np.ndarray, np.ndarray]:
        """Summed squared error (2,) and unnormalised gradient (3,) of one row block."""
        lo, hi = self.blocks[bi]
        d = self._diffs(bi)
        d2 = np.tensordot(s.astype(self.dtype), d, axes=(0, 0))
        held = self._held_out(lo, hi)
        for rs, cs in held:
            d2[rs, cs] = np.inf
        d2_min = d2.min(axis=1)
        if not np.all(np.isfinite(d2_min)):
            raise TuningError("a held-out point has no remaining training points")
        np.subtract(d2_min[:, None], d2, out=d2)
        np.maximum(d2, self.min_log_w, out=d2)
        w = np.exp(d2, out=d2)
        for rs, cs in held:
            w[rs, cs] = 0.0
        num = (w @ self.a1).astype(float)
        pred = num[:, :2] / num[:, 2:3]
        err = pred - self.a[lo:hi]
        grad = np.zeros(3)
        if with_grad:
            le = err * self.lam  # (b, 2)
            for k in range(3):
                gk = (np.multiply(w, d[k]) @ self.a1).astype(float)
                dpred = -s[k] * (gk[:, :2] - pred * gk[:, 2:3]) / num[:, 2:3]
                grad[k] = 2.0 * float((le * dpred).sum())
        return (err * err).sum(axis=0), grad

    def evaluate(
        self, s: np.ndarray, with_grad: bool, pool: ThreadPoolExecutor | None = None
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """(E, dE/dlog(s) (3,), raw per-component MSE (2,)); blocks run on ``pool`` if given."""
        self.n_evals += 1
        n = self.z.shape[0]
        ids = range(len(self.blocks))
        if pool is None:
            parts = [self._block(bi, s, with_grad) for bi in ids]
        else:
            # numpy releases the GIL inside these large ufuncs and BLAS calls.
            parts = list(pool.map(lambda bi: self._block(bi, s, with_grad), ids))
        sq_err = np.sum([p[0] for p in parts], axis=0)
        grad = np.sum([p[1] for p in parts], axis=0)
        mse = sq_err / n
        return float((mse * self.lam).sum()), grad / n, mse


def cv_error(
    observations: ArrayLike,
    actions: ArrayLike,
    sigma_inv: ArrayLike,
    groups: ArrayLike | None = None,
    *,
    scheme: Scheme = "loeo",
    wrap_angles: bool = True,
) -> float:
    """The normalised CV error E (see the module doc) of one bandwidth vector."""
    z, a, g = _prepare(observations, actions, groups, scheme, wrap_angles)
    s = np.asarray(sigma_inv, dtype=float)
    if s.shape != (3,) or np.any(~np.isfinite(s)) or np.any(s <= 0):
        raise TuningError(f"sigma_inv must be 3 positive finite numbers, got {sigma_inv!r}")
    return _CVProblem(z, a, g, wrap_angles, np.float64).evaluate(s, with_grad=False)[0]


def tune_sigma_inv(
    observations: ArrayLike,
    actions: ArrayLike,
    groups: ArrayLike | None = None,
    *,
    scheme: Scheme = "loeo",
    initial: ArrayLike | None = None,
    bounds: Sequence[tuple[float, float]] | None = None,
    log_span: float = 7.0,
    wrap_angles: bool = True,
    max_evals: int = 60,
    ftol: float = 1e-5,
    workers: int | None = None,
) -> TuningResult:
    """Choose Sigma^-1 by minimising the CV error over log-scales (L-BFGS-B, analytic gradient).

    ``groups`` (N,) is the run id of every point (needed for ``"loeo"``). ``initial`` defaults
    to :func:`heuristic_sigma_inv`. ``bounds`` are (low, high) per dimension on sigma_inv itself
    (positive); by default ``initial * exp(+-log_span)``. ``max_evals`` caps the objective
    evaluations (each one is O(N**2)); ``ftol`` is the relative change of E at which the
    search stops (1e-5: differences that small are far below CV's own noise). ``workers`` threads share the row blocks (default:
    the CPU count; 1 = no threads).
    """
    z, a, g = _prepare(observations, actions, groups, scheme, wrap_angles)
    s0 = heuristic_sigma_inv(z, wrap_angles) if initial is None else np.asarray(initial, dtype=float)
    if s0.shape != (3,) or np.any(~np.isfinite(s0)) or np.any(s0 <= 0):
        raise TuningError(f"initial sigma_inv must be 3 positive finite numbers, got {initial!r}")
    if bounds is None:
        log_bounds = [(math.log(v) - log_span, math.log(v) + log_span) for v in s0]
    else:
        b = np.asarray(bounds, dtype=float)
        if b.shape != (3, 2) or np.any(b <= 0) or np.any(b[:, 1] < b[:, 0]):
            raise TuningError(f"bounds must be three positive (low, high) pairs, got {bounds!r}")
        log_bounds = [(math.log(lo), math.log(hi)) for lo, hi in b]
        s0 = np.clip(s0, b[:, 0], b[:, 1])
    problem = _CVProblem(z, a, g, wrap_angles, np.float32)

    n_workers = max(1, min(workers if workers is not None else (os.cpu_count() or 1), len(problem.blocks)))
    with ThreadPoolExecutor(max_workers=n_workers) if n_workers > 1 else nullcontext() as pool:

        def fun(theta: np.ndarray) -> tuple[float, np.ndarray]:
            e, grad, _ = problem.evaluate(np.exp(theta), with_grad=True, pool=pool)
            return e, grad

        res = minimize(
            fun,
            np.log(s0),
            jac=True,
            method="L-BFGS-B",
            bounds=log_bounds,
            options={"maxfun": max_evals, "ftol": ftol, "gtol": 1e-5},
        )
        s_best = np.exp(res.x)
        problem.cache = None  # free the float32 differences before the float64 pass
        final = _CVProblem(z, a, g, wrap_angles, np.float64)
        final.cache = None  # one evaluation: nothing to reuse
        e_best, _, mse = final.evaluate(s_best, with_grad=False, pool=pool)
    log.info(
        "tuned sigma_inv=%s (scheme %s): CV error %.4g after %d evaluations (%s)",
        np.array2string(s_best, precision=4), scheme, e_best, problem.n_evals + 1, res.message,
    )
    return TuningResult(
        sigma_inv=s_best,
        cv_error=e_best,
        cv_mse=mse,
        n_evals=problem.n_evals + 1,
        scheme=scheme,
        initial=s0,
        success=bool(res.success),
        message=str(res.message),
    )
