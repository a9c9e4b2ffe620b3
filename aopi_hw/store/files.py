"""Looking at a dataset file before and while SQLite opens it
(used by :mod:`aopi_hw.store.dataset`).

- :func:`inspect_file`: what the path holds, from its 100-byte header read as a plain file
  (no SQLite, nothing written): missing, empty, ours, foreign, newer, truncated.
- :func:`read_only_uri`: the ``file:...?mode=ro`` URI that opens it without creating any
  file beside it.
- :func:`quick_check`: SQLite's ``PRAGMA quick_check`` within a time budget.
- :func:`writer_identity` / :func:`writer_alive`: which process records a run, and whether
  it still lives (a run left ``recording`` by a dead process is closed as ``interrupted``).
"""

from __future__ import annotations

import logging
import os
import socket
import sqlite3
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from aopi_hw.errors import (
    DamagedDatasetError,
    DatasetError,
    ForeignDatabaseError,
    SchemaVersionError,
)
from aopi_hw.store.records import JSONDict
from aopi_hw.store.schema import APPLICATION_ID, SCHEMA_VERSION

log = logging.getLogger(__name__)

_SQLITE_MAGIC = b"SQLite format 3\x00"

#: Time budget of the open-time check (s). Measured (tools/bench_dataset_check.py, a shared
#: 2-core box): 240-460 MB/s from the page cache, so a 269 MB dataset (60 runs of 10 min,
#: 10 h at 30 Hz) is checked whole in 0.6 s; only files above ~0.9 GB, or a cold disk, are
#: checked in part (with a warning).
CHECK_BUDGET_S = 2.0


# ----------------------------------------------------------------------------- one process
# POSIX record locks belong to a process, and closing *any* descriptor of a file drops all
# of the process's locks on it. SQLite knows this about its own descriptors (it defers their
# close); ours (the header read below, an immutable connection, which SQLite opens without
# that bookkeeping) must not be closed while a dataset connection of this process has the
# file open, or another process could write at the same time (found by a 4-process test:
# two processes committed the same run id). So they are closed when the last one closes.
FileKey = tuple[int, int]
_guard = threading.Lock()
_open_count: dict[FileKey, int] = {}
_deferred: dict[FileKey, list[Callable[[], None]]] = {}


def file_key(path: Path) -> FileKey:
    st = os.stat(path)
    return (st.st_dev, st.st_ino)


def hold(key: FileKey) -> None:
    """A dataset connection of this process has the file open."""
    with _guard:
        _open_count[key] = _open_count.get(key, 0) + 1


def close_later(key: FileKey, closer: Callable[[], None]) -> None:
    """Run ``closer`` (close a descriptor of the file) now if no connection of this process
    holds the file, else when the last one lets go."""
    with _guard:
        if _open_count.get(key, 0) > 0:
            _deferred.setdefault(key, []).append(closer)
            return
    closer()


def let_go(key: FileKey) -> None:
    """A connection that :func:`hold` counted has closed; the last one runs the deferred."""
    with _guard:
        n = _open_count.get(key, 0) - 1
        if n > 0:
            _open_count[key] = n
            return
        _open_count.pop(key, None)
        todo = _deferred.pop(key, [])
    for closer in todo:
        try:
            closer()
        except OSError:  # already gone
            pass


@dataclass(frozen=True)
class FileState:
    """What :func:`inspect_file` found: ``kind`` "missing", "empty" (0 bytes or an SQLite
    file without tables, nothing to lose) or "dataset"; ``wal``: the header says WAL mode;
    ``user_version`` of a dataset."""

    kind: Literal["missing", "empty", "dataset"]
    wal: bool = False
    user_version: int = 0


def wal_path(path: Path) -> Path:
    return Path(f"{path}-wal")


def inspect_file(path: Path) -> FileState:
    """Refuse foreign, newer or truncated files from their header, before SQLite opens them
    (SQLite would create -wal/-shm files beside a WAL-mode file)."""
    if not path.exists():
        if path.is_symlink():
            raise DatasetError(f"{path} is a dangling symbolic link")
        return FileState("missing")
    if path.is_dir():
        raise DatasetError(f"{path} is a directory, not a dataset file")
    if not path.is_file():
        raise DatasetError(f"{path} is not a regular file (a device, a pipe, a socket?)")
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError as exc:
        raise DatasetError(f"cannot read {path}: {exc.strerror}") from None
    try:
        page1 = os.pread(fd, 108, 0)  # the header and page 1's b-tree header
        key = (os.fstat(fd).st_dev, os.fstat(fd).st_ino)
    except OSError as exc:
        os.close(fd)
        raise DatasetError(f"cannot read {path}: {exc.strerror}") from None
    close_later(key, lambda: os.close(fd))
    header = page1[:100]
    if len(header) == 0:
        return FileState("empty")
    if len(header) < 100 or not header.startswith(_SQLITE_MAGIC):
        raise ForeignDatabaseError(f"{path} is not an SQLite database (and so not an aopi_hw "
                                   "dataset); left unchanged")
    page_size = struct.unpack(">H", header[16:18])[0]
    page_size = 65536 if page_size == 1 else page_size
    n_pages = struct.unpack(">I", header[28:32])[0]
    size = path.stat().st_size
    # the page count is valid when the change counter matches "version-valid-for"
    if header[24:28] == header[92:96] and size < n_pages * page_size:
        raise DatasetError(
            f"{path} is truncated: {size} bytes, but its header says {n_pages * page_size}; "
            "left unchanged (restore it from a copy)")
    wal = header[18] == 2 and header[19] == 2
    app_id, = struct.unpack(">i", header[68:72])
    user_version, = struct.unpack(">i", header[60:64])
    pages = n_pages if header[24:28] == header[92:96] else size // max(page_size, 512)
    if user_version == 0 and app_id in (0, APPLICATION_ID) and _has_no_tables(path, page1, pages):
        return FileState("empty", wal)
    if app_id != APPLICATION_ID:
        raise ForeignDatabaseError(
            f"{path} is an SQLite database of another application (application_id "
            f"0x{app_id & 0xFFFFFFFF:08x}, ours is 0x{APPLICATION_ID:08x}); left unchanged")
    if user_version > SCHEMA_VERSION:
        raise SchemaVersionError(newer_message(path, user_version))
    # user_version 0 with tables: being created by another process this very moment (this
    # header read takes no lock), or cut short; SQLite decides under its lock
    return FileState("dataset", wal, user_version)


def newer_message(path: Path, version: int) -> str:
    from aopi_hw import __version__
    return (f"{path} has dataset schema version {version}, newer than this software's "
            f"{SCHEMA_VERSION} (aopi_hw {__version__}); upgrade aopi_hw to open it. "
            "The file was not changed.")


def _has_no_tables(path: Path, page1: bytes, n_pages: int) -> bool:
    """Whether the file is an SQLite database without a single table, from its bytes alone:
    one page, whose b-tree (the schema table) is a leaf with no cells."""
    if wal_path(path).exists() and wal_path(path).stat().st_size > 0:
        return False  # content may live in the WAL only: not provably empty
    return (n_pages <= 1 and len(page1) == 108 and page1[100] == 0x0D
            and int.from_bytes(page1[103:105], "big") == 0)


def read_only_uri(path: Path, *, immutable: bool) -> str:
    """``file:/abs/path?mode=ro`` (``&immutable=1``: no locks, no -wal/-shm; only for a file
    no one else writes while it is open)."""
    return path.resolve().as_uri() + "?mode=ro" + ("&immutable=1" if immutable else "")


def recovery_hint(path: Path) -> str:
    """How to save what a damaged file still holds (one sentence for the error message)."""
    stem = path.with_name(path.stem + "-salvaged" + (path.suffix or ".db"))
    return (f"keep it as it is and copy what is still readable into a new file with "
            f"`aopi salvage {path} --out {stem}` (or SQLite's `sqlite3 {path} .recover`, "
            "where the sqlite3 shell supports it)")


def damaged_message(path: Path, problem: str, *, wrote: bool = False) -> str:
    first = " ".join(problem.split())[:160]
    return (f"{path} is damaged (SQLite: {first}); "
            f"{'nothing was written to it' if not wrote else 'the write was rolled back'}: "
            + recovery_hint(path))


#: SQLite result codes that mean the file's content is damaged (not busy, not a bad query).
_DAMAGE_CODES = ("SQLITE_CORRUPT", "SQLITE_NOTADB")
_BUSY_CODES = ("SQLITE_BUSY", "SQLITE_LOCKED")


def open_error(path: Path, exc: sqlite3.Error, *, wrote: bool = False) -> DatasetError:
    """The error to raise for an SQLite error while opening ``path``: damaged (with how to
    salvage it) only when SQLite says the content is damaged; busy when another process
    holds a lock; otherwise the SQLite message."""
    name = getattr(exc, "sqlite_errorname", "") or ""
    text = str(exc)
    if name.startswith(_DAMAGE_CODES) or (not name and ("malformed" in text or
                                                       "not a database" in text)):
        return DamagedDatasetError(damaged_message(path, text, wrote=wrote))
    if name.startswith(_BUSY_CODES) or (not name and "locked" in text):
        return DatasetError(f"{path} is locked by another process (SQLite: {text}); nothing "
                            "was written: try again when it has finished")
    return DatasetError(f"cannot open {path} (SQLite: {text}); nothing was written")


def quick_check(con: sqlite3.Connection, path: Path, budget_s: float = CHECK_BUDGET_S) -> bool:
    """Run ``PRAGMA quick_check`` for at most ``budget_s`` s. Returns True when the whole file
    was checked and is sound, False when the budget ran out first (logged as a warning);
    raises :class:`DamagedDatasetError` when SQLite finds damage."""
    deadline = time.monotonic() + budget_s
    interrupted = [False]

    def over_budget() -> int:
        if time.monotonic() > deadline:
            interrupted[0] = True
            return 1
        return 0

    con.set_progress_handler(over_budget, 10_000)
    try:
        rows = con.execute("PRAGMA quick_check(5)").fetchall()
    except sqlite3.DatabaseError as exc:
        if interrupted[0]:
            log.warning("%s: the integrity check stopped after its %.1f s budget (%.0f MB); "
                        "the rest of the file is checked as it is read", path, budget_s,
                        path.stat().st_size / 1e6)
            return False
        raise open_error(path, exc) from exc
    finally:
        con.set_progress_handler(None, 0)
    problems = [str(r[0]) for r in rows]
    if problems != ["ok"]:
        raise DamagedDatasetError(damaged_message(path, "; ".join(problems)))
    return True


# ----------------------------------------------------------------------------- writers
def _boot_id() -> str | None:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return None


def _start_ticks(pid: int) -> int | None:
    """The process's start time (clock ticks since boot, /proc/PID/stat field 22): tells a
    live process from a later one that reused its pid."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    try:
        return int(stat[stat.rindex(")") + 2:].split()[19])
    except (ValueError, IndexError):
        return None


def writer_identity() -> dict[str, object]:
    """Who is recording: pid, host, boot id and process start (stored with a run)."""
    pid = os.getpid()
    return {"pid": pid, "host": socket.gethostname(), "boot_id": _boot_id(),
            "start_ticks": _start_ticks(pid)}


def writer_alive(writer: JSONDict | None) -> bool | None:
    """Whether the process that recorded a run still runs: True, False, or None when it
    cannot be told (it ran on another host). A run without a writer record (schema 1) is
    taken as not alive."""
    if not writer or not isinstance(writer.get("pid"), int):
        return False
    if writer.get("host") != socket.gethostname():
        return None
    boot = _boot_id()
    if boot is not None and writer.get("boot_id") not in (None, boot):
        return False  # the machine restarted since
    pid = writer["pid"]
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # exists, owned by someone else
    start = _start_ticks(pid)
    if start is not None and writer.get("start_ticks") is not None:
        return bool(start == writer["start_ticks"])
    return True
