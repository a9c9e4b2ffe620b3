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

import hashlib
import logging
import math
from collections import OrderedDict
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import minimize

from aopi_hw.errors import TuningError
from aopi_hw.learning.policy import ANGLE_DIMS, per_dim_sq_diffs
from rmp_can.angles import wrap_array

__all__ = ["CACHE_BYTES", "DEFAULT_SCHEME", "LEGACY_SCHEME", "WIDTH_BOUNDS", "TuningResult",
           "TuningScheme", "cv_error", "heuristic_sigma_inv", "sigma_inv_from_widths",
           "tune_dataset", "tune_sigma_inv", "widths"]

log = logging.getLogger(__name__)

Scheme = Literal["loeo", "loo"]
#: Memory budget (bytes) for cached per-dimension squared differences.
CACHE_BYTES = 1024 * 1024 * 1024
#: Rows per kernel block (bounds the temporaries to a few MB each).
_BLOCK_ELEMS = 1 << 16
_MIN_LOG_WEIGHT = -700.0
#: Significant digits the tuned Sigma^-1 is rounded to. The CV error is flat at this scale
#: (1e-8 relative in a bandwidth), and an optimum that differs in its last bits (libm's
#: exp differs between CPUs in the last bit of rare arguments) still gives the same
#: Sigma^-1, unless it lies within ~1e-15 of a rounding boundary.
SIGMA_INV_DIGITS = 8
#: Significant digits of the reported CV error and MSE (their last bits follow libm's exp).
CV_DIGITS = 10


def _round_sig(x: np.ndarray, digits: int) -> np.ndarray:
    """``x`` (finite) rounded to ``digits`` significant digits, via the decimal
    string (exact and the same on every machine)."""
    return np.array([float(f"{v:.{digits - 1}e}") for v in np.asarray(x, dtype=float)])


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
    observations: ArrayLike, actions: ArrayLike, groups: ArrayLike | None, scheme: str,
    wrap_angles: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    z = np.array(observations, dtype=float)
    a = np.array(actions, dtype=float)
    if z.ndim != 2 or z.shape[1] != 3 or a.shape != (z.shape[0], 2):
        raise TuningError(
            f"need observations (N, 3) and actions (N, 2), got {z.shape} and {a.shape}")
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
            z[:, k] = wrap_array(z[:, k])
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
            z[:, k] = wrap_array(z[:, k])
    std = np.maximum(z.std(axis=0), 1e-3)
    h = 1.06 * std * z.shape[0] ** (-1.0 / 7.0)
    s: np.ndarray = 1.0 / (2.0 * h * h)
    return s


class _CVProblem:
    """Blocked N x N kernel with cached squared differences; value and gradient of E.

    The points are sorted by group so the held-out entries of a row are one contiguous
    column range (masked by slicing, not by an N x N boolean matrix). Everything is float64:
    numpy's float32 exp is a SIMD kernel whose last bits follow the CPU (AVX2 vs SSE), and
    L-BFGS-B turns a 1e-7 difference in E into a different optimum.
    """

    def __init__(self, z: np.ndarray, a: np.ndarray, g: np.ndarray, wrap_angles: bool,
                 stride: int = 1) -> None:
        order = np.argsort(g, kind="stable")
        self.z, self.a, self.g = z[order], a[order], g[order]
        self.wrap = wrap_angles
        n = z.shape[0]
        self.at = np.ascontiguousarray(self.a.T)  # the actions as rows (2, N)
        var = self.a.var(axis=0)
        self.lam = 1.0 / (2.0 * np.where(var > 0, var, 1.0))
        # Column range [start, end) of each point's group.
        _, first, counts = np.unique(self.g, return_index=True, return_counts=True)
        pos = np.searchsorted(first, np.arange(n), side="right") - 1
        self.g_start, self.g_end = first[pos], first[pos] + counts[pos]
        # Held-out targets: every ``stride``-th point in group order (each run contributes in
        # proportion to its length); each is predicted from all points outside its group.
        self.t = np.arange(0, n, max(1, int(stride)))
        m = self.t.size
        rows = max(1, _BLOCK_ELEMS // n)
        self.blocks = [(i, min(i + rows, m)) for i in range(0, m, rows)]
        fits = 3 * m * n * 8 <= CACHE_BYTES
        self.cache: dict[int, np.ndarray] | None = {} if fits else None
        self.n_evals = 0

    def _diffs(self, bi: int) -> np.ndarray:
        if self.cache is not None and bi in self.cache:
            return self.cache[bi]
        lo, hi = self.blocks[bi]
        d = per_dim_sq_diffs(self.z[self.t[lo:hi]], self.z, self.wrap)
        if self.cache is not None:
            self.cache[bi] = d
        return d

    def _held_out(self, lo: int, hi: int) -> list[tuple[slice, slice]]:
        """(row slice within the block, column slice) pairs covering the held-out entries."""
        out = []
        p = lo
        while p < hi:
            r = int(self.t[p])
            gs, ge = int(self.g_start[r]), int(self.g_end[r])
            q = p + 1
            while q < hi and int(self.t[q]) < ge:  # targets are sorted: same group = a run
                q += 1
            out.append((slice(p - lo, q - lo), slice(gs, ge)))
            p = q
        return out

    def _block(self, bi: int, s: np.ndarray, with_grad: bool) -> tuple[np.ndarray, np.ndarray]:
        """Summed squared error (2,) and unnormalised gradient (3,) of one row block."""
        lo, hi = self.blocks[bi]
        d = self._diffs(bi)
        # s . d element by element, then sums of elementwise products along rows (numpy's
        # pairwise sums), not tensordot/gemm: the same bits whatever the CPU's BLAS kernel
        d2 = np.multiply(d[0], s[0])
        for k in (1, 2):
            d2 += np.multiply(d[k], s[k])
        held = self._held_out(lo, hi)
        for rs, cs in held:
            d2[rs, cs] = np.inf
        d2_min = d2.min(axis=1)
        if not np.all(np.isfinite(d2_min)):
            raise TuningError("a held-out point has no remaining training points")
        np.subtract(d2_min[:, None], d2, out=d2)
        np.maximum(d2, _MIN_LOG_WEIGHT, out=d2)
        w = np.exp(d2, out=d2)
        for rs, cs in held:
            w[rs, cs] = 0.0
        sw = np.add.reduce(w, axis=1)
        pred = np.stack([np.add.reduce(w * self.at[c], axis=1) for c in range(2)],
                        axis=1) / sw[:, None]
        err = pred - self.a[self.t[lo:hi]]
        grad = np.zeros(3)
        if with_grad:
            # dpred_ic/ds_k = -s_k sum_j w_ij d_kij (a_jc - pred_ic) / sw_i, so
            # dE/dlog s_k = -2 s_k sum_ij d_kij B_ij with
            # B_ij = w_ij sum_c le_ic (a_jc - pred_ic) / sw_i, le = err * lam
            le = err * self.lam  # (b, 2)
            c = (le * pred).sum(axis=1)
            b = np.multiply.outer(le[:, 0], self.at[0])
            b += np.multiply.outer(le[:, 1], self.at[1])
            b -= c[:, None]
            b *= w
            b /= sw[:, None]
            for k in range(3):
                grad[k] = -2.0 * s[k] * float(np.add.reduce(np.multiply(b, d[k]), axis=None))
        return (err * err).sum(axis=0), grad

    def evaluate(
        self, s: np.ndarray, with_grad: bool, pool: ThreadPoolExecutor | None = None
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """(E, dE/dlog(s) (3,), raw per-component MSE (2,)); blocks run on ``pool`` if given."""
        self.n_evals += 1
        n = self.t.size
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


def _prior(theta: np.ndarray, log_h0: np.ndarray, weight: float) -> tuple[float, np.ndarray]:
    """Value and gradient (w.r.t. theta = log s) of ``weight * sum (ln h - ln h0)**2``,
    ``ln h = -theta / 2``."""
    dev = -0.5 * np.asarray(theta, dtype=float) - log_h0
    return float(weight * np.sum(dev * dev)), -weight * dev


def cv_error(
    observations: ArrayLike,
    actions: ArrayLike,
    sigma_inv: ArrayLike,
    groups: ArrayLike | None = None,
    *,
    scheme: Scheme = "loeo",
    wrap_angles: bool = True,
    max_targets: int | None = None,
) -> float:
    """The normalised CV error E (see the module doc) of one bandwidth vector
    (``max_targets`` as in :func:`tune_sigma_inv`)."""
    z, a, g = _prepare(observations, actions, groups, scheme, wrap_angles)
    s = np.asarray(sigma_inv, dtype=float)
    if s.shape != (3,) or np.any(~np.isfinite(s)) or np.any(s <= 0):
        raise TuningError(f"sigma_inv must be 3 positive finite numbers, got {sigma_inv!r}")
    stride = 1 if max_targets is None else max(1, math.ceil(z.shape[0] / max(1, int(max_targets))))
    return _CVProblem(z, a, g, wrap_angles, stride).evaluate(s, with_grad=False)[0]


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
    max_targets: int | None = None,
    prior_widths: ArrayLike | None = None,
    prior_weight: float = 0.0,
    grid: int = 1,
) -> TuningResult:
    """Choose Sigma^-1 by minimising the CV error over log-scales (L-BFGS-B, analytic gradient).

    ``groups`` (N,) is the run id of every point (needed for ``"loeo"``). ``initial`` defaults
    to :func:`heuristic_sigma_inv`. ``bounds`` are (low, high) per dimension on sigma_inv itself
    (positive); by default ``initial * exp(+-log_span)``. ``max_evals`` caps the objective
    evaluations (each one is O(N**2)); ``ftol`` is the relative change of E at which the
    search stops (1e-5: differences that small are far below CV's own noise). ``workers``
    threads share the row blocks (default 1, no threads: the blocks of 64k elements release
    the GIL too briefly for a thread pool to pay; measured on 2 cores, idle, N = 3,000 and
    24,000, two threads took 1.3x the wall time and 1.5x the CPU of one; the result is the
    same bit for bit, the blocks are summed in order either way). ``max_targets``:
    hold out at most about this many points as CV targets (every k-th point in group order,
    each still predicted from *all* points outside its group), so the cost grows as
    N * max_targets instead of N**2; None = every point. ``prior_widths`` (3,) and
    ``prior_weight`` (>= 0): minimise ``E(s) + prior_weight * sum_k ln(h_k / prior_k)**2``
    instead of E, with ``h_k = 1/sqrt(s_k)`` the kernel widths -- a log-normal prior that
    decides where the CV error is flat; the reported ``cv_error`` is E alone. ``grid`` > 1
    (with ``bounds``): start from the best point of a grid x grid x grid search (log-spaced
    cell centres) within the bounds -- over few demonstrations the CV error has several
    local minima, and L-BFGS-B from a heuristic start lands in whichever basin is nearest.
    """
    z, a, g = _prepare(observations, actions, groups, scheme, wrap_angles)
    if not (math.isfinite(prior_weight) and prior_weight >= 0):
        raise TuningError(f"prior_weight must be >= 0, got {prior_weight!r}")
    log_h0 = np.zeros(3)
    if prior_weight:
        if prior_widths is None:
            raise TuningError("prior_weight > 0 needs prior_widths")
        h0 = np.asarray(prior_widths, dtype=float)
        if h0.shape != (3,) or not np.all(np.isfinite(h0)) or np.any(h0 <= 0):
            raise TuningError(f"prior_widths must be 3 positive numbers, got {prior_widths!r}")
        log_h0 = np.log(h0)
    s0 = (heuristic_sigma_inv(z, wrap_angles) if initial is None
          else np.asarray(initial, dtype=float))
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
    stride = 1 if max_targets is None else max(1, math.ceil(z.shape[0] / max(1, int(max_targets))))
    problem = _CVProblem(z, a, g, wrap_angles, stride)

    n_workers = max(1, min(workers if workers is not None else 1, len(problem.blocks)))
    with ThreadPoolExecutor(max_workers=n_workers) if n_workers > 1 else nullcontext() as pool:
        if grid > 1:
            if bounds is None:
                raise TuningError("a grid start needs bounds")
            q = (np.arange(grid) + 0.5) / grid
            axes = [lo + q * (hi - lo) for lo, hi in log_bounds]
            best_e = math.inf
            for t0 in axes[0]:
                for t1 in axes[1]:
                    for t2 in axes[2]:
                        theta = np.array([t0, t1, t2])
                        e = problem.evaluate(np.exp(theta), with_grad=False, pool=pool)[0]
                        if prior_weight:
                            e += _prior(theta, log_h0, prior_weight)[0]
                        if e < best_e:
                            best_e, s0 = e, np.exp(theta)

        def fun(theta: np.ndarray) -> tuple[float, np.ndarray]:
            e, grad, _ = problem.evaluate(np.exp(theta), with_grad=True, pool=pool)
            if prior_weight:
                pe, pg = _prior(theta, log_h0, prior_weight)
                e, grad = e + pe, grad + pg
            return e, grad

        res = minimize(
            fun,
            np.log(s0),
            jac=True,
            method="L-BFGS-B",
            bounds=log_bounds,
            options={"maxfun": max_evals, "ftol": ftol, "gtol": 1e-5},
        )
        s_best = _round_sig(np.exp(res.x), SIGMA_INV_DIGITS)
        if bounds is not None:  # rounding may step past a bound by 5e-9 relative
            s_best = np.clip(s_best, b[:, 0], b[:, 1])
        e_best, _, mse = problem.evaluate(s_best, with_grad=False, pool=pool)
        problem.cache = None
    log.info(
        "tuned sigma_inv=%s (scheme %s): CV error %.4g after %d evaluations (%s)",
        np.array2string(s_best, precision=4), scheme, e_best, problem.n_evals, res.message,
    )
    return TuningResult(
        sigma_inv=s_best,
        cv_error=float(_round_sig(np.array([e_best]), CV_DIGITS)[0]),
        cv_mse=_round_sig(mse, CV_DIGITS),
        n_evals=problem.n_evals,
        scheme=scheme,
        initial=s0,
        success=bool(res.success),
        message=str(res.message),
    )


# ----------------------------------------------------------------------------- the scheme
#: Bounds on the tuned kernel widths ``h_k = 1 / sqrt(sigma_inv_k)`` (the difference in
#: dimension k at which a point's weight has fallen to 1/e), per observation dimension:
#:
#: - z0, squared distance (m^2): 0.05 .. 4. A width of 4 m^2 still tells 1 m from 2.2 m
#:   from the goal; CV alone has chosen ~90 m^2 (more than the whole range of z0 in the
#:   paper's workspace, ~40 m^2), i.e. a policy that ignores how far the goal is.
#: - z1, bearing of the goal (rad): 0.05 .. 1.0. Wider than ~1 rad (57 deg) the kernel
#:   cannot tell "goal ahead" from "goal to the side", the policy's main steering cue.
#: - z2, heading error (rad): 0.05 .. 1.5. Wider than ~pi/2 it cannot tell "facing the goal
#:   heading" from "perpendicular to it", which is what the success rule judges; CV alone has
#:   chosen 7 rad (heading ignored).
#:
#: The lower bounds (0.05 m^2, ~3 deg) are below the teacher's repeatability: narrower
#: kernels only fit one demonstration's noise.
WIDTH_BOUNDS: tuple[tuple[float, float], ...] = ((0.05, 2.0), (0.05, 0.75), (0.05, 1.0))
#: The widths a person would name for "about the same situation" (m^2, rad, rad): half a
#: square metre of squared distance (0.5 m vs 0.85 m from the goal, 3 m vs 3.08 m), 0.3 rad
#: (17 deg) of bearing, 0.5 rad (29 deg) of heading error. With 9 demonstrations the CV error
#: is flat over large regions (differences of a few percent between widths 10x apart) and
#: its minimum jumps between seeds; a weak log-normal prior around these widths decides in
#: the flat regions and nowhere else (:data:`DEFAULT_SCHEME`: weight 0.01, i.e. a width
#: e times off nominal costs 0.01 of normalised CV error).
PRIOR_WIDTHS: tuple[float, float, float] = (0.5, 0.3, 0.5)


def widths(sigma_inv: ArrayLike) -> np.ndarray:
    """Kernel widths ``h_k = 1 / sqrt(sigma_inv_k)`` (m^2, rad, rad) of bandwidths (3,)."""
    h: np.ndarray = 1.0 / np.sqrt(np.asarray(sigma_inv, dtype=float))
    return h


def sigma_inv_from_widths(h: ArrayLike) -> np.ndarray:
    """The inverse of :func:`widths`: ``sigma_inv_k = 1 / h_k**2``."""
    s: np.ndarray = 1.0 / np.square(np.asarray(h, dtype=float))
    return s


@dataclass(frozen=True)
class TuningScheme:
    """How Sigma^-1 is chosen from a dataset's D (:func:`tune_dataset`).

    ``targets``: ``"demonstrations"`` tunes on the demonstration points only (groups > 0):
    advice points are in the policy but never CV targets nor CV training data, so advice
    can never move the bandwidths (corrected points disagree with their neighbours *by
    design*; counted as CV error they widen every kernel); ``"all"`` tunes on every point of
    D, each advice record its own group (the scheme before issue 13). ``width_bounds``:
    per-dimension (low, high) kernel widths (:data:`WIDTH_BOUNDS`), or None for +-7 in log
    around the heuristic start. ``max_targets``: CV targets at most (see
    :func:`tune_sigma_inv`). ``cv``: ``"loeo"`` or ``"loo"``. ``grid``: start L-BFGS-B from
    the best point of a grid x grid x grid search within the bounds (1: from the heuristic).
    ``prior_widths`` / ``prior_weight``: the weak log-normal prior (:data:`PRIOR_WIDTHS`).
    """

    targets: str = "demonstrations"
    width_bounds: tuple[tuple[float, float], ...] | None = WIDTH_BOUNDS
    max_targets: int | None = 1500
    cv: str = "loeo"
    grid: int = 3
    prior_widths: tuple[float, float, float] | None = PRIOR_WIDTHS
    prior_weight: float = 0.01

    def __post_init__(self) -> None:
        if self.targets not in ("demonstrations", "all"):
            raise TuningError(f"targets must be 'demonstrations' or 'all', got {self.targets!r}")
        if self.cv not in ("loeo", "loo"):
            raise TuningError(f"cv must be 'loeo' or 'loo', got {self.cv!r}")
        if self.width_bounds is not None:
            b = np.asarray(self.width_bounds, dtype=float)
            if b.shape != (3, 2) or np.any(b <= 0) or np.any(b[:, 1] < b[:, 0]):
                raise TuningError(f"width_bounds must be three positive (low, high) pairs, got "
                                  f"{self.width_bounds!r}")
        if self.prior_widths is not None and (len(self.prior_widths) != 3
                                              or any(not h > 0 for h in self.prior_widths)):
            raise TuningError(f"prior_widths must be 3 positive widths, got {self.prior_widths!r}")
        if not (math.isfinite(self.prior_weight) and self.prior_weight >= 0):
            raise TuningError(f"prior_weight must be >= 0, got {self.prior_weight!r}")
        if self.max_targets is not None and self.max_targets < 3:
            raise TuningError(f"max_targets must be >= 3 or None, got {self.max_targets!r}")

    @property
    def sigma_inv_bounds(self) -> list[tuple[float, float]] | None:
        """The width bounds as bounds on sigma_inv (1/m^4, 1/rad^2, 1/rad^2)."""
        if self.width_bounds is None:
            return None
        return [(1.0 / (hi * hi), 1.0 / (lo * lo)) for lo, hi in self.width_bounds]

    def describe(self) -> dict[str, object]:
        return asdict(self)


#: The default: CV on demonstrations only, bounded widths.
DEFAULT_SCHEME = TuningScheme()
#: The scheme before issue 13 (every point of D a CV target, no bounds), for comparison.
LEGACY_SCHEME = TuningScheme(targets="all", width_bounds=None, max_targets=None, grid=1,
                             prior_widths=None, prior_weight=0.0)

_CACHE: OrderedDict[bytes, TuningResult] = OrderedDict()
_CACHE_SIZE = 32


def _key(z: np.ndarray, a: np.ndarray, g: np.ndarray, scheme: TuningScheme) -> bytes:
    h = hashlib.blake2b(digest_size=20)
    for arr in (z, a, g):
        h.update(np.ascontiguousarray(arr).tobytes())
    h.update(repr(sorted(scheme.describe().items())).encode())
    return h.digest()


def tune_dataset(observations: ArrayLike, actions: ArrayLike, groups: ArrayLike,
                 scheme: TuningScheme = DEFAULT_SCHEME, *, use_cache: bool = True) -> TuningResult:
    """Sigma^-1 for a training set ``(Z, A, groups)`` as a dataset gives it (demonstration
    points have groups > 0, advice points < 0), chosen by ``scheme``.

    Results are cached in this process by the content of the points tuned on (so an
    unchanged set of demonstrations is never tuned twice, whatever advice was added).
    Raises :class:`TuningError` when nothing is left to tune on.
    """
    z = np.asarray(observations, dtype=float)
    a = np.asarray(actions, dtype=float)
    g = np.asarray(groups)
    if scheme.targets == "demonstrations":
        keep = g > 0
        z, a, g = z[keep], a[keep], g[keep]
        if z.shape[0] == 0:
            raise TuningError("there are no demonstration points to tune on")
    # groups relabelled by first appearance: the same content gives the same problem
    _, first, inv = np.unique(g, return_index=True, return_inverse=True)
    g = np.argsort(np.argsort(first))[inv].astype(np.int64)
    cv = scheme.cv if np.unique(g).size >= 2 else "loo"
    key = _key(z, a, g, scheme)
    if use_cache and key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    bounds = scheme.sigma_inv_bounds
    prior = (scheme.prior_widths, scheme.prior_weight) if scheme.prior_widths is not None \
        and scheme.prior_weight > 0 else (None, 0.0)
    res = tune_sigma_inv(z, a, g, scheme=cv, bounds=bounds,  # type: ignore[arg-type]
                         max_targets=scheme.max_targets, prior_widths=prior[0],
                         prior_weight=prior[1], grid=scheme.grid if bounds is not None else 1)
    if use_cache:
        _CACHE[key] = res
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return res
