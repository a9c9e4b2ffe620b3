"""The dataset file and its connection: opening, checks, locking, transactions, closing.

:class:`DatasetFile` is the base of :class:`aopi_hw.store.dataset.Dataset` (the overview of
the dataset is in :mod:`aopi_hw.store.dataset`); the runs (:mod:`aopi_hw.store.runs`), edits
and advice are written through its transaction helper.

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
  readable: :func:`aopi_hw.store.salvage.salvage`, `aopi salvage`) and is never written.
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
  writing: its points stay, listed, outside D unless kept (``Dataset.relabel(..., kept=True)``,
  ``aopi relabel --keep``).
* Nothing is deleted: discarding, restoring, relabelling and keeping a run change its row and
  add a :class:`RunChange` (who, when, why, old and new value) to ``run_changes``.
* No pickle, no eval: extra data is JSON text.
"""

from __future__ import annotations

import logging
import os
import sqlite3
from pathlib import Path
from typing import Literal, Self

from aopi_hw import __version__
from aopi_hw.errors import (
    DamagedDatasetError,
    DatasetError,
    ReadOnlyDatasetError,
    SchemaVersionError,
)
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
)
from aopi_hw.store.schema import APPLICATION_ID, MIGRATIONS, SCHEMA_VERSION, legacy_views, now_utc

log = logging.getLogger(__name__)

OpenMode = Literal["r", "w", "c"]


def _now() -> str:
    return now_utc()


class DatasetFile:
    """A dataset file open through SQLite (see the module doc): opening, checking, locking,
    transactions and closing; the base of :class:`~aopi_hw.store.dataset.Dataset`. Use as a
    context manager.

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
        if self.mode != "r" and self._recover():
            self._open_for_writing()  # opened for writing: close a crash's leftovers now

    @classmethod
    def open(cls, path: str | os.PathLike[str], create: bool = True, *,
             mode: OpenMode | None = None) -> Self:
        """Open the dataset at ``path``: ``mode`` "r" (read-only), "w" or "c" (see the class);
        without ``mode``, ``create`` True is "c" and False is "w"."""
        return cls(path, create=create, mode=mode)

    @classmethod
    def open_readonly(cls, path: str | os.PathLike[str]) -> Self:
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
        """(Re)open with a read-write connection: migrate, WAL, close dead recordings
        (:meth:`_recover`)."""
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
        self._recover()

    def _drop_key(self) -> None:
        key, self._key = self._key, None
        if key is not None:
            let_go(key)

    def _recover(self) -> bool:
        """The hook for what a crashed writer left behind; here there is nothing (False).

        :class:`~aopi_hw.store.runs.RunStore` overrides it to close the runs left
        ``recording`` by dead processes. It is called twice by an open in mode "w" or "c":
        on the read connection (``self._writable`` False) it only looks, and True makes the
        open reopen the file for writing at once (:meth:`_open_for_writing`); on each
        (re)opening for writing it recovers. Returns whether anything is (or was) left to
        recover.
        """
        return False

    # ------------------------------------------------------------------ plumbing
    @property
    def _c(self) -> sqlite3.Connection:
        if self._con is None:
            raise DatasetError(f"dataset {self.path} is closed")
        return self._con

    class _Tx:
        def __init__(self, ds: DatasetFile, durable: bool) -> None:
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

    def _write(self, durable: bool) -> DatasetFile._Tx:
        return DatasetFile._Tx(self, durable)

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

    def __enter__(self) -> Self:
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
