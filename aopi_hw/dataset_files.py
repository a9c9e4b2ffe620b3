"""Looking at a dataset file before and while SQLite opens it (used by :mod:`aopi_hw.dataset`).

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
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from aopi_hw.dataset_schema import APPLICATION_ID, SCHEMA_VERSION
from aopi_hw.errors import DamagedDatasetError, DatasetError, ForeignDatabaseError, SchemaVersionError

log = logging.getLogger(__name__)

_SQLITE_MAGIC = b"SQLite format 3\x00"

#: Time budget of the open-time check (s). Measured (tools/bench_dataset_check.py, a shared
#: 2-core box): 240-460 MB/s from the page cache, so a 269 MB dataset (60 runs of 10 min,
#: 10 h at 30 Hz) is checked whole in 0.6 s; only files above ~0.9 GB, or a cold disk, are
#: checked in part (with a warning).
CHECK_BUDGET_S = 2.0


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
        with open(path, "rb") as fh:
            header = fh.read(100)
    except OSError as exc:
        raise DatasetError(f"cannot read {path}: {exc.strerror}") from None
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
    if user_version == 0 and app_id in (0, APPLICATION_ID) and _has_no_tables(path):
        return FileState("empty", wal)
    if app_id != APPLICATION_ID:
        raise ForeignDatabaseError(
            f"{path} is an SQLite database of another application (application_id "
            f"0x{app_id & 0xFFFFFFFF:08x}, ours is 0x{APPLICATION_ID:08x}); left unchanged")
    if user_version > SCHEMA_VERSION:
        raise SchemaVersionError(newer_message(path, user_version))
    if user_version == 0:
        raise DamagedDatasetError(f"{path} is marked as an aopi_hw dataset but holds no schema "
                                  "(its creation was cut short?); left unchanged")
    return FileState("dataset", wal, user_version)


def newer_message(path: Path, version: int) -> str:
    from aopi_hw import __version__
    return (f"{path} has dataset schema version {version}, newer than this software's "
            f"{SCHEMA_VERSION} (aopi_hw {__version__}); upgrade aopi_hw to open it. "
            "The file was not changed.")


def _has_no_tables(path: Path) -> bool:
    if wal_path(path).exists() and wal_path(path).stat().st_size > 0:
        return False  # content may live in the WAL only: not provably empty
    try:
        con = sqlite3.connect(read_only_uri(path, immutable=True), uri=True)
        try:
            n = con.execute("SELECT count(*) FROM sqlite_schema").fetchone()[0]
        finally:
            con.close()
    except sqlite3.DatabaseError:
        return False
    return n == 0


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
    except sqlite3.OperationalError as exc:
        if interrupted[0]:
            log.warning("%s: the integrity check stopped after its %.1f s budget (%.0f MB); "
                        "the rest of the file is checked as it is read", path, budget_s,
                        path.stat().st_size / 1e6)
            return False
        raise DamagedDatasetError(damaged_message(path, str(exc))) from exc
    except sqlite3.DatabaseError as exc:
        raise DamagedDatasetError(damaged_message(path, str(exc))) from exc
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


def writer_identity() -> dict[str, Any]:
    """Who is recording: pid, host, boot id and process start (stored with a run)."""
    pid = os.getpid()
    return {"pid": pid, "host": socket.gethostname(), "boot_id": _boot_id(),
            "start_ticks": _start_ticks(pid)}


def writer_alive(writer: dict[str, Any] | None) -> bool | None:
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
        return start == writer["start_ticks"]
    return True
