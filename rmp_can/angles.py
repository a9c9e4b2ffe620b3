"""Angle helpers: the project's one home for wrapping angles (pure).

Convention: a wrapped angle lies in the half-open interval **(-pi, pi]** -- ``-pi`` maps to
``+pi``. Every wrapping on the control tick (odometry, the observation, the LWL policy, the
synthetic teacher) already used that interval, and the policy's periodic k-d tree relies on it.

Two algorithms, kept apart on purpose because the tick's bits depend on which one runs:

:func:`wrap` -- exact. ``math.remainder(a, 2 pi)`` is computed without rounding, so
    ``wrap`` is the identity on (-pi, pi] (``wrap(1e-20) == 1e-20``, ``wrap(-0.0)`` is
    ``-0.0``) and idempotent. Scalars only. Used by the odometry, the policy's query
    scaling and the status/summary lines.
:func:`wrap_mod` and :func:`wrap_array` -- ``(a + pi) mod 2 pi - pi``. The same bits for a
    Python float and a numpy array (CPython's float ``%`` and ``np.mod`` are the same
    ``fmod`` plus sign fix-up), which the observation relies on (``observe`` equals
    ``observe_batch`` bit for bit) and which the policy applies to its training set. The
    ``+ pi`` rounds: not the identity near 0 (``wrap_mod(1e-20) == 0.0``,
    ``wrap_mod(-0.0) == +0.0``); the result differs from :func:`wrap` (modulo 2 pi) by at
    most an ulp of ``|a| + pi``.

:func:`angle_diff` is the signed angle from ``b`` to ``a``, ``wrap_mod(a - b)`` (the
observation's heading error and the paper's ``e_theta``).

Non-finite input: ``nan`` and ``+-inf`` give ``nan`` from every helper (``math.remainder``
would raise on an infinity; numpy's mod gives ``nan``).

numpy is imported by :func:`wrap_array` only, so the driver's odometry (which uses
:func:`wrap`) stays free of it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import ArrayLike, NDArray

__all__ = ["TWO_PI", "angle_diff", "wrap", "wrap_array", "wrap_mod"]

#: ``2 * math.pi`` (exactly twice the float ``math.pi``).
TWO_PI = 2.0 * math.pi
_PI = math.pi


def wrap(a: float) -> float:
    """Wrap ``a`` (rad) onto (-pi, pi] exactly (IEEE remainder; the identity on (-pi, pi])."""
    try:
        r = math.remainder(a, TWO_PI)  # exact, in [-pi, pi]
    except ValueError:  # +-inf
        return math.nan
    return r + TWO_PI if r <= -_PI else r


def wrap_mod(a: float) -> float:
    """Wrap ``a`` (rad) onto (-pi, pi] as ``(a + pi) mod 2 pi - pi``: bit for bit
    :func:`wrap_array` of the same value, in scalar math (the control tick's)."""
    r = (a + _PI) % TWO_PI - _PI
    return r + TWO_PI if r <= -_PI else r


def wrap_array(a: ArrayLike) -> NDArray[np.float64]:
    """:func:`wrap_mod` vectorised: a float64 array of ``a``'s shape (0-d for a scalar)."""
    import numpy as np  # here, not at the top: see the module doc

    arr = np.asarray(a, dtype=np.float64)
    r = np.mod(arr + _PI, TWO_PI) - _PI  # +-inf -> nan (numpy warns: invalid value)
    out: NDArray[np.float64] = np.where(r <= -_PI, r + TWO_PI, r)
    return out


def angle_diff(a: float, b: float) -> float:
    """The signed angle (rad, in (-pi, pi]) that turns ``b`` into ``a``: ``wrap_mod(a - b)``."""
    return wrap_mod(a - b)
