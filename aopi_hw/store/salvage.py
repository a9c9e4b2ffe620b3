"""Copy what a damaged dataset still holds into a new one (``aopi salvage``).

SQLite keeps each table as a b-tree ordered by its key. A damaged page makes every query
that touches it fail, but the rows on the other pages are still reachable by seeking to a
key past the damage. :func:`salvage` reads each table in key order; when a read fails it
finds, by bisection over the key, the first key from which reading works again, and goes on
from there. What it copies is exactly what SQLite could read; the rows it could not are
counted per table (as the key ranges skipped). The source is opened read-only and never
written; the destination must not exist.
"""

from __future__ import annotations

import logging
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, cast

from aopi_hw.errors import DatasetError
from aopi_hw.store.files import close_later, file_key, hold, let_go, read_only_uri, wal_path
from aopi_hw.store.schema import legacy_views, now_utc

if TYPE_CHECKING:
    from aopi_hw.store.dataset import Dataset

log = logging.getLogger(__name__)

#: table -> (key column, parent table and the column naming it), parents first.
_TABLES: dict[str, tuple[str, tuple[str, str] | None]] = {
    "runs": ("id", None),
    "run_changes": ("id", ("runs", "run_id")),
    "points": ("idx", ("runs", "run_id")),
    "advice": ("id", ("runs", "run_id")),
    "advice_points": ("idx", ("advice", "advice_id")),
}
#: Give up on a table (or one run's points) after this many unreadable stretches.
MAX_GAPS = 1000
#: Keys are probed up to this value when skipping past damage.
_KEY_LIMIT = 1 << 40


@dataclass
class SalvageReport:
    """Rows copied per table, stretches skipped per table (each one or more rows lost) and
    rows dropped because their parent row was lost (e.g. points of an unreadable run)."""

    source: str
    destination: str
    copied: dict[str, int] = field(default_factory=dict)
    gaps: dict[str, int] = field(default_factory=dict)
    orphans: dict[str, int] = field(default_factory=dict)
    unreadable: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        """True when nothing was skipped."""
        return not (any(self.gaps.values()) or any(self.orphans.values()) or self.unreadable)

    def to_dict(self) -> dict[str, object]:
        return {"source": self.source, "destination": self.destination, "copied": self.copied,
                "gaps": self.gaps, "orphans": self.orphans, "unreadable_tables": self.unreadable,
                "complete": self.complete}


class _Reader:
    """Rows of one table (optionally of one parent: ``WHERE pcol = pid``) in key order,
    stepping over what cannot be read."""

    def __init__(self, con: sqlite3.Connection, table: str, key: str,
                 parent: tuple[str, int] | None = None) -> None:
        self.con, self.table, self.key = con, table, key
        self.where = "" if parent is None else f" AND {parent[0]} = {int(parent[1])}"

    def query(self, after: int, limit: int | None = None) -> sqlite3.Cursor:
        lim = "" if limit is None else f" LIMIT {limit}"
        # names come from the fixed table list above
        return self.con.execute(f"SELECT * FROM {self.table} WHERE {self.key} > ?{self.where}"
                                f" ORDER BY {self.key}{lim}", (after,))

    def works(self, after: int) -> bool:
        try:
            self.query(after, 1).fetchall()
            return True
        except sqlite3.DatabaseError:
            return False

    def next_readable(self, after: int) -> int | None:
        """The smallest key k >= ``after`` from which reading works (by doubling, then
        bisection); None when nothing past ``after`` can be read."""
        lo, step = after, 1
        while not self.works(lo + step):
            step *= 2
            if lo + step >= _KEY_LIMIT:
                return None
        hi = lo + step  # works(hi) and not works(lo)
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if self.works(mid):
                hi = mid
            else:
                lo = mid
        return hi

    def rows(self) -> tuple[list[str], list[tuple[object, ...]], int]:
        cols: list[str] = []
        out: list[tuple[object, ...]] = []
        gaps, after = 0, -(1 << 62)
        while True:
            try:
                cur = self.query(after)
                cols = [d[0] for d in cur.description]
                k = cols.index(self.key)
                for row in cur:
                    out.append(row)
                    after = int(row[k])
                return cols, out, gaps
            except sqlite3.DatabaseError as exc:
                gaps += 1
                log.info("%s%s: unreadable after key %s: %s", self.table, self.where, after, exc)
                nxt = None if gaps > MAX_GAPS else self.next_readable(max(after, -1))
                if nxt is None:
                    return cols, out, gaps
                after = nxt


def salvage(source: str | Path, destination: str | Path) -> SalvageReport:
    """Copy every readable row of ``source`` into the new dataset ``destination``."""
    from aopi_hw.store.dataset import Dataset

    src, dst = Path(source), Path(destination)
    if not src.is_file():
        raise DatasetError(f"{src} is not a file")
    if dst.exists() or dst.is_symlink():
        raise DatasetError(f"{dst} exists; salvage writes a new file (choose another --out)")
    if dst.resolve() == src.resolve():
        raise DatasetError("the salvaged copy must go to another file than the damaged one")
    immutable = not wal_path(src).exists()
    con = sqlite3.connect(read_only_uri(src, immutable=immutable), uri=True)
    key = file_key(src)
    hold(key)
    report = SalvageReport(str(src), str(dst))
    try:
        try:
            version = int(con.execute("PRAGMA user_version").fetchone()[0])
            legacy_views(con, version)
        except (sqlite3.DatabaseError, ValueError) as exc:
            raise DatasetError(f"{src}: not even the schema is readable ({exc}); nothing to "
                               "salvage with aopi (try `sqlite3 FILE .recover`)") from exc
        tables: dict[str, tuple[list[str], list[tuple[object, ...]], int]] = {}
        # the table's key column: not `key`, which is the file's (released in `finally`)
        for name, (key_col, parent) in _TABLES.items():
            cols: list[str] = []
            rows: list[tuple[object, ...]] = []
            gaps = 0
            try:
                if parent is None or name in ("run_changes", "advice"):
                    cols, rows, gaps = _Reader(con, name, key_col).rows()
                else:  # per parent: damage in one run's points does not cost the next run's
                    # a parent's id is its INTEGER PRIMARY KEY (the rowid): an int
                    for pid in sorted(cast("int", r[0]) for r in tables[parent[0]][1]):
                        c, r, g = _Reader(con, name, key_col, (parent[1], pid)).rows()
                        cols, rows, gaps = c or cols, rows + r, gaps + g
            except sqlite3.DatabaseError as exc:  # e.g. the table's root page itself
                log.info("%s unreadable: %s", name, exc)
                report.unreadable.append(name)
                gaps += 1
            tables[name] = (cols, rows, gaps)
    finally:
        let_go(key)
        if immutable:  # its descriptor outlives any other connection of ours to the file
            close_later(key, con.close)
        else:
            con.close()
    try:
        _write_copy(Dataset(dst, mode="c"), tables, report, src)
    except BaseException:
        for f in (dst, Path(f"{dst}-wal"), Path(f"{dst}-shm"), Path(f"{dst}-journal")):
            f.unlink(missing_ok=True)  # ours: made a moment ago
        raise
    return report


def _write_copy(out: Dataset, tables: dict[str, tuple[list[str], list[tuple[object, ...]], int]],
                report: SalvageReport, src: Path) -> None:
    with out:
        with out._write(durable=True) as w:
            ids: dict[str, set[object]] = {}
            for name, (_key, parent) in _TABLES.items():
                cols, rows, gaps = tables[name]
                kept = rows
                if parent is not None and cols:
                    i = cols.index(parent[1])
                    kept = [r for r in rows if r[i] in ids.get(parent[0], set())]
                if kept:
                    w.executemany(f"INSERT INTO {name} ({', '.join(cols)}) VALUES "
                                  f"({', '.join('?' * len(cols))})", kept)
                if "id" in cols:
                    ids[name] = {r[cols.index("id")] for r in kept}
                report.copied[name] = len(kept)
                report.gaps[name] = gaps
                report.orphans[name] = len(rows) - len(kept)
            w.execute("INSERT INTO meta(key, value) VALUES ('salvaged_from', ?)",
                      (f"{src.resolve()} at {now_utc()}",))
