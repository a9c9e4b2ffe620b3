"""Issue 15 through the real entry points (``main(argv)`` in-process, the console scripts
in a subprocess): exit codes, one-line messages, and no file created or changed (every
test compares the whole directory tree byte for byte)."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import pytest

from aopi_hw.cli import main as aopi
from aopi_hw.store.dataset import Dataset
from rmp_can.cli import main as rmp_can
from virtual_rmp.cli import main as virtual_rmp

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def tree(d: Path) -> dict[str, str]:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(d.rglob("*")) if p.is_file() or p.is_symlink() and p.exists()}


def call(fn, argv, capsys):
    """(exit code, stdout, stderr) of an in-process CLI call."""
    try:
        rc = fn(argv)
    except SystemExit as exc:
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


def one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, f"want one line, got {err!r}"
    assert "Traceback" not in err and "error" in lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """Two synthetic demonstrations and one execution."""
    path = tmp_path_factory.mktemp("demos") / "d.db"
    assert aopi(["teach", "--sim", "--synthetic", "--demos", "2", "--seed", "1", "--dataset",
                 str(path)]) == 0
    assert aopi(["run", "--sim", "--goal", "1.5,-1,0", "--dataset", str(path)]) == 0
    return path


@pytest.fixture
def work(tmp_path, demos):
    """A temp dir holding a copy of the demos dataset (as ``d.db``)."""
    (tmp_path / "d.db").write_bytes(demos.read_bytes())
    return tmp_path


def damage(path: Path, page: int = 3) -> None:
    data = bytearray(path.read_bytes())
    data[int.from_bytes(data[16:18], "big") * (page - 1)] = 0xFF
    path.write_bytes(bytes(data))


# ----------------------------------------------------------------------------- damaged files
def test_a_damaged_dataset_is_refused_by_every_command(work, capsys):
    db = work / "d.db"
    damage(db)
    before = tree(work)
    for argv in (["teach", "--sim", "--synthetic", "--goal", "1,0,0"],
                 ["run", "--sim", "--goal", "1,0,0"], ["advice", "list"], ["runs"],
                 ["evaluate", "--sim", "--random", "1"], ["discard", "1"],
                 ["advise", "--op", "8", "--segment", "0:5"], ["relabel", "1", "--keep"]):
        rc, out, err = call(aopi, argv + ["--dataset", str(db)], capsys)
        line = one_error_line(err)
        assert rc == 1 and "damaged" in line and "aopi salvage" in line, (argv, err)
        assert "no advice" not in out
    assert tree(work) == before


def test_salvage_command(work, capsys):
    db = work / "d.db"
    damage(db, 4)
    before = tree(work)
    rc, out, err = call(aopi, ["salvage", str(db), "--out", str(work / "s.db"), "--json"], capsys)
    assert rc == 0, err
    rep = json.loads(out)
    assert rep["copied"]["runs"] >= 1 and tree(work)["d.db"] == before["d.db"]
    rc, out, err = call(aopi, ["runs", "--dataset", str(work / "s.db")], capsys)
    assert rc == 0 and "demo" in out
    rc, _, err = call(aopi, ["salvage", str(db), "--out", str(work / "s.db")], capsys)
    assert rc == 1 and "exists" in one_error_line(err)


# ----------------------------------------------------------------------------- read-only
@pytest.mark.parametrize("argv", [
    ["advice", "list"], ["runs"], ["runs", "--json"], ["evaluate", "--sim", "--random", "1"],
    ["run", "--sim", "--goal", "1,0,0", "--no-store"],
    ["advise", "--op", "8", "--segment", "0:5", "--dry-run"],
])
def test_read_commands_change_nothing(argv, work, capsys):
    before = tree(work)
    rc, _, err = call(aopi, argv + ["--dataset", str(work / "d.db")], capsys)
    assert rc == 0, err
    assert tree(work) == before


@pytest.mark.parametrize("argv", [
    ["advice", "list"], ["runs"], ["evaluate", "--sim", "--random", "1"], ["discard", "1"],
    ["run", "--sim", "--goal", "1,0,0"], ["advise", "--op", "8", "--segment", "0:5"],
    ["practice", "--sim", "--runs", "1"], ["advice", "undo", "1"], ["relabel", "1", "--keep"],
])
def test_an_empty_file_stays_empty_and_a_missing_one_missing(argv, tmp_path, capsys):
    empty = tmp_path / "empty.db"
    empty.write_bytes(b"")
    for path, words in ((empty, "empty file"), (tmp_path / "none.db", "does not exist")):
        rc, _, err = call(aopi, argv + ["--dataset", str(path)], capsys)
        line = one_error_line(err)
        assert rc == 1 and words in line, (argv, err)
        assert "create=True" not in line
    assert empty.read_bytes() == b"" and sorted(p.name for p in tmp_path.iterdir()) == ["empty.db"]


def test_teach_creates_nothing_until_robot_and_pad_are_open(tmp_path, capsys):
    db = tmp_path / "new.db"
    for argv, words in (
            (["--synthetic", "-i", "rmp_usb", "-c", "/dev/nonexistent", "--arm", "now"], "nonexistent"),
            (["--synthetic", "-i", "rmp_usb", "-c", "/dev/nonexistent"], "arms it"),  # no tty
            (["--sim", "--realtime", "--joystick", "/dev/null"], "not a joystick"),
            (["--sim", "--realtime", "--keyboard"], "needs a terminal"),  # stdin: not a tty
            (["--sim", "--realtime", "--joystick", str(tmp_path / "js7")], "no input device"),
            (["--sim", "--synthetic", "--can-log", str(tmp_path / "nodir" / "x.blf")], "nodir"),
    ):
        rc, _, err = call(aopi, ["teach", *argv, "--goal", "1,0,0", "--dataset", str(db)], capsys)
        line = one_error_line(err)
        assert rc == 1 and words in line, (argv, err)
    assert list(tmp_path.iterdir()) == []
    rc, _, err = call(aopi, ["teach", "--sim", "--synthetic", "--goal", "1,0,0", "--dataset",
                             str(tmp_path / "nodir" / "d.db")], capsys)
    assert rc == 1 and "not a directory" in one_error_line(err)


# ----------------------------------------------------------------------------- interrupted
KILLED_TEACHER = textwrap.dedent("""
    import sys
    from aopi_hw.store.dataset import Dataset
    with Dataset.open(sys.argv[1]) as ds:
        rec = ds.begin_run("demonstration", "human", (1, 0, 0), (0, 0, 0), "rmp200")
        for i in range(40):
            rec.append(i / 30, [1 - i / 40, 0, 0], [0.2, 0], [i / 40, 0, 0])
        print(rec.run_id, flush=True)
        sys.stdin.read()
""")


def test_a_crashed_recording_is_interrupted_listed_and_can_be_kept(work, capsys):
    db = work / "d.db"
    p = subprocess.Popen([sys.executable, "-c", KILLED_TEACHER, str(db)], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
    run_id = int(p.stdout.readline())
    p.send_signal(signal.SIGKILL)
    p.wait(10)
    with Dataset.open(db, mode="r") as ds:
        n_d = len(ds.training_set()[0])
    rc, out, err = call(aopi, ["runs", "--dataset", str(db)], capsys)  # read-only: says so
    assert rc == 0 and "recording" in out and "closes it as interrupted" in err
    rc, out, err = call(aopi, ["advice", "undo", "99", "--dataset", str(db)], capsys)  # a write
    assert rc == 1
    rc, out, _ = call(aopi, ["runs", "--dataset", str(db), "--json"], capsys)
    run = next(r for r in json.loads(out) if r["id"] == run_id)
    assert run["status"] == "interrupted" and run["n_points"] == 40 and not run["in_training"]
    assert run["changes"][0]["action"] == "interrupted"
    rc, out, err = call(aopi, ["relabel", str(run_id), "--keep", "--reason", "fine up to the crash",
                               "--by", "ana", "--dataset", str(db)], capsys)
    assert rc == 0 and "is in D" in out, err
    with Dataset.open(db, mode="r") as ds:
        assert len(ds.training_set()[0]) == n_d + 40
        assert [(c.action, c.who, c.reason) for c in ds.run_changes(run_id)][-1] == (
            "keep", "ana", "fine up to the crash")


# ----------------------------------------------------------------------------- advice
def test_the_same_scripted_advice_twice_is_refused(work, capsys):
    db = work / "d.db"
    argv = ["advise", "--dataset", str(db), "--op", "7", "--param", "ac", "--segment", "10:40"]
    rc, out, err = call(aopi, argv, capsys)
    assert rc == 0 and out.startswith("advice 1"), err
    before = tree(work)
    rc, out, err = call(aopi, argv + ["--advisor", "bo"], capsys)
    line = one_error_line(err)
    assert rc == 1 and "already in D: #1" in line and out == ""
    assert tree(work) == before
    rc, out, _ = call(aopi, ["advice", "list", "--dataset", str(db), "--json"], capsys)
    assert len(json.loads(out)) == 1


def test_leave_as_is_after_a_commit_tells_the_truth(work):
    from aopi_hw.advise.core import Advising, Selection
    with Dataset.open(work / "d.db") as ds:
        adv = Advising(ds, advisor="ana")
        ex = adv.load()
        assert adv.leave_as_is(ex).text.endswith("left as is (nothing added to D)")
        aid = adv.commit(ex, 8, None, Selection(0, 10))
        text = adv.leave_as_is(ex).text
        assert "nothing added" not in text and f"#{aid}" in text and "stay in D" in text
        adv.undo(aid)
        assert "nothing added to D" in adv.leave_as_is(ex).text


def test_advising_a_demonstration_warns(work, capsys):
    rc, out, err = call(aopi, ["advise", "--dataset", str(work / "d.db"), "--run", "1", "--op",
                               "8", "--segment", "0:10", "--dry-run"], capsys)
    assert rc == 0 and "warning: run 1 is a demonstration" in err and "meant for policy executions" in err


# ----------------------------------------------------------------------------- goals
def test_negative_goals_work_in_every_form(tmp_path, capsys):
    for form in (["--goal", "-1,0,0"], ["--goal=-1,0,0"], ["--goal", "-0.3,-0.5,-1"]):
        db = tmp_path / f"g{len(list(tmp_path.iterdir()))}.db"
        rc, out, err = call(aopi, ["teach", "--sim", "--synthetic", *form, "--dataset", str(db),
                                   "--json"], capsys)
        assert rc == 0, err
        assert json.loads(out)[0]["goal"][0] in (-1.0, -0.3)


@pytest.mark.parametrize("goal", ["1e308,1e308,0", "51,0,0", "0,-50.5,0", "0,0,7", "-1e9,0,0"])
def test_goals_outside_the_workspace_are_refused(goal, work, capsys):
    before = tree(work)
    for cmd in (["run", "--sim"], ["teach", "--sim", "--synthetic"]):
        rc, _, err = call(aopi, [*cmd, "--goal", goal, "--dataset", str(work / "d.db")], capsys)
        line = one_error_line(err)
        assert rc == 2 and "outside the workspace" in line and "50 m" in line
    goals = work / "goals.csv"
    goals.write_text(f"x,y,theta\n1,0,0\n{goal}\n")
    before = tree(work)
    rc, _, err = call(aopi, ["evaluate", "--sim", "--goals", str(goals), "--dataset",
                             str(work / "d.db")], capsys)
    assert rc == 1 and "goal 2" in one_error_line(err)
    rc, _, err = call(aopi, ["advise", "--op", "0", "--param", goal, "--segment", "0:5",
                             "--dataset", str(work / "d.db")], capsys)
    assert rc == 1 and "outside the workspace" in one_error_line(err)
    assert tree(work) == before


# ----------------------------------------------------------------------------- decode
RMP_FRAMES = [(0x400 + k, bytes(range(k, k + 8))) for k in range(4)] + [(0x413, bytes(8))]


@pytest.mark.parametrize("name", ["cap.log", "cap.asc", "cap.blf", "cap.csv", "cap.trc",
                                  "cap.asc.gz", "cap.log.gz"])
def test_decode_reads_every_format_python_can_writes(name, tmp_path, capsys):
    path = tmp_path / name
    writer = can.Logger(str(path))
    for i, (cid, data) in enumerate(RMP_FRAMES):
        writer(can.Message(timestamp=100 + i / 100, arbitration_id=cid, data=data,
                           is_extended_id=False))
    writer.stop()
    rc, out, err = call(rmp_can, ["decode", str(path)], capsys)
    recs = [json.loads(ln) for ln in out.splitlines()]
    assert [r["id"] for r in recs] == [cid for cid, _ in RMP_FRAMES], err
    assert recs[-1]["name"] == "command" and recs[-1]["velocity_counts"] == 0
    # the same bytes under a name that says nothing: chosen by content
    if name.endswith((".blf", ".asc", ".trc", ".csv")):
        plain = tmp_path / "capture"
        plain.write_bytes(path.read_bytes())
        rc2, out2, _ = call(rmp_can, ["decode", str(plain)], capsys)
        assert (rc2, out2) == (rc, out)


@pytest.mark.parametrize("content", [bytes(range(256)) * 8, b"\x00\x01binary\xff\xfe" * 50,
                                     b"LOGG" + bytes(200)])
def test_decode_never_prints_a_binary_file(content, tmp_path, capsys):
    path = tmp_path / "x.bin"
    path.write_bytes(content)
    rc, out, err = call(rmp_can, ["decode", str(path)], capsys)
    assert rc == 2 and out == "" and "Traceback" not in err
    assert err.isprintable() or err.rstrip("\n").isprintable()


def test_decode_a_directory_and_a_missing_file(tmp_path, capsys):
    for arg, words in ((tmp_path, "directory"), (tmp_path / "none.log", "cannot open")):
        rc, out, err = call(rmp_can, ["decode", str(arg)], capsys)
        assert rc == 2 and words in one_error_line(err.replace("rmp-can decode:", "error:"))


# ----------------------------------------------------------------------------- one line each
@pytest.mark.parametrize("argv,words", [
    (["--pty-link", "/tmp"], "is a directory"),
    (["--pty-link", "/nonexistent/dir/x"], "does not exist"),
    (["--socketcand", "127.0.0.1:99999"], "out of range"),
    (["--socketcand", "0.0.0.0:0"], "loopback"),
    (["--log-level", "chatty"], "log-level"),
    (["--seed", "-1", "--pty-link", "x"], "seed"),
    (["--drop-fraction", "2", "--pty-link", "x"], "drop_fraction"),
    (["--interface", "no-such-interface"], "no-such-interface"),
])
def test_virtual_rmp_errors_are_one_line(argv, words, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, _, err = call(virtual_rmp, argv, capsys)
    line = one_error_line(err)
    assert rc != 0 and words in line
    assert list(tmp_path.iterdir()) == []


def test_send_for_inf_names_for(capsys):
    rc, _, err = call(rmp_can, ["send", "-i", "rmp_usb", "-c", "loop://", "--for", "inf"], capsys)
    line = one_error_line(err)
    assert rc == 2 and "--for" in line and "duration" not in line


def test_no_python_api_advice_in_cli_messages():
    """The messages a CLI prints come from these files: none tells a user to pass a Python
    keyword argument."""
    for root in ("aopi_hw", "rmp_can", "virtual_rmp"):
        for f in (REPO / root).rglob("*.py"):
            text = f.read_text()
            assert "create=True to" not in text and "(pass create" not in text, f


def test_an_unexpected_error_is_one_line_and_debug_shows_the_traceback(work, capsys, monkeypatch):
    import aopi_hw.cli.runs as runs

    def boom(*a, **k):
        raise KeyError("surprise")
    monkeypatch.setattr(runs, "table", boom)
    rc, _, err = call(aopi, ["runs", "--dataset", str(work / "d.db")], capsys)
    assert rc == 1 and "KeyError" in one_error_line(err) and "--debug" in err
    rc, _, err = call(aopi, ["--debug", "runs", "--dataset", str(work / "d.db")], capsys)
    assert rc == 1 and "Traceback" in err


def test_losing_the_emulator_during_a_run_prints_one_line(demos, tmp_path):
    """``aopi run`` over a pty to ``virtual-rmp``; the emulator is SIGKILLed mid-run: the
    run ends with one error line (after the loop's one-line notes), no traceback, exit 1,
    the execution stored as aborted."""
    db = tmp_path / "d.db"
    db.write_bytes(demos.read_bytes())
    link = tmp_path / "rmp"
    emu = subprocess.Popen([str(BIN / "virtual-rmp"), "--pty-link", str(link)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert emu.stdout.readline().startswith("ready")
        run = subprocess.Popen([str(BIN / "aopi"), "run", "-i", "rmp_usb", "-c", str(link),
                                "--arm", "now", "--goal", "3,-2,0", "--dataset", str(db)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        with Dataset.open(db, mode="r") as ds:  # wait until the execution is recording
            for _ in range(200):
                if ds.runs(status="recording"):
                    break
                time.sleep(0.05)
        emu.send_signal(signal.SIGKILL)
        out, err = run.communicate(timeout=30)
    finally:
        for p in (emu,):
            if p.poll() is None:
                p.kill()
            p.wait()
    assert run.returncode == 1, (out, err)
    assert "Traceback" not in err and "During handling" not in err
    errors = [ln for ln in err.splitlines() if "error" in ln.lower()]
    # the CLI's one line, after the loop's logged notes (the link failed; the final stop
    # could not be sent): one line each, no traceback
    assert errors[-1].startswith("aopi run: error: the link to the robot failed"), err
    assert len(errors) <= 3, err
    with Dataset.open(db, mode="r") as ds:
        last = ds.runs(kind="execution")[-1]
        assert last.id > 3 and last.status == "aborted" and last.end_reason == "transport_error"


def test_the_advising_terminal_pressing_c_twice_adds_one_record(tmp_path):
    """The Textual app (headless, Pilot): nothing written until c; c, c, then l: one
    record, the second c refused naming it, and l not claiming that nothing was added."""
    import asyncio

    import numpy as np

    from aopi_hw.advise.app import AdviseApp
    from aopi_hw.learning.observation import observe_batch

    path = tmp_path / "D.db"
    goal = (2.0, -1.0, -0.5)
    with Dataset.open(path) as ds:
        for kind, teacher in (("demonstration", "synthetic"), ("execution", "policy")):
            s = np.linspace(0.0, 1.0, 30)
            poses = np.column_stack([2.0 * s, -1.0 * s, -0.5 * s])
            z = observe_batch(poses, goal)
            rec = ds.begin_run(kind, teacher, goal, poses[0], "rmp200")
            rec.append_many([(k / 30, z[k], (0.4 - 0.3 * s[k], -0.1), poses[k]) for k in range(30)])
            rec.finish("complete")

    before = tree(tmp_path)

    async def go():
        app = AdviseApp(path, advisor="tester", sigma_inv=(1.0, 2.0, 2.0))
        async with app.run_test(size=(120, 36)) as pilot:
            await pilot.pause()
            await pilot.press("8")
            await pilot.pause()
            assert app.preview is not None
            assert tree(tmp_path) == before  # until the commit the app has written nothing
            await pilot.press("c")
            await pilot.pause()
            assert "committed" in app.message
            await pilot.press("c")
            await pilot.pause()
            assert "not committed" in app.message and "already in D: #1" in app.message
            await pilot.press("l")
            await pilot.pause()
            assert "nothing added" not in app.message and "#1" in app.message
    asyncio.run(go())
    with Dataset.open(path, mode="r") as ds:
        assert len(ds.advice_list()) == 1
