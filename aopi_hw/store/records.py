"""The records :class:`aopi_hw.store.dataset.Dataset` returns (runs, provenance, points, advice)
and the value checks its writers share."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, TypeAlias, cast, get_args, overload

import numpy as np
from numpy.typing import ArrayLike

from aopi_hw.errors import DatasetError
from aopi_hw.store.ending import EndReason, RunEnd, RunStatus

#: A JSON document (a run's meta, results.json, a command's --json output): its values are of
#: any JSON shape, read by key where they are used.
JSONDict: TypeAlias = dict[str, Any]  # Any: JSON values
#: What a run is, and who drove it.
RunKind = Literal["demonstration", "execution"]
Teacher = Literal["synthetic", "human", "policy"]
#: Their values, as the dataset checks them (the schema's CHECKs name the same).
RUN_KINDS: tuple[str, ...] = get_args(RunKind)
TEACHERS: tuple[str, ...] = get_args(Teacher)

__all__ = ["AdviceRecord", "RunChange", "RunInfo", "RunPoints"]


@dataclass(frozen=True)
class RunInfo:
    """One row of ``runs``. Poses and goals are (x_m, y_m, theta_rad) tuples.

    Schema 2 added how the run ended (``end_reason``, ``end_detail``: see
    :class:`~aopi_hw.store.ending.RunEnd`), its final pose (ground truth in simulation, else
    odometry: ``final_pose_source``), the final errors (m, rad), ``success`` (the strict rule)
    and ``end_pose_success`` (the lenient one); all None for runs recorded before, while
    recording and for interrupted runs. ``kept``: an unfinished demonstration the user keeps
    in D; ``in_training``: whether its points are in D now.
    """

    id: int
    kind: str
    teacher: str
    goal: tuple[float, float, float]
    start_pose: tuple[float, float, float]
    robot_model: str
    software_version: str
    created_utc: str
    ended_utc: str | None
    status: RunStatus
    notes: str
    meta: JSONDict
    n_points: int
    end_reason: str | None = None
    end_detail: str | None = None
    final_pose: tuple[float, float, float] | None = None
    final_pose_source: str | None = None
    position_error_m: float | None = None
    heading_error_rad: float | None = None
    success: bool | None = None
    end_pose_success: bool | None = None
    kept: bool = False
    in_training: bool = False
    writer: JSONDict | None = None

    @property
    def end(self) -> RunEnd | None:
        """The typed end (None when not recorded, or not a reason this software knows)."""
        if self.end_reason is None:
            return None
        try:
            return RunEnd(EndReason(self.end_reason), self.end_detail)
        except ValueError:
            return None


@dataclass(frozen=True)
class RunChange:
    """One row of ``run_changes``: ``action`` (discard, restore, relabel, keep, unkeep,
    interrupted) changed ``field`` of run ``run_id`` from ``old_value`` to ``new_value``."""

    id: int
    run_id: int
    action: str
    field: str
    old_value: str | None
    new_value: str | None
    who: str
    reason: str
    created_utc: str

    def to_dict(self) -> dict[str, object]:
        return {"id": self.id, "run_id": self.run_id, "action": self.action, "field": self.field,
                "old": self.old_value, "new": self.new_value, "who": self.who,
                "reason": self.reason, "created_utc": self.created_utc}


@dataclass(frozen=True)
class RunPoints:
    """The points of one run as arrays (all of length n, in idx order).

    ``commanded`` / ``measured`` are (n, 2) with NaN where not recorded; ``extra`` holds the
    decoded JSON per point (None where absent).
    """

    idx: np.ndarray
    t_s: np.ndarray
    observations: np.ndarray
    actions: np.ndarray
    poses: np.ndarray
    commanded: np.ndarray
    measured: np.ndarray
    extra: list[object]


@dataclass(frozen=True)
class AdviceRecord:
    """One row of ``advice``; ``seg_start:seg_end`` is half-open over the run's points."""

    id: int
    run_id: int
    op_number: int
    op_name: str
    parameter: object
    seg_start: int
    seg_end: int
    advisor: str
    created_utc: str
    retracted_utc: str | None

    @property
    def retracted(self) -> bool:
        return self.retracted_utc is not None


@overload
def _vec(x: ArrayLike | None, n: int, name: str,
         allow_none: Literal[False] = False) -> list[float]: ...
@overload
def _vec(x: ArrayLike | None, n: int, name: str, allow_none: bool) -> list[float] | None: ...
def _vec(x: ArrayLike | None, n: int, name: str, allow_none: bool = False) -> list[float] | None:
    """``x`` as ``n`` finite floats; None only where ``allow_none`` (else DatasetError)."""
    if x is None:
        if allow_none:
            return None
        raise DatasetError(f"{name} is required")
    # the recorder's hot path (five vectors a tick): a flat tuple, list or float array of
    # the right length needs no numpy round trip; the same floats as the general path
    tx: type = type(x)   # exact types: a subclass takes the general path
    if tx in (tuple, list):
        seq = cast("Sequence[Any]", x)  # Any: elements of any kind, float() judges them
        vals: list[float] | None = None
        if len(seq) == n:
            try:
                vals = [float(v) for v in seq]
            except (TypeError, ValueError):
                vals = None  # the general path says what is wrong
        if vals is not None and all(map(math.isfinite, vals)):
            return vals
    elif tx is np.ndarray:
        arr0 = cast("np.ndarray", x)
        if arr0.shape == (n,) and arr0.dtype == np.float64:
            floats: list[float] = arr0.tolist()
            if all(map(math.isfinite, floats)):
                return floats
    arr = np.asarray(x, dtype=float).reshape(-1)
    if arr.shape != (n,):
        raise DatasetError(f"{name} must have {n} values, got shape {np.shape(x)}")
    if not np.all(np.isfinite(arr)):
        raise DatasetError(f"{name} must be finite, got {arr.tolist()}")
    return [float(v) for v in arr]


def _opt_error(value: float | None, name: str) -> float | None:
    if value is None:
        return None
    v = float(value)
    if not (math.isfinite(v) and v >= 0):
        raise DatasetError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


def _opt_bool(value: bool | None) -> int | None:
    return None if value is None else int(bool(value))
