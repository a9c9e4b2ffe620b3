"""Opening modes (read-only never writes), the open-time check (damaged files refused,
salvage), schema 2 and the migration of a v1 file, runs of crashed processes closed as
interrupted, provenance of discard / restore / relabel / keep, duplicate advice refused."""

import hashlib
import json
import logging
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from aopi_hw.errors import (
    DamagedDatasetError,
    DatasetError,
    DuplicateAdviceError,
    ReadOnlyDatasetError,
)
from aopi_hw.learning.operators import apply
from aopi_hw.store import files as dataset_files
from aopi_hw.store.dataset import SCHEMA_VERSION, Dataset
from aopi_hw.store.ending import EndReason, RunEnd
from aopi_hw.store.export import export_csv, export_npz
from aopi_hw.store.salvage import salvage
from aopi_hw.store.schema import MIGRATIONS

REPO = Path(__file__).resolve().parents[2]


def tree(d: Path) -> dict[str, str]:
    """Every file under ``d`` with its hash: a command that writes nothing leaves it equal."""
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(d.rglob("*")) if p.is_file()}


def record(ds, kind="demonstration", n=6, status="complete", teacher="synthetic", x0=0.0):
    rec = ds.begin_run(kind, teacher, (2.0, -1.0, 0.5), (0, 0, 0), "rmp200")
    rec.append_many([(i / 30, (x0 + i, 0.1, -0.1), (0.2, 0.01 * i), (0.01 * i, 0, 0)) for i in range(n)])
    if status != "recording":
        rec.finish(status)
    return rec.run_id


@pytest.fixture
def db(tmp_path):
    path = tmp_path / "d.db"
    with Dataset.open(path) as ds:
        record(ds)
        record(ds, kind="execution", teacher="policy", n=8, x0=10.0)
    return path


# ----------------------------------------------------------------------------- modes
def test_read_only_open_writes_nothing_and_creates_nothing(db, tmp_path):
    before = tree(tmp_path)
    with Dataset.open(db, mode="r") as ds:
        assert ds.read_only and len(ds.runs()) == 2 and len(ds.training_set()[0]) == 6
        with pytest.raises(ReadOnlyDatasetError):
            ds.begin_run("execution", "policy", (0, 0, 0), (0, 0, 0), "rmp200")
        with pytest.raises(ReadOnlyDatasetError):
            ds.mark_interrupted()
        assert tree(tmp_path) == before  # not even -wal/-shm while open
    assert tree(tmp_path) == before
    with Dataset.open_readonly(db) as ds:
        assert ds.mode == "r"


def test_a_file_at_rest_in_wal_mode_is_read_without_side_files(db, tmp_path):
    """Files written before this version are left in WAL mode at rest: a read-only open must
    still not create -wal/-shm beside them (an immutable open)."""
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA journal_mode = WAL").fetchone()[0] == "wal"
    con.close()
    before = tree(tmp_path)
    with Dataset.open(db, mode="r") as ds:
        assert len(ds.runs()) == 2
        assert tree(tmp_path) == before
    with Dataset.open(db, mode="w") as ds:  # lazy: reading only
        assert len(ds.runs()) == 2
    assert tree(tmp_path) == before


def test_write_mode_is_read_only_until_the_first_write(db, tmp_path):
    before = tree(tmp_path)
    with Dataset.open(db, create=False) as ds:
        ds.runs(), ds.training_set(), ds.advice_list()
        assert ds.read_only
    assert tree(tmp_path) == before
    with Dataset.open(db, create=False) as ds:
        record(ds)
        assert not ds.read_only
    assert tree(tmp_path) != before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.db"]  # back to rollback mode


@pytest.mark.parametrize("mode", ["r", "w"])
def test_missing_and_empty_files_are_refused_and_left_alone(mode, tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        Dataset.open(tmp_path / "none.db", mode=mode)
    assert list(tmp_path.iterdir()) == []
    empty = tmp_path / "empty.db"
    empty.write_bytes(b"")
    with pytest.raises(DatasetError, match="empty file"):
        Dataset.open(empty, mode=mode)
    assert empty.read_bytes() == b"" and sorted(p.name for p in tmp_path.iterdir()) == ["empty.db"]


def test_create_mode_makes_a_new_dataset(tmp_path):
    with Dataset.open(tmp_path / "new.db", mode="c") as ds:
        assert ds.schema_version == SCHEMA_VERSION and ds.runs() == []


def test_check_path_creates_nothing(tmp_path, db):
    Dataset.check_path(tmp_path / "new.db", "c")
    Dataset.check_path(db, "w")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.db"]
    with pytest.raises(DatasetError, match="not a directory"):
        Dataset.check_path(tmp_path / "nodir" / "x.db", "c")
    with pytest.raises(DatasetError, match="does not exist"):
        Dataset.check_path(tmp_path / "new.db", "w")
    with pytest.raises(DatasetError, match="directory"):
        Dataset.check_path(tmp_path, "c")


# ----------------------------------------------------------------------------- damage
def damage(path: Path, page: int) -> None:
    """Make one b-tree page unreadable (its page-type byte), as a bad sector would."""
    data = bytearray(path.read_bytes())
    size = int.from_bytes(data[16:18], "big")
    data[size * (page - 1)] = 0xFF
    path.write_bytes(bytes(data))


@pytest.fixture
def big(tmp_path):
    path = tmp_path / "big.db"
    with Dataset.open(path) as ds:
        for k in range(3):
            record(ds, n=3000, x0=k)
    return path


@pytest.mark.parametrize("mode", ["r", "w", "c"])
def test_a_damaged_file_is_refused_with_how_to_recover(big, mode, tmp_path):
    damage(big, 20)
    before = tree(tmp_path)
    with pytest.raises(DamagedDatasetError) as info:
        Dataset.open(big, mode=mode)
    msg = str(info.value)
    assert "damaged" in msg and "nothing was written" in msg and "aopi salvage" in msg
    assert ".recover" in msg and "\n" not in msg
    assert tree(tmp_path) == before


def test_the_check_has_a_time_budget(big, caplog):
    """Past its budget the check stops (warning) and the file opens: the bound on opening
    time is the budget, whatever the file's size."""
    with caplog.at_level(logging.WARNING):
        ds = Dataset(big, mode="r", check_budget_s=0.0)
    with ds:
        assert not ds.checked_whole and len(ds.runs()) == 3
    assert "stopped after its 0.0 s budget" in caplog.text
    with Dataset(big, mode="r") as ds:
        assert ds.checked_whole


def test_salvage_copies_what_is_readable(big, tmp_path):
    with Dataset.open(big, mode="r") as ds:
        n_pages = ds._c.execute("PRAGMA page_count").fetchone()[0]
    damage(big, n_pages // 2)
    before = tree(tmp_path)
    out = tmp_path / "saved.db"
    rep = salvage(big, out)
    assert tree(tmp_path) == {**before, "saved.db": tree(tmp_path)["saved.db"]}  # source untouched
    assert rep.copied["runs"] == 3 and rep.gaps["points"] >= 1 and not rep.complete
    assert 9000 - 200 < rep.copied["points"] < 9000  # one 4 KB page of points lost
    with Dataset.open(out, mode="r") as ds:
        assert ds.integrity_check() == "ok"
        assert sum(r.n_points for r in ds.runs()) == rep.copied["points"]
        z, _, _ = ds.training_set()
        assert len(z) == rep.copied["points"]
    with pytest.raises(DatasetError, match="exists"):
        salvage(big, out)


def test_salvage_lets_go_of_the_damaged_file(big, tmp_path):
    """The salvage's read connection counts as holding the file while it reads and lets go
    of that same file after: while another connection of this process holds it, the close
    is deferred (closing would drop that connection's POSIX locks), then run when it lets
    go, and nothing stays counted (a table's key column once shadowed the file's key)."""
    damage(big, 20)
    assert not Path(f"{big}-wal").exists()     # so salvage reads it immutable
    key = dataset_files.file_key(big)
    dataset_files.hold(key)                    # as an open Dataset of this process does
    try:
        salvage(big, tmp_path / "saved.db")
        assert dataset_files._open_count.get(key) == 1          # only ours is left
        assert len(dataset_files._deferred.get(key, [])) == 1   # salvage's close waits
    finally:
        dataset_files.let_go(key)
    assert key not in dataset_files._open_count and key not in dataset_files._deferred



# ----------------------------------------------------------------------------- schema
def _v1_file(path: Path) -> None:
    """A dataset as schema 1 wrote it (MIGRATIONS[0] is exactly the v1 schema)."""
    con = sqlite3.connect(path, isolation_level=None)
    con.execute("PRAGMA application_id = 1095716937")
    con.execute("BEGIN")
    MIGRATIONS[0](con)
    con.execute("INSERT INTO migrations VALUES (1, '2026-01-01T00:00:00+00:00', '0.0.9')")
    con.execute("PRAGMA user_version = 1")
    for rid, (kind, status) in enumerate((("demonstration", "complete"), ("execution", "complete"),
                                          ("demonstration", "recording")), 1):
        con.execute("INSERT INTO runs VALUES (?, ?, 'synthetic', 1, 2, 0.5, 0, 0, 0, 'rmp200', "
                    "'0.0.9', 't', NULL, ?, '', '{}')", (rid, kind, status))
        for i in range(4):
            con.execute("INSERT INTO points VALUES (?, ?, ?, ?, 0, 0, 0.2, 0, 0, 0, 0, NULL, NULL,"
                        " NULL, NULL, NULL)", (rid, i, i / 30, float(i)))
    con.execute("INSERT INTO advice VALUES (1, 2, 8, 'overall_speed', 'null', 0, 2, 'ana', 't', NULL)")
    for i in range(2):
        con.execute("INSERT INTO advice_points VALUES (1, ?, ?, 0, 0, 0, 0, 0, 0, 0, 0)", (i, i))
    con.execute("COMMIT")
    con.execute("PRAGMA journal_mode = WAL")  # how v1 left its files
    con.close()


def test_a_v1_file_is_read_without_migrating_then_migrated_by_the_first_write(tmp_path):
    path = tmp_path / "v1.db"
    _v1_file(path)
    before = tree(tmp_path)
    with Dataset.open(path, mode="r") as ds:
        assert ds.schema_version == 1
        runs = ds.runs()
        assert [r.status for r in runs] == ["complete", "complete", "recording"]
        assert runs[0].end_reason is None and runs[0].success is None and runs[0].in_training
        assert ds.run_changes() == [] and len(ds.training_set()[0]) == 4 + 2
    assert tree(tmp_path) == before
    with Dataset.open(path, mode="w") as ds:
        ds.undo_advice(1)  # the first write migrates
        assert ds.schema_version == SCHEMA_VERSION == 2
        runs = ds.runs()
        assert [r.n_points for r in runs] == [4, 4, 4]
        assert runs[2].status == "interrupted"  # left recording by v1: no live writer known
        assert ds.run_changes(3)[0].action == "interrupted"
        assert ds.advice(1).retracted and len(ds.training_set()[0]) == 4
        rec = ds.begin_run("demonstration", "human", (1, 0, 0), (0, 0, 0), "rmp200")
        rec.finish("safety_stop", end=RunEnd(EndReason.SAFETY_STOP, "estop"))  # a v2 status
        assert (ds.run(rec.run_id).status, ds.run(rec.run_id).end_detail) == ("safety_stop", "estop")
    con = sqlite3.connect(path)
    assert con.execute("SELECT version FROM migrations").fetchall() == [(1,), (2,)]
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    assert con.execute("PRAGMA foreign_key_check").fetchall() == []
    con.close()


def test_finish_records_the_end_errors_and_success(tmp_path):
    with Dataset.open(tmp_path / "d.db") as ds:
        rec = ds.begin_run("execution", "policy", (2, -1, 0), (0, 0, 0), "rmp200")
        rec.append(0.0, (5, 0, 0), (0.3, 0), (0, 0, 0))
        with pytest.raises(DatasetError):
            rec.finish("interrupted")
        with pytest.raises(DatasetError):
            rec.finish("complete", position_error_m=float("nan"))
        rec.finish("complete", end=RunEnd(EndReason.TIMEOUT), final_pose=(1.9, -1.2, 0.3),
                   final_pose_source="ground_truth", position_error_m=0.22,
                   heading_error_rad=0.3, success=False, end_pose_success=True)
        info = ds.run(rec.run_id)
        assert (info.end_reason, info.end_detail, info.end) == ("timeout", None, RunEnd(EndReason.TIMEOUT))
        assert info.final_pose == (1.9, -1.2, 0.3) and info.final_pose_source == "ground_truth"
        assert (info.position_error_m, info.heading_error_rad) == (0.22, 0.3)
        assert info.success is False and info.end_pose_success is True
        assert info.writer["pid"] == os.getpid()


# ----------------------------------------------------------------------------- crashes
WRITER = textwrap.dedent("""
    import sys
    from aopi_hw.store.dataset import Dataset
    ds = Dataset(sys.argv[1])
    rec = ds.begin_run("demonstration", "human", (1, 1, 0), (0, 0, 0), "rmp200")
    for i in range(50):
        rec.append(i / 30, [i, 0, 0], [0.1, 0], [0, 0, 0])
    print(rec.run_id, flush=True)
    sys.stdin.read()
""")


def test_a_dead_processs_recording_is_closed_as_interrupted_a_live_one_is_not(tmp_path):
    path = tmp_path / "d.db"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    procs = [subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, env=env) for _ in range(2)]
    try:
        dead, live = (int(p.stdout.readline()) for p in procs)
        procs[0].send_signal(signal.SIGKILL)
        procs[0].wait(10)
        with Dataset.open(path, mode="r") as ds:  # reading closes nothing
            assert ds.run(dead).status == ds.run(live).status == "recording"
        with Dataset.open(path) as ds:
            mine = record(ds, status="recording")  # this process's own: alive
            assert ds.run(dead).status == "interrupted"
            assert ds.run(live).status == "recording" and ds.run(mine).status == "recording"
            info = ds.run(dead)
            assert info.n_points == 50 and not info.in_training and info.ended_utc
            (ch,) = ds.run_changes(dead)
            assert ch.who.startswith("aopi_hw") and str(procs[0].pid) in ch.reason
            # kept by the user: into D, recorded; and out again
            n0 = len(ds.training_set()[0])
            (keep,) = ds.relabel(dead, who="ana", reason="stopped before the crash", kept=True)
            assert (keep.action, keep.old_value, keep.new_value) == ("keep", "0", "1")
            assert ds.run(dead).in_training and len(ds.training_set()[0]) == n0 + 50
            ds.relabel(dead, who="ana", kept=False)
            assert len(ds.training_set()[0]) == n0
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()


# ----------------------------------------------------------------------------- provenance
def test_discard_and_undo_are_recorded_never_deleted(db):
    with Dataset.open(db) as ds:
        demo = ds.runs(kind="demonstration")[0].id
        ex = ds.runs(kind="execution")[0].id
        adv = ds.add_advice(ex, 4, "less", 0, 4, apply(4, ds.run_segment(ex), 0, 4, "less"), "ana")
        assert len(ds.training_set()[0]) == 6 + 4
        ch = ds.discard(demo, who="ana", reason="slipped")
        assert (ch.action, ch.old_value, ch.new_value, ch.who, ch.reason) == (
            "discard", "complete", "discarded", "ana", "slipped")
        assert ds.run(demo).n_points == 6 and len(ds.runs()) == 2  # still listed, points kept
        assert len(ds.training_set()[0]) == 4
        ds.discard(ex, who="ana")  # its advice leaves D with it (the record stays in force)
        assert len(ds.training_set()[0]) == 0 and not ds.advice(adv).retracted
        with pytest.raises(DatasetError, match="already discarded by ana"):
            ds.discard(demo, who="bo")
        with pytest.raises(DatasetError, match="discarded"):
            ds.add_advice(ex, 4, "more", 0, 4, apply(4, ds.run_segment(ex), 0, 4, "more"), "ana")
        ds.restore(demo, who="bo", reason="it was fine")
        ds.restore(ex, who="bo")
        assert ds.run(demo).status == "complete" and len(ds.training_set()[0]) == 10
        with pytest.raises(DatasetError, match="not discarded"):
            ds.restore(demo, who="bo")
        assert [c.action for c in ds.run_changes(demo)] == ["discard", "restore"]
        with pytest.raises(DatasetError):
            ds.discard(demo, who=" ")


def test_a_teacher_discard_is_restored_as_complete(tmp_path):
    with Dataset.open(tmp_path / "d.db") as ds:
        rec = ds.begin_run("demonstration", "human", (1, 0, 0), (0, 0, 0), "rmp200")
        rec.append(0.0, (1, 0, 0), (0.1, 0), (0, 0, 0))
        rec.finish("discarded", end=RunEnd(EndReason.SOURCE_DONE, "discard"))
        ds.restore(rec.run_id, who="ana", reason="pressed discard by mistake")
        assert ds.run(rec.run_id).status == "complete" and ds.run(rec.run_id).in_training


def test_relabel(db):
    with Dataset.open(db) as ds:
        ex = ds.runs(kind="execution")[0].id
        changes = ds.relabel(ex, who="ana", reason="it was me driving", kind="demonstration",
                             teacher="human")
        assert [(c.field, c.old_value, c.new_value) for c in changes] == [
            ("kind", "execution", "demonstration"), ("teacher", "policy", "human")]
        assert ds.run(ex).in_training and len(ds.training_set()[0]) == 6 + 8
        with pytest.raises(DatasetError, match="nothing to change"):
            ds.relabel(ex, who="ana", kind="demonstration")
        with pytest.raises(DatasetError, match="only an aborted"):
            ds.relabel(ex, who="ana", kept=True)
        with pytest.raises(DatasetError):
            ds.relabel(ex, who="ana", teacher="cat")


def test_the_same_advice_twice_is_refused_naming_the_first(db):
    with Dataset.open(db) as ds:
        ex = ds.runs(kind="execution")[0].id
        seg = apply(0, ds.run_segment(ex), 2, 6, (3.0, -1.0, 0.5))
        a = ds.add_advice(ex, 0, [3.0, -1.0, 0.5], 2, 6, seg, "ana")
        v = ds.version
        with pytest.raises(DuplicateAdviceError, match=f"#{a} .*by ana"):
            ds.add_advice(ex, 0, [3.0, -1.0, 0.5], 2, 6, seg, "bo")
        assert ds.version == v and len(ds.advice_list()) == 1
        ds.add_advice(ex, 0, [3.0, -1.0, 0.5], 2, 5, apply(0, ds.run_segment(ex), 2, 5, (3.0, -1.0, 0.5)), "ana")
        ds.undo_advice(a)  # once undone, it may be given again
        ds.add_advice(ex, 0, [3.0, -1.0, 0.5], 2, 6, seg, "ana")
        assert len(ds.advice_list(include_retracted=False)) == 2


def test_run_changes_are_exported(db, tmp_path):
    with Dataset.open(db) as ds:
        ds.discard(1, who="ana", reason="x")
        files = export_csv(ds, tmp_path / "csv")
        npz = export_npz(ds, tmp_path / "d.npz")
    text = (tmp_path / "csv" / "run_changes.csv").read_text()
    assert "discard" in text and "ana" in text and any(p.name == "run_changes.csv" for p in files)
    with np.load(npz, allow_pickle=False) as f:
        assert f["run_changes.action"].tolist() == ["discard"]
        assert f["runs.end_reason"].shape == (2,)
    json.dumps(str(npz))


def test_a_locked_file_is_busy_not_damaged(db):
    from aopi_hw.store.files import open_error

    holder = sqlite3.connect(db, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    try:
        con = sqlite3.connect(db, timeout=0)
        with pytest.raises(sqlite3.OperationalError) as info:
            con.execute("SELECT count(*) FROM runs").fetchall()
        con.close()
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    err = open_error(db, info.value)
    assert type(err) is DatasetError and "locked by another process" in str(err)
    assert "damaged" not in str(err)
    corrupt = sqlite3.DatabaseError("database disk image is malformed")
    assert isinstance(open_error(db, corrupt), DamagedDatasetError)


CREATOR = textwrap.dedent("""
    import sys
    from aopi_hw.store.dataset import Dataset
    sys.stdin.readline()                     # start together
    with Dataset.open(sys.argv[1]) as ds:
        rec = ds.begin_run("demonstration", "human", (1, 1, 0), (0, 0, 0), "rmp200")
        rec.append(0.0, [1, 0, 0], [0.1, 0], [0, 0, 0])
        rec.finish("complete")
    print("ok", rec.run_id, flush=True)
""")


@pytest.mark.parametrize("trial", range(6))
def test_processes_writing_one_dataset_at_once_all_commit(trial, tmp_path):
    """Four processes open the same dataset (new, or existing) and each records a run at
    the same moment: four runs, four ids. (Before the in-process descriptor bookkeeping in
    aopi_hw.store.files, closing the header-read descriptor dropped SQLite's locks: two
    processes committed the same run id in about one trial of four.)"""
    path = tmp_path / "d.db"
    if trial % 2:
        Dataset.open(path).close()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    procs = [subprocess.Popen([sys.executable, "-c", CREATOR, str(path)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for _ in range(4)]
    for p in procs:
        p.stdin.write("go\n")
        p.stdin.flush()
    results = [p.communicate(timeout=60) for p in procs]
    assert all(out.startswith("ok") for out, _ in results), results
    ids = sorted(int(out.split()[1]) for out, _ in results)
    with Dataset.open(path, mode="r") as ds:
        assert ids == [1, 2, 3, 4] and [r.id for r in ds.runs()] == ids
        assert [r[0] for r in ds._c.execute("SELECT version FROM migrations")] == [1, 2]
        assert ds.integrity_check() == "ok"
