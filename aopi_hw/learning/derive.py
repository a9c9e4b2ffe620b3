"""The one derivation of an LWL policy from a dataset's D.

Every command that runs, previews or evaluates a policy (``aopi run``, ``evaluate``,
``practice``, ``advise`` and the experiment) derives it here, so the policy an advisor
previews is the policy that drove the robot: D = demonstrations + advice not retracted;
Sigma^-1 tuned by leave-one-execution-out cross-validation on the *demonstrations only*,
within physical width bounds (:data:`aopi_hw.learning.tuning.DEFAULT_SCHEME`: advice never
moves the bandwidths), then the LWL policy over all of D.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from aopi_hw.errors import DatasetError
from aopi_hw.learning.policy import Fallback, LWLPolicy, TrainingSource
from aopi_hw.learning.tuning import (
    DEFAULT_SCHEME,
    TuningResult,
    TuningScheme,
    tune_dataset,
    widths,
)

__all__ = ["EXECUTION_FALLBACK", "DerivedPolicy", "derive_from", "derive_policy"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DerivedPolicy:
    policy: LWLPolicy
    tuning: TuningResult | None
    n_points: int
    n_groups: int
    scheme: TuningScheme | None = None

    def describe(self) -> dict[str, Any]:  # Any: a JSON document (as store.records.JSONDict)
        """JSON-able: sizes, Sigma^-1 (1/m^4, 1/rad^2, 1/rad^2) and the kernel widths
        h = 1/sqrt(Sigma^-1) (m^2, rad, rad), and how they were tuned."""
        d: dict[str, Any] = {"n_points": self.n_points, "n_groups": self.n_groups,
                             "sigma_inv": [float(s) for s in self.policy.sigma_inv],
                             "widths": [float(h) for h in widths(self.policy.sigma_inv)]}
        if self.tuning is not None:
            d.update(cv_error=float(self.tuning.cv_error), cv_scheme=self.tuning.scheme)
        if self.scheme is not None:
            d["tuning"] = self.scheme.describe()
        return d


#: Out-of-support rule for executions. The paper's LWL always answers with the normalised
#: kernel average (dominated by the nearest points far from the data); a policy that stops
#: instead never moves from an unfamiliar start, and advice cannot correct an execution that
#: never moved. So executions use the kernel estimate, flagged out-of-support in every tick's
#: record, and the safety layer still bounds it. ``--out-of-support zero`` restores the stop.
EXECUTION_FALLBACK: Fallback = "kernel"


def derive_policy(dataset: TrainingSource, *, sigma_inv: Sequence[float] | np.ndarray | None = None,
                  scheme: TuningScheme = DEFAULT_SCHEME,
                  fallback: Fallback = EXECUTION_FALLBACK) -> DerivedPolicy:
    """The LWL policy of the dataset's current D (see :func:`derive_from`)."""
    z, a, g = dataset.training_set()
    return derive_from(z, a, g, sigma_inv=sigma_inv, scheme=scheme, fallback=fallback)


def derive_from(z: np.ndarray, a: np.ndarray, g: np.ndarray, *,
                sigma_inv: Sequence[float] | np.ndarray | None = None,
                scheme: TuningScheme = DEFAULT_SCHEME,
                fallback: Fallback = EXECUTION_FALLBACK) -> DerivedPolicy:
    """The LWL policy of a training set ``(Z, A, groups)`` as a dataset gives it
    (demonstration points have groups > 0, advice points < 0). Sigma^-1 is ``sigma_inv``
    when given, else tuned by ``scheme`` (default: LOEO CV on the demonstration points only,
    bounded widths; cached per process by the content of the demonstrations)."""
    if len(z) == 0:
        raise DatasetError("the dataset holds no demonstration or advice points yet: record "
                           "demonstrations first (aopi teach)")
    n_groups = len(set(g.tolist()))
    tuning = None
    if sigma_inv is None:
        if scheme.targets == "demonstrations" and not np.any(g > 0):
            scheme = TuningScheme("all", scheme.width_bounds, scheme.max_targets, scheme.cv)
        tuning = tune_dataset(z, a, g, scheme)
        sigma_inv = tuning.sigma_inv
        log.info("tuned sigma_inv=%s (CV error %.4f, %s)", np.round(sigma_inv, 4),
                 tuning.cv_error, tuning.scheme)
    return DerivedPolicy(LWLPolicy(z, a, sigma_inv, fallback=fallback), tuning, len(z), n_groups,
                         scheme if tuning is not None else None)
