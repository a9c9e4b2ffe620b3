"""The SQLite store: round trips, D, advice and undo, refusal of foreign files, crash safety."""

import hashlib
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from aopi_hw.errors import DatasetError, ForeignDatabaseError, SchemaVersionError
from aopi_hw.learning.operators import apply, get
from aopi_hw.learning.policy import PolicyCache
from aopi_hw.store.dataset import APPLICATION_ID, MIGRATIONS, SCHEMA_VERSION, Dataset
from aopi_hw.store.export import export_csv, export_npz

REPO = Path(__file__).resolve().parents[2]


def record(ds, kind="demonstration", n=5, status="complete", offset=0.0, teacher="human"):
    rec = ds.begin_run(kind, teacher, (1.0, 2.0, 0.5), (0.0, 0.0, 0.0), "rmp200", notes="n", meta={"seed": 3})
    for i in range(n):
        rec.append(
            i / 30.0, [offset + i, 0.1 * i, -0.1 * i], [0.2 + offset, 0.01 * i], [0.01 * i, 0.0, 0.0],
            commanded=[0.2, 0.0] if i % 2 == 0 else None, measured=[0.19, 0.001], extra={"axes": [i, -i]} if i == 1 else None,
        )
    if status != "recording":
        rec.finish(status)
    return rec


def sha(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def side_files(path):
    return [p for p in (Path(str(path) + "-wal"), Path(str(path) + "-shm")) if p.exists()]


def test_round_trip(tmp_path):
    db = tmp_path / "d.db"
    with Dataset.open(db) as ds:
        rec = record(ds)
        run_id = rec.run_id
        assert rec.n_points == 5
    with Dataset(db, create=False) as ds:
        info = ds.run(run_id)
        assert (info.kind, info.teacher, info.status, info.robot_model, info.n_points) == ("demonstration", "human", "complete", "rmp200", 5)
        assert info.goal == (1.0, 2.0, 0.5) and info.start_pose == (0.0, 0.0, 0.0)
        assert info.meta == {"seed": 3} and info.notes == "n" and info.ended_utc is not None
        pts = ds.points(run_id)
        np.testing.assert_array_equal(pts.idx, np.arange(5))
        np.testing.assert_allclose(pts.t_s, np.arange(5) / 30.0)
        np.testing.assert_allclose(pts.observations[3], [3.0, 0.3, -0.3])
        np.testing.assert_allclose(pts.actions[4], [0.2, 0.04])
        np.testing.assert_allclose(pts.poses[2], [0.02, 0.0, 0.0])
        assert np.isnan(pts.commanded[1]).all() and pts.commanded[0].tolist() == [0.2, 0.0]
        np.testing.assert_allclose(pts.measured, [[0.19, 0.001]] * 5)
        assert pts.extra == [None, {"axes": [1, -1]}, None, None, None]
        assert ds.schema_version == SCHEMA_VERSION == len(MIGRATIONS)
        assert ds.integrity_check() == "ok"
        seg = ds.run_segment(run_id)
        assert len(seg) == 5


def test_file_header_and_wal(tmp_path):
    db = tmp_path / "d.db"
    with Dataset(db) as ds:
        record(ds)
        assert ds._c.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
    assert con.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    assert con.execute("SELECT version FROM migrations").fetchall() == [(1,), (2,)]
    # at rest (the last writer closed) the file is back in rollback-journal mode
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "delete"
    con.close()
    assert side_files(db) == []


def test_training_set_and_advice_undo(tmp_path):
    with Dataset(tmp_path / "d.db") as ds:
        demo = record(ds, n=4).run_id
        record(ds, n=3, status="discarded")
        record(ds, n=3, status="recording")
        execution = record(ds, kind="execution", teacher="policy", n=6, offset=10.0).run_id
        Z, A, G = ds.training_set()
        assert Z.shape == (4, 3) and set(G.tolist()) == {demo}

        run = ds.run_segment(execution)
        corrected = apply(7, run, 1, 4, "ac")
        v0 = ds.version
        adv = ds.add_advice(execution, get(7), "ac", 1, 4, corrected, advisor="alice")
        assert ds.version != v0
        Z, A, G = ds.training_set()
        assert Z.shape == (7, 3)
        assert G.tolist() == [demo] * 4 + [-adv] * 3
        # v = 10.2 m/s ramped by 4/3, 5/3, 2 and clipped to the 1.0 m/s default limit
        np.testing.assert_allclose(A[4:], [[1.0, 0.01], [1.0, 0.02], [1.0, 0.03]])
        np.testing.assert_allclose(Z[4:], run.observations[1:4])
        rec = ds.advice(adv)
        assert (rec.op_number, rec.op_name, rec.parameter, rec.seg_start, rec.seg_end, rec.advisor) == (
            7, "translational_acceleration", "ac", 1, 4, "alice")
        np.testing.assert_array_equal(ds.advice_points(adv)["source_idx"], [1, 2, 3])

        goal_adv = ds.add_advice(execution, 0, [3.0, 1.0, 0.0], 0, 2, apply(0, run, 0, 2, (3.0, 1.0, 0.0)), "bob")
        assert ds.advice(goal_adv).parameter == [3.0, 1.0, 0.0]
        assert len(ds.training_set()[0]) == 9

        v1 = ds.version
        ds.undo_advice(adv)
        assert ds.version != v1
        assert ds.advice(adv).retracted
        Z, A, G = ds.training_set()
        assert len(Z) == 6 and -adv not in G.tolist()
        with pytest.raises(DatasetError):
            ds.undo_advice(adv)
        assert [a.id for a in ds.advice_list(execution, include_retracted=False)] == [goal_adv]
        assert [a.id for a in ds.advice_list()] == [adv, goal_adv]


def test_advice_is_all_or_nothing(tmp_path):
    db = tmp_path / "d.db"
    with Dataset(db) as ds:
        execution = record(ds, kind="execution", n=6).run_id
        # A trigger makes the third advice point fail mid-transaction.
        ds._c.execute("CREATE TRIGGER fail BEFORE INSERT ON advice_points WHEN NEW.idx = 2 "
                      "BEGIN SELECT RAISE(ABORT, 'injected'); END")
        corrected = apply(1, ds.run_segment(execution), 0, 4)
        v = ds.version
        with pytest.raises(sqlite3.DatabaseError):
            ds.add_advice(execution, 1, None, 0, 4, corrected, "alice")
        assert ds.advice_list() == [] and ds.version == v
        assert ds._c.execute("SELECT count(*) FROM advice_points").fetchone()[0] == 0


def test_advice_validation(tmp_path):
    with Dataset(tmp_path / "d.db") as ds:
        execution = record(ds, kind="execution", n=6).run_id
        recording = record(ds, kind="execution", n=2, status="recording").run_id
        seg = apply(1, ds.run_segment(execution), 0, 3)
        for args in [(execution, 1, None, 0, 4, seg), (execution, 1, None, 4, 10, seg), (execution, 1, None, 3, 3, seg),
                     (recording, 1, None, 0, 3, seg), (999, 1, None, 0, 3, seg)]:
            with pytest.raises(DatasetError):
                ds.add_advice(*args, advisor="a")
        with pytest.raises(DatasetError):
            ds.add_advice(execution, 1, None, 0, 3, seg, advisor="")
        with pytest.raises(DatasetError):
            ds.undo_advice(12345)


def test_recorder_rules(tmp_path):
    with Dataset(tmp_path / "d.db") as ds:
        rec = record(ds, n=2)
        with pytest.raises(DatasetError):
            rec.append(1.0, [0, 0, 0], [0, 0], [0, 0, 0])
        with pytest.raises(DatasetError):
            rec.finish()
        r2 = ds.begin_run("execution", "policy", (0, 0, 0), (0, 0, 0), "rmp200")
        with pytest.raises(DatasetError):
            r2.append(0.0, [0, float("nan"), 0], [0, 0], [0, 0, 0])
        with pytest.raises(DatasetError):
            r2.append(0.0, [0, 0], [0, 0], [0, 0, 0])
        assert r2.append_many([(0.0, [0, 0, 0], [0, 0], [0, 0, 0]), (0.1, [1, 0, 0], [0, 0], [0, 0, 0])]) == [0, 1]
        r2.discard()
        assert ds.run(r2.run_id).status == "discarded"
        with pytest.raises(RuntimeError):
            with ds.begin_run("execution", "policy", (0, 0, 0), (0, 0, 0), "rmp200") as r3:
                raise RuntimeError("e-stop")
        assert ds.run(r3.run_id).status == "aborted"
        with pytest.raises(DatasetError):
            ds.begin_run("dance", "human", (0, 0, 0), (0, 0, 0), "rmp200")
        with pytest.raises(DatasetError):
            ds.begin_run("execution", "cat", (0, 0, 0), (0, 0, 0), "rmp200")
        dangling = ds.begin_run("execution", "policy", (0, 0, 0), (0, 0, 0), "rmp200").run_id
        assert ds.mark_interrupted() == [dangling]
        assert ds.run(dangling).status == "interrupted"
        assert [c.action for c in ds.run_changes(dangling)] == ["interrupted"]
        assert len(ds.runs(kind="execution")) == 3 and len(ds.runs(status="complete")) == 1


def test_batched_commits(tmp_path):
    """commit_every=N: a tick is checked when appended, committed with its batch; what a
    second reader sees (what a crash would leave) is every full batch; finish, flush and an
    aborting exit commit the rest."""
    path = tmp_path / "d.db"

    def on_disk(run_id):
        con = sqlite3.connect(path)
        try:
            return con.execute("SELECT count(*) FROM points WHERE run_id = ?", (run_id,)).fetchone()[0]
        finally:
            con.close()

    with Dataset(path) as ds:
        with pytest.raises(DatasetError, match="commit_every"):
            ds.begin_run("execution", "policy", (0, 0, 0), (0, 0, 0), "rmp200", commit_every=0)
        assert ds.runs() == []  # refused before the run was written
        rec = ds.begin_run("execution", "policy", (0, 0, 0), (0, 0, 0), "rmp200", commit_every=3)
        for i in range(5):
            assert rec.append(i / 30, [i, 0, 0], [0.1, 0], [0, 0, 0]) == i
            assert on_disk(rec.run_id) == rec.committed_points == 3 * ((i + 1) // 3)
        assert rec.n_points == 5
        with pytest.raises(DatasetError, match="finite"):  # refused at once, not at the commit
            rec.append(0.2, [0, float("nan"), 0], [0, 0], [0, 0, 0])
        assert rec.append_many([(0.3, [5, 0, 0], [0, 0], [0, 0, 0])]) == [5]
        assert on_disk(rec.run_id) == 6  # append_many commits what waited too
        rec.append(0.4, [6, 0, 0], [0, 0], [0, 0, 0])
        rec.finish()
        assert ds.run(rec.run_id).n_points == 7
        assert ds.points(rec.run_id).observations[:, 0].tolist() == list(range(7))
        once = ds.begin_run("execution", "policy", (0, 0, 0), (0, 0, 0), "rmp200",
                            commit_every=None)
        for i in range(40):
            once.append(i / 30, [i, 0, 0], [0, 0], [0, 0, 0])
        assert on_disk(once.run_id) == 0
        once.flush()
        assert on_disk(once.run_id) == 40
        with pytest.raises(RuntimeError):
            with ds.begin_run("execution", "policy", (0, 0, 0), (0, 0, 0), "rmp200",
                              commit_every=None) as r3:
                r3.append(0.0, [1, 0, 0], [0, 0], [0, 0, 0])
                raise RuntimeError("e-stop")
        assert ds.run(r3.run_id).status == "aborted" and ds.run(r3.run_id).n_points == 1


def test_recorder_vectors_fast_path_matches_numpy(tmp_path):
    """Tuples, lists and float arrays (the recorder's fast path) store exactly what the
    general numpy path stores; anything else still gets its clear error."""
    with Dataset(tmp_path / "d.db") as ds:
        rec = ds.begin_run("execution", "policy", (0, 0, 0), (0, 0, 0), "rmp200")
        forms = [(0.1, 2, -3.5), [0.1, 2, -3.5], np.array([0.1, 2, -3.5]),
                 np.array([0.1, 2, -3.5], dtype=np.float32), [[0.1], [2], [-3.5]],
                 (np.float64(0.1), np.int64(2), -3.5), ("0.1", "2", "-3.5"), (True, 2, -3.5)]
        for k, z in enumerate(forms):
            rec.append(k, z, [0, 0], [0, 0, 0])
        for bad, msg in (((1, 2), "3 values"), ((1, "x", 2), "could not convert|must"),
                         ((1, float("inf"), 2), "finite"), ([1, None, 2], "finite|must|float"),
                         (np.array([1.0, np.nan, 2.0]), "finite")):
            with pytest.raises((DatasetError, ValueError, TypeError), match=msg):
                rec.append(9, bad, [0, 0], [0, 0, 0])
        rec.finish()
        got = ds.points(rec.run_id).observations
        want = np.array([np.asarray(z, dtype=float).reshape(-1) for z in forms])
        assert np.array_equal(got, want)


def test_close_is_idempotent(tmp_path):
    ds = Dataset(tmp_path / "d.db")
    ds.close()
    ds.close()
    with pytest.raises(DatasetError):
        ds.runs()


def test_missing_file_without_create(tmp_path):
    with pytest.raises(DatasetError):
        Dataset(tmp_path / "nope.db", create=False)
    assert not (tmp_path / "nope.db").exists()


def test_empty_file_is_initialised(tmp_path):
    db = tmp_path / "empty.db"
    db.write_bytes(b"")
    with Dataset(db) as ds:
        assert ds.schema_version == SCHEMA_VERSION


def _assert_untouched(db, exc_type):
    before = sha(db)
    with pytest.raises(exc_type) as info:
        Dataset(db)
    assert sha(db) == before
    assert side_files(db) == []
    message = str(info.value)
    assert str(db) in message
    assert "unchanged" in message or "not changed" in message


def test_refuses_non_sqlite(tmp_path):
    db = tmp_path / "notes.db"
    db.write_text("just some text, not a database\n" * 10)
    _assert_untouched(db, ForeignDatabaseError)


def test_refuses_foreign_sqlite(tmp_path):
    db = tmp_path / "other.db"
    con = sqlite3.connect(db)
    con.execute("CREATE TABLE customers (id INTEGER, name TEXT)")
    con.execute("INSERT INTO customers VALUES (1, 'x')")
    con.commit()
    con.close()
    _assert_untouched(db, ForeignDatabaseError)
    db2 = tmp_path / "otherapp.db"
    con = sqlite3.connect(db2)
    con.execute("PRAGMA application_id = 1234")
    con.close()
    _assert_untouched(db2, ForeignDatabaseError)


def test_refuses_foreign_wal_sqlite(tmp_path):
    db = tmp_path / "walother.db"
    con = sqlite3.connect(db)
    con.execute("PRAGMA journal_mode = WAL")
    con.execute("CREATE TABLE t (x)")
    con.commit()
    con.close()
    _assert_untouched(db, ForeignDatabaseError)


def test_refuses_newer_schema(tmp_path):
    db = tmp_path / "new.db"
    with Dataset(db) as ds:
        record(ds)
    con = sqlite3.connect(db)
    con.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    con.close()
    assert side_files(db) == []
    _assert_untouched(db, SchemaVersionError)


def test_exports(tmp_path):
    with Dataset(tmp_path / "d.db") as ds:
        record(ds, n=4)
        execution = record(ds, kind="execution", n=5).run_id
        ds.add_advice(execution, 8, None, 0, 2, apply(8, ds.run_segment(execution), 0, 2), "carol")
        npz = export_npz(ds, tmp_path / "d.npz")
        files = export_csv(ds, tmp_path / "csv")
    with np.load(npz, allow_pickle=False) as f:
        assert f["train.Z"].shape == (6, 3)
        np.testing.assert_array_equal(f["train.A"][4:], np.zeros((2, 2)))
        assert f["points.idx"].shape == (9,)
        assert f["runs.kind"].tolist() == ["demonstration", "execution"]
        assert f["advice.advisor"].tolist() == ["carol"]
    names = sorted(p.name for p in files)
    assert names == ["advice.csv", "advice_points.csv", "points.csv", "run_changes.csv", "runs.csv",
                     "training_set.csv"]
    lines = (tmp_path / "csv" / "training_set.csv").read_text().splitlines()
    assert lines[0] == "z0,z1,z2,v_mps,w_radps,group" and len(lines) == 7
    assert len((tmp_path / "csv" / "points.csv").read_text().splitlines()) == 10


def test_policy_cache_follows_the_store(tmp_path):
    with Dataset(tmp_path / "d.db") as ds:
        record(ds, n=4)
        cache = PolicyCache(ds, [1.0, 1.0, 1.0])
        assert cache.get().n_points == 4
        cache.get()
        assert cache.n_builds == 1
        record(ds, n=3)
        assert cache.get().n_points == 7 and cache.n_builds == 2


WRITER = textwrap.dedent(
    """
    import sys
    from aopi_hw.store.dataset import Dataset
    ds = Dataset(sys.argv[1])
    rec = ds.begin_run("execution", "policy", (1.0, 1.0, 0.0), (0.0, 0.0, 0.0), "rmp200")
    print("run", rec.run_id, flush=True)
    i = 0
    while True:
        idx = rec.append(i / 30.0, [i, 0.0, 0.0], [0.1, 0.0], [0.0, 0.0, 0.0], extra={"i": i})
        print(idx, flush=True)
        i += 1
    """
)


def test_crash_safety_sigkill_mid_run(tmp_path):
    db = tmp_path / "crash.db"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(db)], stdout=subprocess.PIPE, env=env, text=True)
    try:
        header = proc.stdout.readline().split()
        assert header[0] == "run", header
        run_id = int(header[1])
        committed = []
        while len(committed) < 40:
            line = proc.stdout.readline()
            assert line, "writer died early"
            committed.append(int(line))
        proc.send_signal(signal.SIGKILL)
        rest, _ = proc.communicate(timeout=10)
        committed += [int(x) for x in rest.split()]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    con.close()
    with Dataset(db, mode="r") as ds:  # reading changes nothing: still 'recording'
        assert ds.integrity_check() == "ok"
        info = ds.run(run_id)
        assert info.status == "recording" and info.writer["pid"] == proc.pid
        idx = set(ds.points(run_id).idx.tolist())
        assert set(committed) <= idx
        assert idx == set(range(len(idx)))  # no holes: ticks commit in order
    with Dataset(db) as ds:  # the first write closes the dead process's run
        ds.begin_run("execution", "policy", (0, 0, 0), (0, 0, 0), "rmp200").finish("aborted")
        info = ds.run(run_id)
        assert info.status == "interrupted" and info.n_points == len(idx) and not info.in_training
        (change,) = ds.run_changes(run_id)
        assert (change.action, change.old_value, change.new_value) == ("interrupted", "recording", "interrupted")
        assert str(proc.pid) in change.reason
        assert ds.mark_interrupted() == []
