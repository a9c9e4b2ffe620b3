"""Runs and their points: recording them (:class:`RunRecorder`), reading them back, and
closing the runs left ``recording`` by dead processes (:class:`RunStore`, over
:class:`~aopi_hw.store.connection.DatasetFile`).

A run records the process recording it (pid, host, boot, process start); a run still
``recording`` whose process is gone is closed as ``interrupted`` on the next open for writing,
with a :class:`~aopi_hw.store.records.RunChange` by :data:`RECOVERY_WHO`. The status change
and its provenance record (:meth:`RunStore._set_status`, :meth:`RunStore._change`) are here
too, for that recovery; :mod:`aopi_hw.store.edits` uses them for the edits a person makes.
"""

from __future__ import annotations

import json
import logging
import math
import sqlite3
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from aopi_hw import __version__
from aopi_hw.errors import DatasetError
from aopi_hw.store.connection import DatasetFile, _now
from aopi_hw.store.ending import END_STATUSES, KEEPABLE_STATUSES, RunEnd, RunStatus
from aopi_hw.store.files import writer_alive, writer_identity
from aopi_hw.store.records import (
    RUN_KINDS,
    TEACHERS,
    RunInfo,
    RunKind,
    RunPoints,
    Teacher,
    _opt_bool,
    _opt_error,
    _vec,
)
from aopi_hw.store.schema import now_utc, sql_in

if TYPE_CHECKING:
    from aopi_hw.learning.operators import Segment

log = logging.getLogger(__name__)

#: The runs whose points are in D (an SQL condition on ``runs r``): complete demonstrations,
#: and unfinished ones the user chose to keep.
_TRAINING_RUN = (f"r.kind = 'demonstration' AND (r.status = '{RunStatus.COMPLETE}' OR "
                 f"(r.kept = 1 AND r.status IN ({sql_in(KEEPABLE_STATUSES)})))")
#: Who closes a dead process's run (the provenance record's ``who``).
RECOVERY_WHO = "aopi_hw (reopened after a crash)"
#: One ``points`` row as written: run id, idx, then floats (None where not recorded) and the
#: extra JSON text.
_PointRow = tuple[int | float | str | None, ...]


#: ``json.dumps(x, allow_nan=False)`` without building an encoder per call (per tick)
_encode_extra = json.JSONEncoder(allow_nan=False).encode


def _check_commit_every(commit_every: int | None) -> None:
    if commit_every is not None and (type(commit_every) is not int or commit_every < 1):
        raise DatasetError(f"commit_every must be an int >= 1 or None, got {commit_every!r}")


class RunRecorder:
    """Appends the points of one run, committing every ``commit_every`` ticks (1: each tick,
    a robot's default; None: once, when the run ends); ends it exactly once. Every point is
    checked when appended (bad input raises at once, whatever the batch); ticks not yet
    committed are committed by :meth:`flush`, :meth:`finish` and the context manager's exit.

    Used as a context manager, an exception inside the block ends the run as ``aborted``
    (and a normal exit as ``complete`` if still recording).
    """

    def __init__(self, dataset: RunStore, run_id: int, commit_every: int | None = 1) -> None:
        _check_commit_every(commit_every)
        self._ds = dataset
        self.run_id = run_id
        self.commit_every = commit_every
        self._next_idx = 0
        self._pending: list[_PointRow] = []
        self._open = True

    @property
    def n_points(self) -> int:
        """Points appended so far (committed or waiting for their batch's commit)."""
        return self._next_idx + len(self._pending)

    @property
    def committed_points(self) -> int:
        """Points committed to the file so far."""
        return self._next_idx

    def _row(
        self, t_s: float, obs: ArrayLike, action: ArrayLike, pose: ArrayLike,
        commanded: ArrayLike | None, measured: ArrayLike | None, extra: object, idx: int,
    ) -> _PointRow:
        if not (isinstance(t_s, (int, float, np.floating, np.integer))
                and math.isfinite(float(t_s))):
            raise DatasetError(f"t_s must be a finite number of seconds, got {t_s!r}")
        z = _vec(obs, 3, "obs")
        a = _vec(action, 2, "action")
        p = _vec(pose, 3, "pose")
        c: Sequence[float | None] = _vec(commanded, 2, "commanded", True) or [None, None]
        m: Sequence[float | None] = _vec(measured, 2, "measured", True) or [None, None]
        ex = None if extra is None else _encode_extra(extra)
        return (self.run_id, idx, float(t_s), *z, *a, *p, *c, *m, ex)

    def append(
        self, t_s: float, obs: ArrayLike, action: ArrayLike, pose: ArrayLike,
        commanded: ArrayLike | None = None, measured: ArrayLike | None = None,
        extra: object = None,
    ) -> int:
        """Record one tick (committed now, or with its batch: ``commit_every``); returns its
        idx (0, 1, ...).

        ``t_s`` s since the run's start; ``obs`` (3,); ``action`` (2,) the learning target;
        ``pose`` (3,); ``commanded`` / ``measured`` (2,) or None; ``extra`` JSON-able or None.
        """
        if not self._open:
            raise DatasetError(f"run {self.run_id} is finished; no more points can be appended")
        idx = self._next_idx + len(self._pending)
        self._pending.append(self._row(t_s, obs, action, pose, commanded, measured, extra,
                                       idx=idx))
        every = self.commit_every
        if every is not None and len(self._pending) >= every:
            self.flush()
        return idx

    def append_many(self, ticks: Iterable[Sequence[Any]]  # Any: a float, arrays, JSON, by place
                    ) -> list[int]:
        """Record several ticks (tuples in :meth:`append`'s argument order) and commit them,
        with any still waiting, in one transaction."""
        if not self._open:
            raise DatasetError(f"run {self.run_id} is finished; no more points can be appended")
        first = self.n_points
        rows = []
        for k, tick in enumerate(ticks):
            t_s, obs, action, pose, commanded, measured, extra = (
                list(tick) + [None] * (7 - len(tick)))[:7]
            rows.append(self._row(t_s, obs, action, pose, commanded, measured, extra,
                                  idx=first + k))
        self._pending += rows
        self.flush()
        return list(range(first, first + len(rows)))

    def flush(self) -> None:
        """Commit the ticks appended but not yet committed (one transaction)."""
        rows = self._pending
        if not rows:
            return
        with self._ds._write(durable=False) as con:
            con.executemany("INSERT INTO points VALUES (" + ",".join("?" * 16) + ")", rows)
        self._next_idx += len(rows)
        self._pending = []

    def finish(self, status: RunStatus = RunStatus.COMPLETE, *, end: RunEnd | None = None,
               final_pose: ArrayLike | None = None, final_pose_source: str | None = None,
               position_error_m: float | None = None, heading_error_rad: float | None = None,
               success: bool | None = None, end_pose_success: bool | None = None) -> None:
        """End the run (once only) with ``status`` 'complete', 'discarded', 'aborted' or
        'safety_stop', and what the episode knows of its end: ``end`` (the loop's
        :class:`~aopi_hw.store.ending.RunEnd`), ``final_pose`` (x_m, y_m, theta_rad) and its
        ``final_pose_source`` ('ground_truth' or 'odometry'), the final errors
        ``position_error_m`` (m, >= 0) and ``heading_error_rad`` (rad, >= 0), ``success``
        (the strict rule) and ``end_pose_success`` (the lenient one). Each may be None."""
        if status not in END_STATUSES:
            raise DatasetError(f"a run ends as one of {', '.join(END_STATUSES)}, "
                               f"got {status!r}")
        if not self._open:
            raise DatasetError(f"run {self.run_id} is already finished")
        if end is not None and not isinstance(end, RunEnd):
            raise DatasetError(f"end must be a RunEnd, got {end!r}")
        if final_pose_source not in (None, "ground_truth", "odometry"):
            raise DatasetError(f"final_pose_source must be 'ground_truth' or 'odometry', "
                               f"got {final_pose_source!r}")
        pose: Sequence[float | None] = (_vec(final_pose, 3, "final_pose", True)
                                        or [None, None, None])
        values = (RunStatus(status).value, _now(), None if end is None else end.reason.value,
                  None if end is None else end.detail, *pose, final_pose_source,
                  _opt_error(position_error_m, "position_error_m"),
                  _opt_error(heading_error_rad, "heading_error_rad"),
                  _opt_bool(success), _opt_bool(end_pose_success), self.run_id)
        self.flush()  # the points first: a run never ends with ticks still waiting
        with self._ds._write(durable=True) as con:
            cur = con.execute(
                "UPDATE runs SET status = ?, ended_utc = ?, end_reason = ?, end_detail = ?,"
                " final_x_m = ?, final_y_m = ?, final_theta_rad = ?, final_pose_source = ?,"
                " position_error_m = ?, heading_error_rad = ?, success = ?, end_pose_success = ?"
                " WHERE id = ? AND status = 'recording'", values)
            if cur.rowcount != 1:
                now = con.execute("SELECT status FROM runs WHERE id = ?", (self.run_id,)).fetchone()
                raise DatasetError(f"run {self.run_id} was closed by another process "
                                   f"(status {now[0] if now else 'gone'}); its points are kept")
        self._open = False

    def discard(self) -> None:
        """End the run as 'discarded' (kept for audit, never in the training set)."""
        self.finish(RunStatus.DISCARDED)

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if self._open:
            self.finish(RunStatus.ABORTED if exc_type is not None else RunStatus.COMPLETE)


class RunStore(DatasetFile):
    """The runs of a dataset file and their points: recording, reading, recovering after a
    crash (a base of :class:`~aopi_hw.store.dataset.Dataset`)."""

    # ------------------------------------------------------------------ runs
    def begin_run(
        self,
        kind: RunKind,
        teacher: Teacher,
        goal: ArrayLike,
        start_pose: ArrayLike,
        model: str,
        *,
        software_version: str = __version__,
        notes: str = "",
        meta: dict[str, object] | None = None,
        commit_every: int | None = 1,
    ) -> RunRecorder:
        """Start recording a run; returns its :class:`RunRecorder` (status 'recording').

        ``goal`` and ``start_pose`` are (x_m, y_m, theta_rad); ``model`` the robot model name.
        ``commit_every``: ticks per commit (1, the default: every tick; None: at the end).
        """
        _check_commit_every(commit_every)
        if kind not in RUN_KINDS:
            raise DatasetError(f"run kind must be one of {RUN_KINDS}, got {kind!r}")
        if teacher not in TEACHERS:
            raise DatasetError(f"teacher must be one of {TEACHERS}, got {teacher!r}")
        if not isinstance(model, str) or not model:
            raise DatasetError(f"robot model must be a non-empty string, got {model!r}")
        g = _vec(goal, 3, "goal")
        p = _vec(start_pose, 3, "start_pose")
        meta_json = json.dumps(meta or {}, allow_nan=False)
        with self._write(durable=False) as con:
            cur = con.execute(
                "INSERT INTO runs (kind, teacher, goal_x_m, goal_y_m, goal_theta_rad, start_x_m,"
                " start_y_m, start_theta_rad, robot_model, software_version, created_utc, status,"
                " notes, meta_json, writer_json) VALUES (?,?,?,?,?,?,?,?,?,?,?,'recording',?,?,?)",
                (kind, teacher, *g, *p, model, software_version, _now(), notes, meta_json,
                 json.dumps(writer_identity())),
            )
            run_id = int(cur.lastrowid or 0)
        return RunRecorder(self, run_id, commit_every)

    def _run_info(self, row: tuple[Any, ...]) -> RunInfo:  # Any: a sqlite3 row's columns
        final = None if row[18] is None else (row[18], row[19], row[20])
        return RunInfo(
            id=row[0], kind=row[1], teacher=row[2], goal=(row[3], row[4], row[5]),
            start_pose=(row[6], row[7], row[8]), robot_model=row[9], software_version=row[10],
            created_utc=row[11], ended_utc=row[12], status=RunStatus(row[13]), notes=row[14],
            meta=json.loads(row[15]), n_points=row[16], end_reason=row[17], end_detail=row[26],
            final_pose=final, final_pose_source=row[21], position_error_m=row[22],
            heading_error_rad=row[23], success=None if row[24] is None else bool(row[24]),
            end_pose_success=None if row[25] is None else bool(row[25]), kept=bool(row[27]),
            in_training=bool(row[28]), writer=json.loads(row[29]) if row[29] else None,
        )

    _RUN_SELECT = (
        "SELECT r.id, r.kind, r.teacher, r.goal_x_m, r.goal_y_m, r.goal_theta_rad, r.start_x_m,"
        " r.start_y_m, r.start_theta_rad, r.robot_model, r.software_version, r.created_utc,"
        " r.ended_utc, r.status, r.notes, r.meta_json,"
        " (SELECT count(*) FROM points p WHERE p.run_id = r.id), r.end_reason,"
        " r.final_x_m, r.final_y_m, r.final_theta_rad, r.final_pose_source, r.position_error_m,"
        " r.heading_error_rad, r.success, r.end_pose_success, r.end_detail, r.kept,"
        f" ({_TRAINING_RUN}), r.writer_json FROM runs r"
    )

    def runs(self, kind: RunKind | None = None, status: RunStatus | None = None) -> list[RunInfo]:
        """All runs (optionally of one kind / status), by id."""
        sql = self._RUN_SELECT + " WHERE 1=1"
        args: list[str] = []
        if kind is not None:
            sql += " AND r.kind = ?"
            args.append(kind)
        if status is not None:
            sql += " AND r.status = ?"
            args.append(RunStatus(status).value)
        return [self._run_info(r) for r in self._c.execute(sql + " ORDER BY r.id", args)]

    def run(self, run_id: int) -> RunInfo:
        """One run by id (:class:`DatasetError` if absent)."""
        row = self._c.execute(self._RUN_SELECT + " WHERE r.id = ?", (run_id,)).fetchone()
        if row is None:
            raise DatasetError(f"no run with id {run_id} in {self.path}")
        return self._run_info(row)

    def mark_interrupted(self, status: RunStatus = RunStatus.INTERRUPTED) -> list[int]:
        """End *every* run still 'recording' as ``status`` (default 'interrupted'), whether
        its process lives or not; returns their ids. Opening for writing already closes the
        runs of dead processes; this is for a caller who knows better (tests, tools)."""
        allowed = (*END_STATUSES, RunStatus.INTERRUPTED)
        if status not in allowed:
            raise DatasetError(f"a run ends as one of {', '.join(allowed)}, got {status!r}")
        self._ensure_writable()
        ids = [r[0] for r in self._c.execute("SELECT id FROM runs WHERE status = 'recording'")]
        for run_id in ids:
            self._set_status(run_id, RunStatus.RECORDING, RunStatus(status), action="interrupted",
                             who=RECOVERY_WHO,
                             reason="closed by mark_interrupted()")
        return ids

    def points(self, run_id: int) -> RunPoints:
        """The points of a run as arrays (empty arrays for a run without points)."""
        self.run(run_id)
        rows = self._c.execute("SELECT * FROM points WHERE run_id = ? ORDER BY idx",
                               (run_id,)).fetchall()
        num = np.array([r[1:15] for r in rows], dtype=float).reshape(len(rows), 14)
        return RunPoints(
            idx=num[:, 0].astype(np.int64),
            t_s=num[:, 1].copy(),
            observations=num[:, 2:5].copy(),
            actions=num[:, 5:7].copy(),
            poses=num[:, 7:10].copy(),
            commanded=num[:, 10:12].copy(),
            measured=num[:, 12:14].copy(),
            extra=[None if r[15] is None else json.loads(r[15]) for r in rows],
        )

    def run_segment(self, run_id: int) -> Segment:
        """A whole run as an :class:`aopi_hw.learning.operators.Segment` (for advice-operators)."""
        from aopi_hw.learning.operators import Segment

        info, pts = self.run(run_id), self.points(run_id)
        if pts.idx.size == 0:
            raise DatasetError(f"run {run_id} has no points")
        return Segment(pts.observations, pts.actions, pts.poses, np.array(info.goal), pts.t_s)

    # ------------------------------------------------------------------ status and provenance
    def _change(self, con: sqlite3.Connection, run_id: int, action: str, field: str,
                old: object, new: object, who: str, reason: str) -> int:
        cur = con.execute(
            "INSERT INTO run_changes (run_id, action, field, old_value, new_value, who, reason,"
            " created_utc) VALUES (?,?,?,?,?,?,?,?)",
            (run_id, action, field, None if old is None else str(old),
             None if new is None else str(new), who, reason, now_utc()))
        return int(cur.lastrowid or 0)

    def _set_status(self, run_id: int, old: str, new: str, *, action: str, who: str,
                    reason: str) -> None:
        with self._write(durable=True) as con:
            cur = con.execute("UPDATE runs SET status = ?, ended_utc = coalesce(ended_utc, ?)"
                              " WHERE id = ? AND status = ?", (new, now_utc(), run_id, old))
            if cur.rowcount != 1:
                raise DatasetError(f"run {run_id} changed while it was being edited; try again")
            self._change(con, run_id, action, "status", old, new, who, reason)

    # ------------------------------------------------------------------ recovery
    def _recover(self) -> bool:
        """Close the runs of dead processes (the :class:`DatasetFile` hook): read-only, whether
        there are any; once open for writing, close them (:meth:`_close_dead_recordings`)."""
        if not self._writable:
            return bool(self._dead_recordings())
        return bool(self._close_dead_recordings())

    def _dead_recordings(self) -> list[int]:
        """Runs still 'recording' whose process is gone (read only)."""
        rows = self._c.execute(
            "SELECT id, writer_json FROM runs WHERE status = 'recording'").fetchall()
        return [rid for rid, w in rows if writer_alive(json.loads(w) if w else None) is False]

    def _close_dead_recordings(self) -> list[int]:
        """Close as 'interrupted' the runs still 'recording' whose process is gone."""
        rows = self._c.execute(
            "SELECT id, writer_json FROM runs WHERE status = 'recording'").fetchall()
        closed = []
        for run_id, writer_json in rows:
            writer = json.loads(writer_json) if writer_json else None
            alive = writer_alive(writer)
            if alive is None:
                log.warning("run %d is recording on host %s; left as it is", run_id,
                            (writer or {}).get("host"))
                continue
            if alive:
                continue
            who = ("" if writer is None
                   else f" (process {writer.get('pid')} on {writer.get('host')})")
            self._set_status(run_id, RunStatus.RECORDING, RunStatus.INTERRUPTED,
                             action="interrupted",
                             who=RECOVERY_WHO,
                             reason="left recording by a process that ended without closing "
                                    f"it{who}")
            closed.append(run_id)
        if closed:
            log.warning("%s: run(s) %s were left recording by a crashed process: closed as "
                        "interrupted (points kept, not in D; `aopi relabel RUN --keep` keeps them)",
                        self.path, ", ".join(map(str, closed)))
        return closed
