"""Advice: a teacher's corrections of a run's segment, the points they synthesised, and the
training set D they join (:class:`AdviceStore`, over :class:`~aopi_hw.store.runs.RunStore`).

An advice record is never deleted: undoing it retracts it (its points leave D, the record
stays for audit). Giving the same advice twice while the first is in force is refused.
"""

from __future__ import annotations

import json
import sqlite3
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from aopi_hw.errors import DatasetError, DuplicateAdviceError
from aopi_hw.store.connection import _now
from aopi_hw.store.ending import RunStatus
from aopi_hw.store.records import AdviceRecord
from aopi_hw.store.runs import _TRAINING_RUN, RunStore

if TYPE_CHECKING:
    from aopi_hw.learning.operators import OperatorSpec


class SegmentPoints(Protocol):
    """What :meth:`Dataset.add_advice` reads of the corrected points (a
    :class:`~aopi_hw.learning.operators.Segment` or any object with these arrays)."""

    @property
    def observations(self) -> ArrayLike: ...

    @property
    def actions(self) -> ArrayLike: ...

    @property
    def poses(self) -> ArrayLike: ...


class AdviceStore(RunStore):
    """The advice records of a dataset file, their points, and D (a base of
    :class:`~aopi_hw.store.dataset.Dataset`)."""

    # ------------------------------------------------------------------ advice
    def add_advice(
        self, run_id: int, op: OperatorSpec | int | str, param: object, start: int, end: int,
        segment_out: SegmentPoints, advisor: str
    ) -> int:
        """Record advice and the points it synthesised, all or nothing; returns the advice id.

        The same operator, parameter and segment on the same run while an earlier record of it
        is in force raises :class:`~aopi_hw.errors.DuplicateAdviceError` naming that record.

        ``op``: an :class:`~aopi_hw.learning.operators.OperatorSpec` or its number/name.
        ``param``: the
        operator's parameter (JSON-able; a goal as 3 numbers). ``start:end``: the half-open
        segment of run ``run_id``. ``segment_out``: the corrected points (a Segment or any object
        with ``observations``, ``actions``, ``poses`` of length end - start). ``advisor``: who.
        """
        from aopi_hw.learning.operators import OperatorSpec, get

        spec = op if isinstance(op, OperatorSpec) else get(op)
        info = self.run(run_id)
        if info.status == RunStatus.RECORDING:
            raise DatasetError(f"run {run_id} is still recording; advise it once it has ended")
        if info.status == RunStatus.DISCARDED:
            raise DatasetError(f"run {run_id} is discarded; undo the discard first "
                               f"(aopi discard {run_id} --undo) to advise it")
        if not isinstance(advisor, str) or not advisor:
            raise DatasetError(f"advisor must be a non-empty string, got {advisor!r}")
        if not (isinstance(start, (int, np.integer)) and isinstance(end, (int, np.integer))
                and 0 <= start < end <= info.n_points):
            raise DatasetError(f"segment {start}:{end} is not within run {run_id}'s "
                               f"0:{info.n_points}")
        n = int(end - start)
        z = np.asarray(segment_out.observations, dtype=float)
        a = np.asarray(segment_out.actions, dtype=float)
        p = np.asarray(segment_out.poses, dtype=float)
        if z.shape != (n, 3) or a.shape != (n, 2) or p.shape != (n, 3):
            raise DatasetError(
                f"segment_out must hold {n} points (obs (n,3), actions (n,2), poses (n,3)); "
                f"got {z.shape}, {a.shape}, {p.shape}"
            )
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(a)) and np.all(np.isfinite(p))):
            raise DatasetError("advice points must be finite")
        if isinstance(param, np.ndarray):
            param = param.tolist()
        try:
            param_json = json.dumps(param, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise DatasetError(f"advice parameter must be JSON-able, got {param!r}") from exc
        key = (run_id, spec.number, param_json, int(start), int(end))
        self._refuse_duplicate(self._c, key)  # before writing anything: a refusal changes no byte
        with self._write(durable=True) as con:
            self._refuse_duplicate(con, key)  # again inside the transaction: no race
            cur = con.execute(
                "INSERT INTO advice (run_id, op_number, op_name, parameter_json, seg_start,"
                " seg_end, advisor, created_utc) VALUES (?,?,?,?,?,?,?,?)",
                (run_id, spec.number, spec.name, param_json, int(start), int(end), advisor, _now()),
            )
            advice_id = int(cur.lastrowid or 0)
            con.executemany(
                "INSERT INTO advice_points VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                [
                    (advice_id, k, int(start) + k, *z[k].tolist(), *a[k].tolist(), *p[k].tolist())
                    for k in range(n)
                ],
            )
        return advice_id

    def _refuse_duplicate(self, con: sqlite3.Connection,
                          key: tuple[int, int, str, int, int]) -> None:
        same = con.execute(
            "SELECT * FROM advice WHERE run_id = ? AND op_number = ? AND parameter_json = ?"
            " AND seg_start = ? AND seg_end = ? AND retracted_utc IS NULL", key).fetchone()
        if same is not None:
            rec = self._advice(same)
            raise DuplicateAdviceError(
                f"the same advice is already in D: #{rec.id} (op {rec.op_number} "
                f"{rec.op_name} on {rec.seg_start}:{rec.seg_end} of run {rec.run_id}, by "
                f"{rec.advisor} at {rec.created_utc}); nothing added (undo #{rec.id} first "
                "to give it again)")

    def _advice(self, row: tuple[Any, ...]) -> AdviceRecord:  # Any: a sqlite3 row's columns
        return AdviceRecord(row[0], row[1], row[2], row[3], json.loads(row[4]), row[5], row[6],
                            row[7], row[8], row[9])

    def advice_list(self, run_id: int | None = None, *,
                    include_retracted: bool = True) -> list[AdviceRecord]:
        """Advice records (of one run, optionally without retracted ones), by id."""
        sql, args = "SELECT * FROM advice WHERE 1=1", []
        if run_id is not None:
            sql += " AND run_id = ?"
            args.append(run_id)
        if not include_retracted:
            sql += " AND retracted_utc IS NULL"
        return [self._advice(r) for r in self._c.execute(sql + " ORDER BY id", args)]

    def advice(self, advice_id: int) -> AdviceRecord:
        """One advice record by id (:class:`DatasetError` if absent)."""
        row = self._c.execute("SELECT * FROM advice WHERE id = ?", (advice_id,)).fetchone()
        if row is None:
            raise DatasetError(f"no advice with id {advice_id} in {self.path}")
        return self._advice(row)

    def advice_points(self, advice_id: int) -> dict[str, np.ndarray]:
        """The points of one advice record: source_idx (n,), observations, actions, poses."""
        self.advice(advice_id)
        rows = self._c.execute(
            "SELECT source_idx, z0, z1, z2, v_mps, w_radps, x_m, y_m, theta_rad FROM advice_points"
            " WHERE advice_id = ? ORDER BY idx", (advice_id,)
        ).fetchall()
        num = np.array(rows, dtype=float).reshape(len(rows), 9)
        return {
            "source_idx": num[:, 0].astype(np.int64),
            "observations": num[:, 1:4].copy(),
            "actions": num[:, 4:6].copy(),
            "poses": num[:, 6:9].copy(),
        }

    def undo_advice(self, advice_id: int) -> None:
        """Retract an advice record (its points leave D; the record stays for audit).

        Retracting an already retracted record is an error (there is no undo of an undo;
        give the advice again instead).
        """
        rec = self.advice(advice_id)
        if rec.retracted:
            raise DatasetError(f"advice {advice_id} was already retracted at {rec.retracted_utc}")
        with self._write(durable=True) as con:
            con.execute("UPDATE advice SET retracted_utc = ? WHERE id = ?", (_now(), advice_id))

    # ------------------------------------------------------------------ training set
    def training_set(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """D as (Z (N, 3), A (N, 2), groups (N,) int64).

        Points of complete demonstration runs and of unfinished ones the user kept (group =
        run id, > 0), then points of advice not retracted on runs not discarded (group =
        -advice id, < 0: each advice record is its own execution group).
        """
        demo = self._c.execute(
            "SELECT p.z0, p.z1, p.z2, p.v_mps, p.w_radps, p.run_id"
            " FROM points p JOIN runs r ON r.id = p.run_id"
            f" WHERE {_TRAINING_RUN} ORDER BY p.run_id, p.idx"
        ).fetchall()
        adv = self._c.execute(
            "SELECT q.z0, q.z1, q.z2, q.v_mps, q.w_radps, -q.advice_id FROM advice_points q"
            " JOIN advice a ON a.id = q.advice_id JOIN runs r ON r.id = a.run_id"
            " WHERE a.retracted_utc IS NULL AND r.status != 'discarded' ORDER BY q.advice_id, q.idx"
        ).fetchall()
        num = np.array(demo + adv, dtype=float).reshape(len(demo) + len(adv), 6)
        return num[:, 0:3].copy(), num[:, 3:5].copy(), num[:, 5].astype(np.int64)
