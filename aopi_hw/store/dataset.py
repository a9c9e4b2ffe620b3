"""The dataset store: runs, their points, advice and the points advice synthesised (SQLite).

One file holds everything a teacher produced. ``D`` (the training set) is the points of every
*complete demonstration* run (and of unfinished demonstrations the user chose to keep) plus
the points of every advice record not retracted whose run is not discarded.

Opening (``Dataset.open(path, mode=...)``):

* ``mode="r"``: read-only. SQLite opens the file through a ``file:...?mode=ro`` URI, so no
  byte of it changes and no file is created beside it (a file at rest in WAL mode, written
  by an older version, is opened ``immutable``: meant for one-shot reads). Any write raises
  :class:`~aopi_hw.errors.ReadOnlyDatasetError`. A missing or empty file is an error.
* ``mode="w"``: an existing dataset, read-only until the first write; the first write
  reopens it for writing (migrating an older schema). Runs left ``recording`` by a dead
  process are closed as ``interrupted`` at once (at open). Otherwise a command that ends up
  not writing (a refused change included) changes no byte.
* ``mode="c"``: as ``"w"``, and a missing or empty file is made a new dataset at once.
  ``create=True`` / ``False`` (the older keyword) mean ``"c"`` / ``"w"``.

Checks and safety:

* Ours or not: the first 100 bytes (the SQLite header) are read as a plain file before SQLite
  touches anything (:func:`aopi_hw.store.files.inspect_file`). A file that is not SQLite,
  has another ``PRAGMA application_id``, a newer ``user_version`` than :data:`SCHEMA_VERSION`
  or fewer bytes than its header says raises and is left untouched.
* Sound or not: every open runs ``PRAGMA quick_check`` within
  :data:`~aopi_hw.store.files.CHECK_BUDGET_S`; a damaged file raises
  :class:`~aopi_hw.errors.DamagedDatasetError` (its message says how to save what is
  readable: :meth:`Dataset.salvage`) and is never written.
* WAL mode while written, every write one transaction. Points are committed per tick with
  ``synchronous=NORMAL``: in WAL mode a committed transaction survives a crash of the process
  (SIGKILL included); only a power cut may lose the last few ticks. A recorder may commit
  every ``commit_every`` ticks instead (:meth:`Dataset.begin_run`): lockstep simulations do
  (:func:`aopi_hw.control.episode.run_episode`), since a crashed simulated run is re-run from its
  seed; a robot's run commits every tick. Ending a run, advice and
  run edits (a person's decisions) are committed with ``synchronous=FULL``. The last writer
  to close puts the file back into rollback-journal mode, so that read-only opens need no
  -wal/-shm files.
* Crashes: a run records the process recording it (pid, host, boot, process start); a run
  still ``recording`` whose process is gone is closed as ``interrupted`` on the next open for
  writing: its points stay, listed, outside D unless kept (:meth:`Dataset.keep`).
* Nothing is deleted: discarding, restoring, relabelling and keeping a run change its row and
  add a :class:`RunChange` (who, when, why, old and new value) to ``run_changes``.
* No pickle, no eval: extra data is JSON text.

The schema (``PRAGMA user_version`` 2) and its migrations are in :mod:`aopi_hw.store.schema`;
see ``docs/learning.md``.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import sqlite3
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike

from aopi_hw import __version__
from aopi_hw.errors import (
    DamagedDatasetError,
    DatasetError,
    DuplicateAdviceError,
    ReadOnlyDatasetError,
    SchemaVersionError,
)
from aopi_hw.store.edits import RunEdits
from aopi_hw.store.ending import END_STATUSES, RunEnd, RunStatus
from aopi_hw.store.files import (
    CHECK_BUDGET_S,
    FileState,
    close_later,
    file_key,
    hold,
    inspect_file,
    let_go,
    open_error,
    quick_check,
    read_only_uri,
    wal_path,
    writer_alive,
    writer_identity,
)
from aopi_hw.store.records import (
    AdviceRecord,
    RunChange,
    RunInfo,
    RunKind,
    RunPoints,
    Teacher,
    _opt_bool,
    _opt_error,
    _vec,
)
from aopi_hw.store.schema import APPLICATION_ID, MIGRATIONS, SCHEMA_VERSION, legacy_views, now_utc

if TYPE_CHECKING:
    from aopi_hw.learning.operators import OperatorSpec, Segment

__all__ = [
    "APPLICATION_ID",
    "MIGRATIONS",
    "SCHEMA_VERSION",
    "AdviceRecord",
    "Dataset",
    "RunChange",
    "RunInfo",
    "RunPoints",
    "RunRecorder",
]

log = logging.getLogger(__name__)

OpenMode = Literal["r", "w", "c"]
_KINDS = ("demonstration", "execution")
_TEACHERS = ("synthetic", "human", "policy")
#: How a recorder may end a run ('interrupted' is only set on reopening after a crash).
_TRAINING_RUN = ("r.kind = 'demonstration' AND (r.status = 'complete' OR (r.kept = 1 AND "
                 "r.status IN ('aborted', 'safety_stop', 'interrupted')))")
#: Who closes a dead process's run (the provenance record's ``who``).
RECOVERY_WHO = "aopi_hw (reopened after a crash)"
#: One ``points`` row as written: run id, idx, then floats (None where not recorded) and the
#: extra JSON text.
_PointRow = tuple[int | float | str | None, ...]


class SegmentPoints(Protocol):
    """What :meth:`Dataset.add_advice` reads of the corrected points (a
    :class:`~aopi_hw.learning.operators.Segment` or any object with these arrays)."""

    @property
    def observations(self) -> ArrayLike: ...

    @property
    def actions(self) -> ArrayLike: ...

    @property
    def poses(self) -> ArrayLike: ...


def _now() -> str:
    return now_utc()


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

    def __init__(self, dataset: Dataset, run_id: int, commit_every: int | None = 1) -> None:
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


class Dataset(RunEdits):
    """An aopi_hw dataset file (see the module doc). Use as a context manager.

    ``mode``: "r" read-only, "w" an existing dataset (written from the first write on), "c"
    as "w" and create a missing or empty file. Without ``mode``, ``create`` picks "c" (True)
    or "w" (False). ``check_budget_s``: time allowed for the open-time ``quick_check``.
    """

    def __init__(self, path: str | os.PathLike[str], *, create: bool = True,
                 mode: OpenMode | None = None, check_budget_s: float = CHECK_BUDGET_S) -> None:
        self.path = Path(path)
        self.mode: OpenMode = mode if mode is not None else ("c" if create else "w")
        if self.mode not in ("r", "w", "c"):
            raise ValueError(f"mode must be 'r', 'w' or 'c', got {mode!r}")
        self._con: sqlite3.Connection | None = None
        self._writable = False
        self._immutable = False  # the connection was opened immutable (see close())
        self._key: tuple[int, int] | None = None
        self.checked_whole = False
        state = inspect_file(self.path)
        if state.kind == "dataset" and not self._open_for_reading(state.wal, check_budget_s):
            state = FileState("empty")  # no schema after all (read under SQLite's lock)
        if state.kind != "dataset":
            if self.mode != "c":
                raise DatasetError(self._missing_message(state.kind))
            self._open_for_writing(fresh=True)
            self.checked_whole = True
            return
        if self.mode != "r" and self._dead_recordings():
            self._open_for_writing()  # opened for writing: close a crash's leftovers now

    @classmethod
    def open(cls, path: str | os.PathLike[str], create: bool = True, *,
             mode: OpenMode | None = None) -> Dataset:
        """Open the dataset at ``path``: ``mode`` "r" (read-only), "w" or "c" (see the class);
        without ``mode``, ``create`` True is "c" and False is "w"."""
        return cls(path, create=create, mode=mode)

    @classmethod
    def open_readonly(cls, path: str | os.PathLike[str]) -> Dataset:
        """``Dataset.open(path, mode="r")``: never writes, never creates a file."""
        return cls(path, mode="r")

    @classmethod
    def check_path(cls, path: str | os.PathLike[str], mode: OpenMode = "c") -> None:
        """Everything :meth:`open` with ``mode`` would check, without creating or writing
        anything: a command calls it before it opens the robot, then opens the dataset once
        every other precondition holds (so a failed command leaves no new file behind)."""
        p = Path(path)
        state = inspect_file(p)
        if state.kind == "dataset":
            cls(p, mode="r").close()
            if mode != "r" and not os.access(p, os.W_OK):
                raise DatasetError(f"{p} is not writable (permissions)")
        elif mode != "c":
            raise DatasetError(cls._missing_text(p, state.kind))
        else:
            parent = p.parent if str(p.parent) else Path(".")
            if not parent.is_dir():
                raise DatasetError(f"cannot create {p}: {parent} is not a directory")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise DatasetError(f"cannot create {p}: {parent} is not writable")

    @property
    def read_only(self) -> bool:
        """True while nothing can have been written through this object."""
        return not self._writable

    def _missing_message(self, kind: str) -> str:
        return self._missing_text(self.path, kind)

    @staticmethod
    def _missing_text(path: Path, kind: str) -> str:
        if kind == "missing":
            return (f"{path} does not exist (record demonstrations into a new dataset "
                    f"with `aopi teach --dataset {path}`)")
        return (f"{path} is an empty file, not a dataset yet (`aopi teach --dataset "
                f"{path}` records into it); left unchanged")

    # ------------------------------------------------------------------ opening
    def _open_for_reading(self, wal: bool, budget_s: float) -> bool:
        """Open the read connection and check the file; False (and nothing open) when it
        holds no schema yet."""
        no_wal = not wal_path(self.path).exists()
        if wal and no_wal and self.mode != "r":
            # A file at rest in WAL mode (written by an older version): a read-only
            # connection would leave -wal/-shm files behind, an immutable one would not see
            # other writers; a read-write connection that writes nothing removes them on close.
            con = sqlite3.connect(str(self.path), isolation_level=None, timeout=10.0)
        else:
            self._immutable = wal and no_wal
            con = sqlite3.connect(read_only_uri(self.path, immutable=self._immutable), uri=True,
                                  isolation_level=None, timeout=10.0)
        self._key = file_key(self.path)
        hold(self._key)
        try:
            self.checked_whole = quick_check(con, self.path, budget_s)
            version = int(con.execute("PRAGMA user_version").fetchone()[0])
            if version > SCHEMA_VERSION:  # only reachable if the header was stale
                raise SchemaVersionError(f"{self.path} has schema {version}, newer than ours")
            if version == 0:
                if con.execute("SELECT count(*) FROM sqlite_schema").fetchone()[0] == 0:
                    self._drop(con)
                    return False
                raise DamagedDatasetError(f"{self.path} is marked as an aopi_hw dataset but "
                                          "holds no schema version (its creation was cut "
                                          "short?); left unchanged")
            legacy_views(con, version)
        except sqlite3.DatabaseError as exc:
            self._drop(con)
            raise open_error(self.path, exc) from exc
        except BaseException:
            self._drop(con)
            raise
        self._con = con
        return True

    def _drop(self, con: sqlite3.Connection) -> None:
        """Close ``con`` and let go of the file (an immutable connection's descriptor is
        closed only when no other connection of this process has the file open)."""
        key, self._key = self._key, None
        if key is None:
            con.close()
            return
        if self._immutable:
            let_go(key)
            close_later(key, con.close)
        else:
            con.close()
            let_go(key)

    def _open_for_writing(self, fresh: bool = False) -> None:
        """(Re)open with a read-write connection: migrate, WAL, close dead recordings."""
        if not fresh:
            state = inspect_file(self.path)  # the file may have changed since it was read
            if state.kind != "dataset":
                raise DatasetError(self._missing_message(state.kind))
        con = sqlite3.connect(str(self.path), isolation_level=None, timeout=10.0)
        if self._key is None:  # a new file: counted from now on
            self._key = file_key(self.path)
            hold(self._key)
        try:
            if fresh:
                con.execute(f"PRAGMA application_id = {APPLICATION_ID}")
            while True:
                # the version is read under the write lock: a process creating or migrating
                # the same file at the same moment is waited for, never repeated
                con.execute("BEGIN IMMEDIATE")
                try:
                    v = int(con.execute("PRAGMA user_version").fetchone()[0])
                    if v > SCHEMA_VERSION:
                        raise SchemaVersionError(f"{self.path} has schema {v}, newer than ours")
                    if v == SCHEMA_VERSION:
                        con.execute("COMMIT")
                        break
                    MIGRATIONS[v](con)
                    con.execute("INSERT INTO migrations VALUES (?, ?, ?)",
                                (v + 1, _now(), __version__))
                    con.execute(f"PRAGMA user_version = {v + 1}")
                    con.execute("COMMIT")
                except BaseException:
                    con.execute("ROLLBACK")
                    raise
                log.info("migrated %s from schema %d to %d", self.path, v, v + 1)
            mode = con.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            if mode.lower() != "wal":
                log.warning("%s: journal mode is %s, not WAL", self.path, mode)
            con.execute("PRAGMA synchronous = NORMAL")
            con.execute("PRAGMA foreign_keys = ON")
        except sqlite3.DatabaseError as exc:
            con.close()
            if self._con is None:
                self._drop_key()
            raise open_error(self.path, exc) from exc
        except BaseException:
            con.close()
            if self._con is None:
                self._drop_key()
            raise
        old, self._con, self._writable = self._con, con, True
        if old is not None:
            if self._immutable and self._key is not None:
                close_later(self._key, old.close)  # this Dataset still holds the file
            else:
                old.close()
        self._immutable = False
        self._close_dead_recordings()

    def _drop_key(self) -> None:
        key, self._key = self._key, None
        if key is not None:
            let_go(key)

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

    # ------------------------------------------------------------------ plumbing
    @property
    def _c(self) -> sqlite3.Connection:
        if self._con is None:
            raise DatasetError(f"dataset {self.path} is closed")
        return self._con

    class _Tx:
        def __init__(self, ds: Dataset, durable: bool) -> None:
            self.ds, self.durable = ds, durable

        def __enter__(self) -> sqlite3.Connection:
            self.ds._ensure_writable()
            con = self.ds._c
            if self.durable:
                con.execute("PRAGMA synchronous = FULL")
            con.execute("BEGIN IMMEDIATE")
            return con

        def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
            con = self.ds._c
            try:
                if exc_type is None:
                    con.execute("UPDATE meta SET value = CAST(value AS INTEGER) + 1"
                                " WHERE key = 'revision'")
                    con.execute("COMMIT")
                else:
                    con.execute("ROLLBACK")
            finally:
                if self.durable:
                    con.execute("PRAGMA synchronous = NORMAL")

    def _ensure_writable(self) -> None:
        if self._writable:
            return
        if self._con is None:
            raise DatasetError(f"dataset {self.path} is closed")
        if self.mode == "r":
            raise ReadOnlyDatasetError(f"{self.path} was opened read-only; nothing was written")
        self._open_for_writing()

    def _write(self, durable: bool) -> Dataset._Tx:
        return Dataset._Tx(self, durable)

    def close(self) -> None:
        """Close the file (idempotent). The last writer leaves it in rollback-journal mode."""
        if self._con is None:
            return
        con, self._con = self._con, None
        try:
            if self._writable:
                try:  # only succeeds with no other connection open; never waits for one
                    con.execute("PRAGMA busy_timeout = 0")
                    con.execute("PRAGMA journal_mode = DELETE")
                except sqlite3.OperationalError:
                    pass
        finally:
            self._drop(con)

    def __enter__(self) -> Dataset:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self.close()

    @property
    def version(self) -> int:
        """A counter that changes with every committed change (also by other processes)."""
        return int(self._c.execute("SELECT value FROM meta WHERE key = 'revision'").fetchone()[0])

    @property
    def schema_version(self) -> int:
        """``PRAGMA user_version`` of the open file (an older file read without writing
        keeps its version; it is migrated by the first write)."""
        return int(self._c.execute("PRAGMA user_version").fetchone()[0])

    def integrity_check(self) -> str:
        """SQLite's full ``PRAGMA integrity_check`` ('ok' when healthy; no time budget)."""
        try:
            return "; ".join(str(r[0]) for r in self._c.execute("PRAGMA integrity_check(20)"))
        except sqlite3.DatabaseError as exc:
            return str(exc)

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
        if kind not in _KINDS:
            raise DatasetError(f"run kind must be one of {_KINDS}, got {kind!r}")
        if teacher not in _TEACHERS:
            raise DatasetError(f"teacher must be one of {_TEACHERS}, got {teacher!r}")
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

    # ------------------------------------------------------------------ export
    #: (table, SQL filter for one run) of the exported tables, in export order.
    _EXPORT_TABLES: tuple[tuple[str, str], ...] = (
        ("runs", "id = ?"),
        ("points", "run_id = ?"),
        ("advice", "run_id = ?"),
        ("advice_points", "advice_id IN (SELECT id FROM advice WHERE run_id = ?)"),
        ("run_changes", "run_id = ?"),
    )

    def _table(self, name: str, where: str | None = None, run_id: int | None = None
               ) -> tuple[list[str], list[tuple[object, ...]]]:
        # name and where come from the fixed _EXPORT_TABLES, never from a caller
        if run_id is None:
            cur = self._c.execute(f"SELECT * FROM {name}")
        else:
            cur = self._c.execute(f"SELECT * FROM {name} WHERE {where}", (int(run_id),))
        return [d[0] for d in cur.description], cur.fetchall()

    def export_npz(self, path: str | os.PathLike[str], *, run_id: int | None = None) -> Path:
        """Write every table plus D to ``path`` (.npz; loads with ``allow_pickle=False``).

        Keys are ``<table>.<column>`` (text columns as unicode arrays, NULL -> NaN or '') and
        ``train.Z``, ``train.A``, ``train.groups``. With ``run_id``: only that run's rows
        (its ``runs`` row, its points, its advice and their points, its provenance) and no
        ``train.*`` keys.
        """
        if run_id is not None:
            self.run(run_id)
        arrays: dict[str, np.ndarray] = {}
        for name, where in self._EXPORT_TABLES:
            cols, rows = self._table(name, where, run_id)
            for j, col in enumerate(cols):
                vals = [r[j] for r in rows]
                if any(isinstance(v, str) for v in vals):
                    arrays[f"{name}.{col}"] = np.array(["" if v is None else v for v in vals],
                                                       dtype=np.str_)
                else:
                    arrays[f"{name}.{col}"] = np.array([np.nan if v is None else v for v in vals],
                                                       dtype=float)
        if run_id is None:
            z, a, g = self.training_set()
            arrays.update({"train.Z": z, "train.A": a, "train.groups": g})
        out = Path(path)
        with open(out, "wb") as fh:
            np.savez(fh, **arrays)  # type: ignore[arg-type]
        return out

    def export_csv(self, directory: str | os.PathLike[str], *,
                   run_id: int | None = None) -> list[Path]:
        """Write ``runs.csv``, ``points.csv``, ``advice.csv``, ``advice_points.csv``,
        ``run_changes.csv`` (provenance) and ``training_set.csv`` (z0, z1, z2, v_mps, w_radps,
        group) into ``directory``.
        With ``run_id``: the same files (same columns) holding only that run's rows, and no
        ``training_set.csv``."""
        if run_id is not None:
            self.run(run_id)
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        written = []
        for name, where in self._EXPORT_TABLES:
            cols, rows = self._table(name, where, run_id)
            written.append(self._write_csv(d / f"{name}.csv", cols, rows))
        if run_id is None:
            z, a, g = self.training_set()
            rows2 = [(*z[i].tolist(), *a[i].tolist(), int(g[i])) for i in range(len(g))]
            written.append(self._write_csv(d / "training_set.csv",
                                           ["z0", "z1", "z2", "v_mps", "w_radps", "group"], rows2))
        return written

    @staticmethod
    def _write_csv(path: Path, cols: Sequence[str], rows: Iterable[Sequence[object]]) -> Path:
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            for r in rows:
                w.writerow(["" if v is None else (repr(v) if isinstance(v, float) else v)
                            for v in r])
        return path
