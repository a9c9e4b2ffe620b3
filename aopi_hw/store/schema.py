"""The dataset's SQLite schema and its migrations (used by :mod:`aopi_hw.store.dataset`).

``PRAGMA user_version`` is the schema version; :data:`MIGRATIONS` ``[v]`` upgrades a file from
v to v + 1 inside one transaction (the caller records it in ``migrations``):

- v0 -> v1 creates the tables ``meta``, ``migrations``, ``runs``, ``points``, ``advice``,
  ``advice_points``;
- v1 -> v2 rebuilds ``runs`` with how each run ended (``end_reason``, ``end_detail`` from
  :class:`~aopi_hw.store.ending.RunEnd`), its final pose and errors, strict and end-pose success,
  the statuses ``safety_stop`` and ``interrupted``, ``kept`` (an unfinished demonstration the
  user keeps in D) and ``writer_json`` (which process is recording it), and adds
  ``run_changes``: the provenance of every discard, restore, relabel and keep (who, when,
  why, old and new value). Rows recorded under v1 keep their values; the new columns are
  NULL for them (their end was not recorded).

A file of an older schema opened read-only is not migrated (nothing is written): the
connection gets TEMP views of the current shape over the old tables (:func:`legacy_views`).
"""

from __future__ import annotations

import sqlite3
from collections.abc import Callable, Iterable
from datetime import UTC, datetime

from aopi_hw import __version__
from aopi_hw.store.ending import RunStatus
from aopi_hw.store.records import RUN_KINDS, TEACHERS

__all__ = ["APPLICATION_ID", "MIGRATIONS", "SCHEMA_VERSION", "legacy_views",
           "now_utc"]

#: ``PRAGMA application_id`` of our files: ASCII "AOPI".
APPLICATION_ID = 0x414F5049



def now_utc() -> str:
    """The current UTC time, ISO 8601 with microseconds (how every time is stored)."""
    return datetime.now(UTC).isoformat(timespec="microseconds")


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

_V1_RUN_COLUMNS = ("id, kind, teacher, goal_x_m, goal_y_m, goal_theta_rad, start_x_m, start_y_m, "
                   "start_theta_rad, robot_model, software_version, created_utc, ended_utc, "
                   "status, notes, meta_json")


def sql_in(values: Iterable[str]) -> str:
    """``'a', 'b', ...``: the values as an SQL list (for a CHECK ... IN (...))."""
    return ", ".join("'" + v.replace("'", "''") + "'" for v in values)


# The schema-2 runs table. Its kind, teacher and status CHECKs are generated from RunKind,
# Teacher and RunStatus, so a value added to one of them without a migration fails every write
# of it (tests/aopi_hw/test_vocabulary.py pins the sets).
_RUNS_V2 = f"""
CREATE TABLE runs (
    id INTEGER PRIMARY KEY,
    kind TEXT NOT NULL CHECK (kind IN ({sql_in(RUN_KINDS)})),
    teacher TEXT NOT NULL CHECK (teacher IN ({sql_in(TEACHERS)})),
    goal_x_m REAL NOT NULL, goal_y_m REAL NOT NULL, goal_theta_rad REAL NOT NULL,
    start_x_m REAL NOT NULL, start_y_m REAL NOT NULL, start_theta_rad REAL NOT NULL,
    robot_model TEXT NOT NULL,
    software_version TEXT NOT NULL,
    created_utc TEXT NOT NULL,
    ended_utc TEXT,
    status TEXT NOT NULL CHECK (status IN ({sql_in(RunStatus)})),
    notes TEXT NOT NULL DEFAULT '',
    meta_json TEXT NOT NULL DEFAULT '{{}}',
    end_reason TEXT,
    end_detail TEXT,
    final_x_m REAL, final_y_m REAL, final_theta_rad REAL,
    final_pose_source TEXT CHECK (final_pose_source IN ('ground_truth', 'odometry')),
    position_error_m REAL CHECK (position_error_m >= 0),
    heading_error_rad REAL CHECK (heading_error_rad >= 0),
    success INTEGER CHECK (success IN (0, 1)),
    end_pose_success INTEGER CHECK (end_pose_success IN (0, 1)),
    kept INTEGER NOT NULL DEFAULT 0 CHECK (kept IN (0, 1)),
    writer_json TEXT
)"""

_RUN_CHANGES_V2 = """
CREATE TABLE run_changes (
    id INTEGER PRIMARY KEY,
    run_id INTEGER NOT NULL REFERENCES runs(id),
    action TEXT NOT NULL CHECK (action IN ('discard', 'restore', 'relabel', 'keep', 'unkeep',
                                           'interrupted')),
    field TEXT NOT NULL CHECK (field IN ('status', 'kind', 'teacher', 'kept')),
    old_value TEXT,
    new_value TEXT,
    who TEXT NOT NULL,
    reason TEXT NOT NULL DEFAULT '',
    created_utc TEXT NOT NULL
)"""

#: Columns v2 added to ``runs`` (name, value for a v1 file read through the legacy views).
V2_RUN_COLUMNS: tuple[tuple[str, str], ...] = (
    ("end_reason", "NULL"), ("end_detail", "NULL"), ("final_x_m", "NULL"),
    ("final_y_m", "NULL"), ("final_theta_rad", "NULL"), ("final_pose_source", "NULL"),
    ("position_error_m", "NULL"), ("heading_error_rad", "NULL"), ("success", "NULL"),
    ("end_pose_success", "NULL"), ("kept", "0"), ("writer_json", "NULL"),
)


def _script(con: sqlite3.Connection, sql: str) -> None:
    for stmt in sql.split(";"):
        if stmt.strip():
            con.execute(stmt)


def _migrate_0_to_1(con: sqlite3.Connection) -> None:
    _script(con, _SCHEMA_V1)
    con.execute("INSERT INTO meta(key, value) VALUES ('revision', '0')")
    con.execute("INSERT INTO meta(key, value) VALUES ('created_utc', ?)", (now_utc(),))
    con.execute("INSERT INTO meta(key, value) VALUES ('created_by', ?)",
                (f"aopi_hw {__version__}",))


def _migrate_1_to_2(con: sqlite3.Connection) -> None:
    # SQLite cannot change a CHECK constraint in place: build the new table, copy, swap.
    # Foreign keys are off on the migrating connection (they are switched on afterwards),
    # so points/advice keep referring to "runs" by name across the swap.
    con.execute(_RUNS_V2.replace("CREATE TABLE runs", "CREATE TABLE runs_v2"))
    con.execute(f"INSERT INTO runs_v2 ({_V1_RUN_COLUMNS}) SELECT {_V1_RUN_COLUMNS} FROM runs")
    con.execute("DROP TABLE runs")
    con.execute("ALTER TABLE runs_v2 RENAME TO runs")
    con.execute(_RUN_CHANGES_V2)
    con.execute("CREATE INDEX run_changes_by_run ON run_changes(run_id)")


#: MIGRATIONS[v] upgrades a database from schema v to v + 1 inside one transaction.
MIGRATIONS: tuple[Callable[[sqlite3.Connection], None], ...] = (_migrate_0_to_1, _migrate_1_to_2)
#: The schema version this software writes.
SCHEMA_VERSION = len(MIGRATIONS)


def legacy_views(con: sqlite3.Connection, version: int) -> None:
    """Give a read-only connection to a schema-``version`` file the current shape, as TEMP
    objects (in memory; the file is not touched): queries then run unchanged."""
    if version >= SCHEMA_VERSION:
        return
    if version < 1:
        raise ValueError(f"schema {version} has no tables to read")
    con.execute("PRAGMA temp_store = MEMORY")
    extra = ", ".join(f"{value} AS {name}" for name, value in V2_RUN_COLUMNS)
    # a TEMP view named like the table shadows it for unqualified names
    con.execute(f"CREATE TEMP VIEW runs AS SELECT {_V1_RUN_COLUMNS}, {extra} FROM main.runs")
    con.execute(_RUN_CHANGES_V2.replace("CREATE TABLE", "CREATE TEMP TABLE"))
