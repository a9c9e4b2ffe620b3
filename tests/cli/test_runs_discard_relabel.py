"""``aopi runs``, ``aopi discard``, ``aopi relabel`` through ``main(argv)``."""

from __future__ import annotations

import json

import pytest

from aopi_hw.cli import main as aopi
from aopi_hw.cli.runs import RUN_FIELDS
from aopi_hw.store.dataset import Dataset
from aopi_hw.store.ending import EndReason, RunEnd


def call(argv, capsys):
    try:
        rc = aopi(argv)
    except SystemExit as exc:
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture
def db(tmp_path):
    """Runs of every status, with the longest texts the table shows."""
    path = tmp_path / "d.db"
    with Dataset.open(path) as ds:
        for status, end, kept in (("complete", RunEnd(EndReason.GOAL_REACHED), False),
                                  ("safety_stop", RunEnd(EndReason.SAFETY_STOP, "estop"), True),
                                  ("aborted", RunEnd(EndReason.TRANSPORT_ERROR, "EIO"), False),
                                  ("complete", RunEnd(EndReason.STOP_REQUESTED, "SIGINT"), False)):
            rec = ds.begin_run("demonstration", "human", (-0.33, -4.0, -3.1), (0, 0, 0), "rmp200")
            rec.append_many([(i / 30, (1, 0, 0), (0.1, 0), (0, 0, 0)) for i in range(12345)])
            rec.finish(status, end=end, position_error_m=12.3456, heading_error_rad=3.14159,
                       success=False, end_pose_success=False)
            if kept:
                ds.relabel(rec.run_id, who="ana", kept=True)
        rec = ds.begin_run("execution", "policy", (-49.5, -49.5, -6.2), (0, 0, 0), "rmp200")
        rec.finish("complete", end=RunEnd(EndReason.TIMEOUT), position_error_m=0.5,
                   heading_error_rad=0.1, success=False, end_pose_success=True)
    return path


def test_the_runs_table_fits_80_columns(db, capsys):
    rc, out, err = call(["runs", "--dataset", str(db)], capsys)
    assert rc == 0, err
    lines = out.splitlines()
    assert all(len(ln) <= 80 for ln in lines), max(lines, key=len)
    assert lines[0].split()[:4] == ["id", "kind", "teach", "goal"]
    body = {int(ln.split()[0]): ln for ln in lines[1:] if ln.split()[0].isdigit()}
    assert "safety_stop*" in body[2] and "safety_stop" in body[2]  # kept: in D
    assert "transport_error" in body[3] and "aborted " in body[3]
    assert "-0.3,-4.0,-3.1" in body[1] and "12345" in body[1] and "12.3" in body[1]
    assert "-50,-50,-6" in body[5]  # wide goals shown to the metre rather than cut
    rc, out, _ = call(["runs", "--dataset", str(db), "--kind", "execution"], capsys)
    assert [ln.split()[0] for ln in out.splitlines()[1:-1]] == ["5"]


def test_runs_json_has_stable_field_names(db, capsys):
    rc, out, _ = call(["runs", "--dataset", str(db), "--json"], capsys)
    runs = json.loads(out)
    assert rc == 0 and [tuple(r) for r in runs] == [RUN_FIELDS] * 5
    r = runs[1]
    assert (r["status"], r["end_reason"], r["end_detail"], r["kept"], r["in_training"]) == (
        "safety_stop", "safety_stop", "estop", True, True)
    assert r["changes"][0]["action"] == "keep" and r["changes"][0]["who"] == "ana"
    assert runs[4]["success"] is False and runs[4]["end_pose_success"] is True


def test_discard_and_undo(db, capsys):
    rc, out, err = call(["discard", "1", "--dataset", str(db), "--reason", "bad start",
                         "--by", "bo", "--json"], capsys)
    assert rc == 0, err
    ch = json.loads(out)
    assert (ch["action"], ch["old"], ch["new"], ch["who"], ch["reason"], ch["in_training"]) == (
        "discard", "complete", "discarded", "bo", "bad start", False)
    rc, out, _ = call(["runs", "--dataset", str(db), "--status", "discarded"], capsys)
    assert out.splitlines()[1].split()[0] == "1"
    rc, _, err = call(["discard", "1", "--dataset", str(db)], capsys)
    assert rc == 1 and "already discarded by bo" in err
    rc, out, _ = call(["discard", "1", "--dataset", str(db), "--undo"], capsys)
    assert rc == 0 and "restored as complete" in out
    rc, _, err = call(["discard", "99", "--dataset", str(db)], capsys)
    assert rc == 1 and "no run with id 99" in err


def test_relabel(db, capsys):
    rc, out, err = call(["relabel", "5", "--dataset", str(db), "--kind", "demonstration",
                         "--teacher", "human", "--reason", "it was me"], capsys)
    assert rc == 0 and "kind execution -> demonstration" in out and "is in D" in out, err
    rc, _, err = call(["relabel", "5", "--dataset", str(db)], capsys)
    assert rc == 1 and "nothing to relabel" in err
    rc, _, err = call(["relabel", "3", "--dataset", str(db), "--keep", "--no-keep"], capsys)
    assert rc == 2 and "not allowed with" in err
    rc, out, _ = call(["relabel", "3", "--dataset", str(db), "--keep", "--json"], capsys)
    assert json.loads(out)["in_training"] is True
    with Dataset.open(db, mode="r") as ds:
        assert [c.action for c in ds.run_changes(5)] == ["relabel", "relabel"]
        assert ds.run(3).kept
