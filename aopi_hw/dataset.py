"""The dataset store: runs, their points, advice and the points advice synthesised (SQLite).

One file holds everything a teacher produced. ``D`` (the training set) is the points of every
*complete demonstration* run plus the points of every advice record not retracted.

Safety:

* Ours or not: the first 100 bytes (the SQLite header) are read as a plain file before SQLite
  touches anything. A file that is not SQLite, has another ``PRAGMA application_id`` (and
  is not an empty database), or a newer ``user_version`` than :data:`SCHEMA_VERSION` raises
  :class:`~aopi_hw.errors.ForeignDatabaseError` / :class:`~aopi_hw.errors.SchemaVersionError`
  and no byte of it (nor a -wal/-shm file) is written.
* WAL mode; every write is one transaction. Points are committed per tick with
  ``synchronous=NORMAL``: in WAL mode a committed transaction survives a crash of the process
  (SIGKILL included) and the file can never be corrupted; only a power cut may lose the last
  few ticks. Ending a run and adding or retracting advice (a teacher's decision) is committed
  with ``synchronous=FULL`` so it survives a power cut as well.
* New files are created in rollback-journal mode and switched to WAL once the header
  (application_id, schema) is written, so the header never lives only in a WAL.
* No pickle, no eval: extra data is JSON text.

Schema v1 (``PRAGMA user_version``): tables ``meta`` (key/value), ``migrations``, ``runs``,
``points``, ``advice``, ``advice_points``; see ``docs/learning.md``. :data:`MIGRATIONS` holds the
functions from version v to v+1 (index v); v0 -> v1 creates the schema.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import sqlite3
import struct
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterable, Literal, Sequence

import numpy as np
from numpy.typing import ArrayLike

from aopi_hw import __version__
from aopi_hw.errors import DatasetError, ForeignDatabaseError, SchemaVersionError

__all__ = [
    "APPLICATION_ID",
    "MIGRATIONS",
    "SCHEMA_VERSION",
    "AdviceRecord",
    "Dataset",
    "RunInfo",
    "RunPoints",
    "RunRecorder",
]

log = logging.getLogger(__name__)

#: ``PRAGMA application_id`` of our files: ASCII "AOPI".
APPLICATION_ID = 0x414F5049
_SQLITE_MAGIC = b"SQLite format 3\x00"

RunKind = Literal["demonstration", "execution"]
Teacher = Literal["synthetic", "human", "policy"]
RunStatus = Literal["recording", "complete", "discarded", "aborted"]
_KINDS = ("demonstration", "execution")
_TEACHERS = ("synthetic", "human", "policy")
_END_STATUSES = ("complete", "discarded", "aborted")


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="microseconds")


_SCHEMA_V1 = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE migrations (version INTEGER PRIMARY KEY, applied_utc TEXT NOT NULL,
    software_version TEXT NOT NULL);
CREATE TABLE runs (
    id INTEGER PRIMARY KEY,
    kind TEXT NOT NULL CHECK (kind IN ('demonstration', 'execution')),
    teacher TEXT NOT NULL CHECK (teacher IN ('synthetic', 'human', 'policy')),
    goal_x_m REAL NOT NULL, goal_y_m REAL NOT NULL, goal_theta_rad REAL NOT NULL,
    start_x_m REAL NOT NULL, start_y_m REAL NOT NULL, start_theta_rad REAL NOT NULL,
    robot_model TEXT NOT NULL,
    software_version TEXT NOT NULL,
    created_utc TEXT NOT NULL,
    ended_utc TEXT,
    status TEXT NOT NULL CHECK (status IN ('recording', 'complete', 'discarded', 'aborted')),
    notes TEXT NOT NULL DEFAULT '',
    meta_json TEXT NOT NULL DEFAULT '{}'
);
CREATE TABLE points (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    idx INTEGER NOT NULL CHECK (idx >= 0),
    t_s REAL NOT NULL,
    z0 REAL NOT NULL, z1 REAL NOT NULL, z2 REAL NOT NULL,
    v_mps REAL NOT NULL, w_radps REAL NOT NULL,
    x_m REAL NOT NULL, y_m REAL NOT NULL, theta_rad REAL NOT NULL,
    cmd_v_mps REAL, cmd_w_radps REAL,
    meas_v_mps REAL, meas_w_radps REAL,
    extra_json TEXT,
    PRIMARY KEY (run_id, idx)
) WITHOUT ROWID;
CREATE TABLE advice (
    id INTEGER PRIMARY KEY,
    run_id INTEGER NOT NULL REFERENCES runs(id),
    op_number INTEGER NOT NULL,
    op_name TEXT NOT NULL,
    parameter_json TEXT NOT NULL,
    seg_start INTEGER NOT NULL CHECK (seg_start >= 0),
    seg_end INTEGER NOT NULL CHECK (seg_end > seg_start),
    advisor TEXT NOT NULL,
    created_utc TEXT NOT NULL,
    retracted_utc TEXT
);
CREATE INDEX advice_by_run ON advice(run_id);
CREATE TABLE advice_points (
    advice_id INTEGER NOT NULL REFERENCES advice(id),
    idx INTEGER NOT NULL CHECK (idx >= 0),
    source_idx INTEGER NOT NULL,
    z0 REAL NOT NULL, z1 REAL NOT NULL, z2 REAL NOT NULL,
    v_mps REAL NOT NULL, w_radps REAL NOT NULL,
    x_m REAL NOT NULL, y_m REAL NOT NULL, theta_rad REAL NOT NULL,
    PRIMARY KEY (advice_id, idx)
) WITHOUT ROWID;
"""


def _migrate_0_to_1(con: sqlite3.Connection) -> None:
    for stmt in _SCHEMA_V1.split(";"):
        if stmt.strip():
            con.execute(stmt)
    con.execute("INSERT INTO meta(key, value) VALUES ('revision', '0')")
    con.execute("INSERT INTO meta(key, value) VALUES ('created_utc', ?)", (_now(),))
    con.execute("INSERT INTO meta(key, value) VALUES ('created_by', ?)", (f"aopi_hw {__version__}",))


#: MIGRATIONS[v] upgrades a database from schema v to v + 1 inside one transaction.
MIGRATIONS: tuple[Callable[[sqlite3.Connection], None], ...] = (_migrate_0_to_1,)
#: The schema version this software writes.
SCHEMA_VERSION = len(MIGRATIONS)


@dataclass(frozen=True)
class RunInfo:
    """One row of ``runs``. Poses and goals are (x_m, y_m, theta_rad) tuples."""

    id: int
    kind: str
    teacher: str
    goal: tuple[float, float, float]
    start_pose: tuple[float, float, float]
    robot_model: str
    software_version: str
    created_utc: str
    ended_utc: str | None
    status: str
    notes: str
    meta: dict[str, Any]
    n_points: int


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
    extra: list[Any]


@dataclass(frozen=True)
class AdviceRecord:
    """One row of ``advice``; ``seg_start:seg_end`` is half-open over the run's points."""

    id: int
    run_id: int
    op_number: int
    op_name: str
    parameter: Any
    seg_start: int
    seg_end: int
    advisor: str
    created_utc: str
    retracted_utc: str | None

    @property
    def retracted(self) -> bool:
        return self.retracted_utc is not None


def _vec(x: ArrayLike | None, n: int, name: str, allow_none: bool = False) -> list[float] | None:
    if x is None:
        if allow_none:
            return None
        raise DatasetError(f"{name} is required")
    arr = np.asarray(x, dtype=float).reshape(-1)
    if arr.shape != (n,):
        raise DatasetError(f"{name} must have {n} values, got shape {np.shape(x)}")
    if not np.all(np.isfinite(arr)):
        raise DatasetError(f"{name} must be finite, got {arr.tolist()}")
    return [float(v) for v in arr]


def _read_header(path: Path) -> bytes:
    with open(path, "rb") as fh:
        return fh.read(100)


class RunRecorder:
    """Appends the points of one run, committing each tick; ends it exactly once.

    Used as a context manager, an exception inside the block ends the run as ``aborted``
    (and a normal exit as ``complete`` if still recording).
    """

    def __init__(self, dataset: "Dataset", run_id: int) -> None:
        self._ds = dataset
        self.run_id = run_id
        self._next_idx = 0
        self._open = True

    @property
    def n_points(self) -> int:
        """Points appended so far."""
        return self._next_idx

    def _row(
        self, t_s: float, obs: ArrayLike, action: ArrayLike, pose: ArrayLike,
        commanded: ArrayLike | None, measured: ArrayLike | None, extra: Any, idx: int,
    ) -> tuple[Any, ...]:
        if not (isinstance(t_s, (int, float, np.floating, np.integer)) and math.isfinite(float(t_s))):
            raise DatasetError(f"t_s must be a finite number of seconds, got {t_s!r}")
        z = _vec(obs, 3, "obs")
        a = _vec(action, 2, "action")
        p = _vec(pose, 3, "pose")
        c = _vec(commanded, 2, "commanded", True) or [None, None]
        m = _vec(measured, 2, "measured", True) or [None, None]
        ex = None if extra is None else json.dumps(extra, allow_nan=False)
        return (self.run_id, idx, float(t_s), *z, *a, *p, *c, *m, ex)  # type: ignore[misc]

    def append(
        self, t_s: float, obs: ArrayLike, action: ArrayLike, pose: ArrayLike,
        commanded: ArrayLike | None = None, measured: ArrayLike | None = None, extra: Any = None,
    ) -> int:
        """Record one tick and commit it; returns its idx (0, 1, ...).

        ``t_s`` s since the run's start; ``obs`` (3,); ``action`` (2,) the learning target;
        ``pose`` (3,); ``commanded`` / ``measured`` (2,) or None; ``extra`` JSON-able or None.
        """
        return self.append_many([(t_s, obs, action, pose, commanded, measured, extra)])[-1]

    def append_many(self, ticks: Iterable[Sequence[Any]]) -> list[int]:
        """Record several ticks (tuples in :meth:`append`'s argument order) in one commit."""
        if not self._open:
            raise DatasetError(f"run {self.run_id} is finished; no more points can be appended")
        rows = []
        for k, tick in enumerate(ticks):
            tick = list(tick) + [None] * (7 - len(tick))
            rows.append(self._row(*tick[:7], idx=self._next_idx + k))
        if not rows:
            return []
        with self._ds._write(durable=False) as con:
            con.executemany("INSERT INTO points VALUES (" + ",".join("?" * 16) + ")", rows)
        first = self._next_idx
        self._next_idx += len(rows)
        return list(range(first, self._next_idx))

    def finish(self, status: RunStatus = "complete") -> None:
        """End the run with ``status`` 'complete', 'discarded' or 'aborted' (once only)."""
        if status not in _END_STATUSES:
            raise DatasetError(f"a run ends as one of {_END_STATUSES}, got {status!r}")
        if not self._open:
            raise DatasetError(f"run {self.run_id} is already finished")
        with self._ds._write(durable=True) as con:
            con.execute("UPDATE runs SET status = ?, ended_utc = ? WHERE id = ?", (status, _now(), self.run_id))
        self._open = False

    def discard(self) -> None:
        """End the run as 'discarded' (kept for audit, never in the training set)."""
        self.finish("discarded")

    def __enter__(self) -> "RunRecorder":
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if self._open:
            self.finish("aborted" if exc_type is not None else "complete")


class Dataset:
    """An aopi_hw dataset file (see the module doc). Use as a context manager.

    ``create``: make a new file if ``path`` does not exist (else :class:`DatasetError`).
    Older schemas are migrated on open.
    """

    def __init__(self, path: str | os.PathLike[str], *, create: bool = True) -> None:
        self.path = Path(path)
        self._con: sqlite3.Connection | None = None
        fresh = self._check_file(create)
        con = sqlite3.connect(str(self.path), isolation_level=None, timeout=10.0)
        try:
            if fresh:
                con.execute(f"PRAGMA application_id = {APPLICATION_ID}")
            current = con.execute("PRAGMA user_version").fetchone()[0]
            if current > SCHEMA_VERSION:  # only reachable if the header was stale
                raise SchemaVersionError(self._newer_message(current))
            for v in range(current, SCHEMA_VERSION):
                con.execute("BEGIN IMMEDIATE")
                try:
                    MIGRATIONS[v](con)
                    con.execute("INSERT INTO migrations VALUES (?, ?, ?)", (v + 1, _now(), __version__))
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
            raise DatasetError(f"{self.path} is damaged or not a complete dataset ({exc})") from exc
        except BaseException:
            con.close()
            raise
        self._con = con

    @classmethod
    def open(cls, path: str | os.PathLike[str], create: bool = True) -> "Dataset":
        """Open (or create) the dataset at ``path``."""
        return cls(path, create=create)

    def _newer_message(self, version: int) -> str:
        return (
            f"{self.path} has dataset schema version {version}, newer than this software's "
            f"{SCHEMA_VERSION} (aopi_hw {__version__}); upgrade aopi_hw to open it. The file was not changed."
        )

    def _check_file(self, create: bool) -> bool:
        """Refuse foreign or newer files without writing; True if the file must be initialised."""
        if not self.path.exists():
            if not create:
                raise DatasetError(f"{self.path} does not exist (pass create=True to make a new dataset)")
            return True
        if self.path.is_dir():
            raise DatasetError(f"{self.path} is a directory, not a dataset file")
        header = _read_header(self.path)
        if len(header) == 0:
            return True  # an empty file is an empty database
        if len(header) < 100 or not header.startswith(_SQLITE_MAGIC):
            raise ForeignDatabaseError(f"{self.path} is not an SQLite database (and so not an aopi_hw dataset); left unchanged")
        # a truncated file (a copy cut short, a full disk) is refused before SQLite opens it:
        # reading a WAL-mode file would create -wal/-shm files beside it
        page_size = struct.unpack(">H", header[16:18])[0] or 1
        page_size = 65536 if page_size == 1 else page_size
        n_pages = struct.unpack(">I", header[28:32])[0]
        size = self.path.stat().st_size
        if header[24:28] == header[92:96] and size < n_pages * page_size:
            raise DatasetError(
                f"{self.path} is truncated: {size} bytes, but its header says "
                f"{n_pages * page_size}; left unchanged (restore it from a copy)")
        app_id, = struct.unpack(">i", header[68:72])
        user_version, = struct.unpack(">i", header[60:64])
        if app_id != APPLICATION_ID:
            if app_id == 0 and user_version == 0 and self._is_empty_sqlite():
                return True
            raise ForeignDatabaseError(
                f"{self.path} is an SQLite database of another application (application_id "
                f"0x{app_id & 0xFFFFFFFF:08x}, ours is 0x{APPLICATION_ID:08x}); left unchanged"
            )
        if user_version > SCHEMA_VERSION:
            raise SchemaVersionError(self._newer_message(user_version))
        return False

    def _is_empty_sqlite(self) -> bool:
        wal = Path(str(self.path) + "-wal")
        if wal.exists() and wal.stat().st_size > 0:
            return False  # content may live in the WAL only: not provably empty
        uri = self.path.resolve().as_uri() + "?mode=ro&immutable=1"
        try:
            con = sqlite3.connect(uri, uri=True)
            try:
                n = con.execute("SELECT count(*) FROM sqlite_schema").fetchone()[0]
            finally:
                con.close()
        except sqlite3.DatabaseError:
            return False
        return n == 0

    # ------------------------------------------------------------------ plumbing
    @property
    def _c(self) -> sqlite3.Connection:
        if self._con is None:
            raise DatasetError(f"dataset {self.path} is closed")
        return self._con

    class _Tx:
        def __init__(self, ds: "Dataset", durable: bool) -> None:
            self.ds, self.durable = ds, durable

        def __enter__(self) -> sqlite3.Connection:
            con = self.ds._c
            if self.durable:
                con.execute("PRAGMA synchronous = FULL")
            con.execute("BEGIN IMMEDIATE")
            return con

        def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
            con = self.ds._c
            try:
                if exc_type is None:
                    con.execute("UPDATE meta SET value = CAST(value AS INTEGER) + 1 WHERE key = 'revision'")
                    con.execute("COMMIT")
                else:
                    con.execute("ROLLBACK")
            finally:
                if self.durable:
                    con.execute("PRAGMA synchronous = NORMAL")

    def _write(self, durable: bool) -> "Dataset._Tx":
        return Dataset._Tx(self, durable)

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._con is not None:
            con, self._con = self._con, None
            con.close()

    def __enter__(self) -> "Dataset":
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self.close()

    @property
    def version(self) -> int:
        """A counter that changes with every committed change (also by other processes)."""
        return int(self._c.execute("SELECT value FROM meta WHERE key = 'revision'").fetchone()[0])

    @property
    def schema_version(self) -> int:
        """``PRAGMA user_version`` of the open file."""
        return int(self._c.execute("PRAGMA user_version").fetchone()[0])

    def integrity_check(self) -> str:
        """SQLite's ``PRAGMA integrity_check`` ('ok' when healthy)."""
        return str(self._c.execute("PRAGMA integrity_check").fetchone()[0])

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
        meta: dict[str, Any] | None = None,
    ) -> RunRecorder:
        """Start recording a run; returns its :class:`RunRecorder` (status 'recording').

        ``goal`` and ``start_pose`` are (x_m, y_m, theta_rad); ``model`` the robot model name.
        """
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
                "INSERT INTO runs (kind, teacher, goal_x_m, goal_y_m, goal_theta_rad, start_x_m, start_y_m,"
                " start_theta_rad, robot_model, software_version, created_utc, status, notes, meta_json)"
                " VALUES (?,?,?,?,?,?,?,?,?,?,?,'recording',?,?)",
                (kind, teacher, *g, *p, model, software_version, _now(), notes, meta_json),  # type: ignore[misc]
            )
            run_id = int(cur.lastrowid or 0)
        return RunRecorder(self, run_id)

    def _run_info(self, row: tuple[Any, ...]) -> RunInfo:
        return RunInfo(
            id=row[0], kind=row[1], teacher=row[2], goal=(row[3], row[4], row[5]),
            start_pose=(row[6], row[7], row[8]), robot_model=row[9], software_version=row[10],
            created_utc=row[11], ended_utc=row[12], status=row[13], notes=row[14],
            meta=json.loads(row[15]), n_points=row[16],
        )

    _RUN_SELECT = (
        "SELECT r.id, r.kind, r.teacher, r.goal_x_m, r.goal_y_m, r.goal_theta_rad, r.start_x_m,"
        " r.start_y_m, r.start_theta_rad, r.robot_model, r.software_version, r.created_utc,"
        " r.ended_utc, r.status, r.notes, r.meta_json,"
        " (SELECT count(*) FROM points p WHERE p.run_id = r.id) FROM runs r"
    )

    def runs(self, kind: RunKind | None = None, status: RunStatus | None = None) -> list[RunInfo]:
        """All runs (optionally of one kind / status), by id."""
        sql, args = self._RUN_SELECT + " WHERE 1=1", []
        if kind is not None:
            sql += " AND r.kind = ?"
            args.append(kind)
        if status is not None:
            sql += " AND r.status = ?"
            args.append(status)
        return [self._run_info(r) for r in self._c.execute(sql + " ORDER BY r.id", args)]

    def run(self, run_id: int) -> RunInfo:
        """One run by id (:class:`DatasetError` if absent)."""
        row = self._c.execute(self._RUN_SELECT + " WHERE r.id = ?", (run_id,)).fetchone()
        if row is None:
            raise DatasetError(f"no run with id {run_id} in {self.path}")
        return self._run_info(row)

    def mark_interrupted(self, status: RunStatus = "aborted") -> list[int]:
        """End every run still 'recording' (e.g. after a crash) as ``status``; returns their ids."""
        if status not in _END_STATUSES:
            raise DatasetError(f"a run ends as one of {_END_STATUSES}, got {status!r}")
        ids = [r[0] for r in self._c.execute("SELECT id FROM runs WHERE status = 'recording'")]
        if ids:
            with self._write(durable=True) as con:
                con.execute("UPDATE runs SET status = ?, ended_utc = ? WHERE status = 'recording'", (status, _now()))
        return ids

    def points(self, run_id: int) -> RunPoints:
        """The points of a run as arrays (empty arrays for a run without points)."""
        self.run(run_id)
        rows = self._c.execute("SELECT * FROM points WHERE run_id = ? ORDER BY idx", (run_id,)).fetchall()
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

    def run_segment(self, run_id: int) -> "Any":
        """A whole run as an :class:`aopi_hw.operators.Segment` (for advice-operators)."""
        from aopi_hw.operators import Segment

        info, pts = self.run(run_id), self.points(run_id)
        if pts.idx.size == 0:
            raise DatasetError(f"run {run_id} has no points")
        return Segment(pts.observations, pts.actions, pts.poses, np.array(info.goal), pts.t_s)

    # ------------------------------------------------------------------ advice
    def add_advice(
        self, run_id: int, op: Any, param: Any, start: int, end: int, segment_out: Any, advisor: str
    ) -> int:
        """Record advice and the points it synthesised, all or nothing; returns the advice id.

        ``op``: an :class:`~aopi_hw.operators.OperatorSpec` or its number/name. ``param``: the
        operator's parameter (JSON-able; a goal as 3 numbers). ``start:end``: the half-open
        segment of run ``run_id``. ``segment_out``: the corrected points (a Segment or any object
        with ``observations``, ``actions``, ``poses`` of length end - start). ``advisor``: who.
        """
        from aopi_hw.operators import OperatorSpec, get

        spec = op if isinstance(op, OperatorSpec) else get(op)
        info = self.run(run_id)
        if info.status == "recording":
            raise DatasetError(f"run {run_id} is still recording; advise it once it has ended")
        if not isinstance(advisor, str) or not advisor:
            raise DatasetError(f"advisor must be a non-empty string, got {advisor!r}")
        if not (isinstance(start, (int, np.integer)) and isinstance(end, (int, np.integer))
                and 0 <= start < end <= info.n_points):
            raise DatasetError(f"segment {start}:{end} is not within run {run_id}'s 0:{info.n_points}")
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
        with self._write(durable=True) as con:
            cur = con.execute(
                "INSERT INTO advice (run_id, op_number, op_name, parameter_json, seg_start, seg_end,"
                " advisor, created_utc) VALUES (?,?,?,?,?,?,?,?)",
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

    def _advice(self, row: tuple[Any, ...]) -> AdviceRecord:
        return AdviceRecord(row[0], row[1], row[2], row[3], json.loads(row[4]), row[5], row[6], row[7], row[8], row[9])

    def advice_list(self, run_id: int | None = None, *, include_retracted: bool = True) -> list[AdviceRecord]:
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

        Points of complete demonstration runs (group = run id, > 0) then points of advice not
        retracted (group = -advice id, < 0: each advice record is its own execution group).
        """
        demo = self._c.execute(
            "SELECT p.z0, p.z1, p.z2, p.v_mps, p.w_radps, p.run_id FROM points p JOIN runs r ON r.id = p.run_id"
            " WHERE r.kind = 'demonstration' AND r.status = 'complete' ORDER BY p.run_id, p.idx"
        ).fetchall()
        adv = self._c.execute(
            "SELECT q.z0, q.z1, q.z2, q.v_mps, q.w_radps, -q.advice_id FROM advice_points q"
            " JOIN advice a ON a.id = q.advice_id WHERE a.retracted_utc IS NULL ORDER BY q.advice_id, q.idx"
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
    )

    def _table(self, name: str, where: str | None = None, run_id: int | None = None
               ) -> tuple[list[str], list[tuple[Any, ...]]]:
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
        (its ``runs`` row, its points, its advice and their points) and no ``train.*`` keys.
        """
        if run_id is not None:
            self.run(run_id)
        arrays: dict[str, np.ndarray] = {}
        for name, where in self._EXPORT_TABLES:
            cols, rows = self._table(name, where, run_id)
            for j, col in enumerate(cols):
                vals = [r[j] for r in rows]
                if any(isinstance(v, str) for v in vals):
                    arrays[f"{name}.{col}"] = np.array(["" if v is None else v for v in vals], dtype=np.str_)
                else:
                    arrays[f"{name}.{col}"] = np.array([np.nan if v is None else v for v in vals], dtype=float)
        if run_id is None:
            z, a, g = self.training_set()
            arrays.update({"train.Z": z, "train.A": a, "train.groups": g})
        out = Path(path)
        with open(out, "wb") as fh:
            np.savez(fh, **arrays)  # type: ignore[arg-type]
        return out

    def export_csv(self, directory: str | os.PathLike[str], *, run_id: int | None = None) -> list[Path]:
        """Write ``runs.csv``, ``points.csv``, ``advice.csv``, ``advice_points.csv`` and
        ``training_set.csv`` (z0, z1, z2, v_mps, w_radps, group) into ``directory``.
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
            written.append(self._write_csv(d / "training_set.csv", ["z0", "z1", "z2", "v_mps", "w_radps", "group"], rows2))
        return written

    @staticmethod
    def _write_csv(path: Path, cols: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            for r in rows:
                w.writerow(["" if v is None else (repr(v) if isinstance(v, float) else v) for v in r])
        return path
