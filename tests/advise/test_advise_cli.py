"""``aopi advise`` (scripted), ``aopi advice list|undo``: same code path as the app, clean errors."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest

from aopi_hw.advise.app import AdviseApp
from aopi_hw.cli import main
from aopi_hw.store.dataset import Dataset

RAMP = np.linspace(1.1, 2.0, 10)


def scripted(capsys, *argv):
    rc = main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_scripted_advice_json(dataset_path, run_ids, h, capsys):
    rc, out, _ = scripted(capsys, "advise", "--dataset", str(dataset_path), "--run", str(run_ids["exec"]),
                          "--op", "7", "--param", "ac", "--segment", "10:20", "--json", "--advisor", "bot")
    assert rc == 0
    res = json.loads(out)
    assert res["committed"] and res["op"] == 7 and res["segment"] == "10:20" and res["n_points"] == 10
    np.testing.assert_allclose([p["action"][0] for p in res["points"]], h.exec_actions()[10:20, 0] * RAMP)
    with Dataset.open(dataset_path, create=False) as ds:
        rec = ds.advice(res["advice_id"])
        assert (rec.op_number, rec.parameter, rec.advisor) == (7, "ac", "bot")
        np.testing.assert_allclose(ds.advice_points(rec.id)["actions"][:, 0], h.exec_actions()[10:20, 0] * RAMP)


def test_scripted_text_and_dry_run(dataset_path, h, capsys):
    before = h.file_hash(dataset_path)
    rc, out, _ = scripted(capsys, "advise", "--dataset", str(dataset_path), "--op", "8",
                          "--segment", "0:5", "--dry-run")
    assert rc == 0 and "dry run" in out and "policy there" in out
    assert h.file_hash(dataset_path) == before
    rc, out, _ = scripted(capsys, "advise", "--dataset", str(dataset_path), "--op", "reset_goal",
                          "--param=1,-1,0", "--segment", "0:40")
    assert rc == 0 and out.startswith("advice 1:") and "observations recomputed" in out


@pytest.mark.parametrize("extra, words", [
    (["--op", "7", "--param", "ac", "--segment", "20:10"], "reversed"),
    (["--op", "7", "--param", "ac", "--segment", "10:10"], "empty"),
    (["--op", "7", "--param", "ac", "--segment", "30:41"], "out of range"),
    (["--op", "7", "--param", "ac", "--segment", "ten:20"], "whole numbers"),
    (["--op", "7", "--param", "fast", "--segment", "0:10"], "ac/de"),
    (["--op", "7", "--segment", "0:10"], "ac/de"),
    (["--op", "9", "--segment", "0:10"], "unknown advice-operator"),
    (["--op", "1", "--param", "cw", "--segment", "0:10"], "takes no parameter"),
    (["--op", "0", "--param", "1,2", "--segment", "0:10"], "goal"),
    (["--op", "7", "--param", "ac"], "needs --segment"),
    (["--segment", "0:10"], "need --op"),
    (["--run", "99", "--op", "8", "--segment", "0:10"], "no run with id 99"),
])
def test_scripted_bad_input_exits_nonzero_and_changes_nothing(dataset_path, h, capsys, extra, words):
    before = h.file_hash(dataset_path)
    rc, out, err = scripted(capsys, "advise", "--dataset", str(dataset_path), *extra)
    assert rc != 0 and words in err and out == ""
    assert h.file_hash(dataset_path) == before


def test_missing_dataset_is_an_error(tmp_path, capsys):
    rc, _, err = scripted(capsys, "advise", "--dataset", str(tmp_path / "nope.db"), "--op", "8", "--segment", "0:1")
    assert rc == 1 and "does not exist" in err
    assert not (tmp_path / "nope.db").exists()


def test_scripted_equals_interactive(tmp_path, h, capsys):
    a, b = tmp_path / "a.db", tmp_path / "b.db"
    h.build(a)
    h.build(b)
    choices = [("7", "ac", "10:20"), ("4", "more", "25:35"), ("0", "1.0,-0.5,0.3", "0:8"), ("3", None, "5:30")]

    async def interactive():
        app = AdviseApp(a, advisor="tester", sigma_inv=h.SIGMA_INV)
        async with app.run_test(size=(120, 36)) as pilot:
            for op, param, seg in choices:
                await pilot.press("s")
                await pilot.pause()
                app.screen.query_one("#prompt").value = seg
                await pilot.press("enter", op)
                await pilot.pause()
                if op == "0":
                    await pilot.press("p")
                    await pilot.pause()
                    app.screen.query_one("#prompt").value = param
                    await pilot.press("enter")
                elif param is not None:
                    while app.param != param:
                        await pilot.press("p")
                await pilot.press("c")
                await pilot.pause()
                assert "committed" in app.message, app.message
    asyncio.run(interactive())
    for op, param, seg in choices:
        argv = ["advise", "--dataset", str(b), "--op", op, "--segment", seg]
        if param is not None:
            argv.append(f"--param={param}")
        assert scripted(capsys, *argv)[0] == 0
    with Dataset.open(a, create=False) as da, Dataset.open(b, create=False) as db:
        ra, rb = da.advice_list(), db.advice_list()
        assert len(ra) == len(rb) == len(choices)
        for x, y in zip(ra, rb, strict=True):
            assert (x.op_number, x.parameter, x.seg_start, x.seg_end) == (y.op_number, y.parameter, y.seg_start, y.seg_end)
            px, py = da.advice_points(x.id), db.advice_points(y.id)
            for key in ("source_idx", "observations", "actions", "poses"):
                np.testing.assert_array_equal(px[key], py[key])
        for m, n in zip(da.training_set(), db.training_set(), strict=True):
            np.testing.assert_array_equal(m, n)


def test_advice_list_and_undo(dataset_path, h, capsys, monkeypatch):
    for seg in ("0:10", "10:30"):
        assert scripted(capsys, "advise", "--dataset", str(dataset_path), "--op", "7", "--param", "de",
                        "--segment", seg)[0] == 0
    rc, out, _ = scripted(capsys, "advice", "list", "--dataset", str(dataset_path), "--json")
    recs = json.loads(out)
    assert rc == 0 and [r["segment"] for r in recs] == ["0:10", "10:30"] and recs[0]["param"] == "de"
    rc, out, _ = scripted(capsys, "advice", "undo", str(recs[0]["id"]), "--dataset", str(dataset_path))
    assert rc == 0 and "undone" in out and "10 points" in out
    with Dataset.open(dataset_path, create=False) as ds:
        assert ds.advice(recs[0]["id"]).retracted and len(ds.training_set()[0]) == 60 + 20
    monkeypatch.setenv("AOPI_DATASET", str(dataset_path))
    rc, out, _ = scripted(capsys, "advice", "list", "--active")
    assert rc == 0 and out.count("\n") == 1 and "10:30" in out
    rc, out, _ = scripted(capsys, "advice", "list")
    assert "undone" in out and "in D" in out
    before = h.file_hash(dataset_path)
    rc, _, err = scripted(capsys, "advice", "undo", str(recs[0]["id"]))
    assert rc == 1 and "already retracted" in err
    rc, _, err = scripted(capsys, "advice", "undo", "77")
    assert rc == 1 and "no advice with id 77" in err
    assert h.file_hash(dataset_path) == before
    monkeypatch.delenv("AOPI_DATASET")
    rc, _, err = scripted(capsys, "advice", "list")
    assert rc == 1 and "AOPI_DATASET" in err


@pytest.mark.parametrize("limit, want", [(None, 0.5), ("0.6", 0.3)])
def test_advise_clips_to_the_sessions_limits(dataset_path, run_ids, capsys, limit, want):
    """`aopi advise --max-yaw-rate` is the session's MotionLimits: operator 2 turns at half
    of it (default 1.0 rad/s, the safety layer's; before, advice had its own 1.5)."""
    argv = ["advise", "--dataset", str(dataset_path), "--run", str(run_ids["exec"]), "--op", "2",
            "--param", "ccw", "--segment", "0:5", "--dry-run", "--json"]
    rc, out, _ = scripted(capsys, *argv, *(["--max-yaw-rate", limit] if limit else []))
    assert rc == 0
    np.testing.assert_allclose([p["action"][1] for p in json.loads(out)["points"]], want)
