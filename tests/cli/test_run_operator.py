"""`aopi run` as an operator meets it: arming on a robot, the stop key, one set of motion
limits down to the wire, and status lines that fit an 80-column terminal (driven in tmux)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

import can
import pytest

from aopi_hw.cli import main
from aopi_hw.store.dataset import Dataset
from rmp_can import codec, ids
from rmp_can.units import RMP200

AOPI = [sys.executable, "-m", "aopi_hw.cli"]


@pytest.fixture(scope="module")
def demo_db(tmp_path_factory):
    path = tmp_path_factory.mktemp("op") / "demos.db"
    assert main(["teach", "--sim", "--synthetic", "--demos", "3", "--seed", "4",
                 "--dataset", str(path)]) == 0
    return path


def test_a_robot_run_without_a_terminal_needs_arm_now(demo_db, tmp_path):
    db = tmp_path / "d.db"
    shutil.copy(demo_db, db)
    before = db.read_bytes()
    p = subprocess.run([*AOPI, "run", "--goal", "1,0,0", "--dataset", str(db), "-i", "rmp_usb",
                        "-c", str(tmp_path / "no-such-port")], stdin=subprocess.DEVNULL,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode != 0
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and "--arm now" in err[0] and "not a terminal" in err[0]
    assert db.read_bytes() == before


def test_a_speed_limit_beyond_the_model_is_refused(demo_db, capsys):
    assert main(["run", "--sim", "--goal", "1,0,0", "--dataset", str(demo_db),
                 "--max-linear", "5"]) != 0
    assert "beyond what the RMP200 can be commanded" in capsys.readouterr().err


def test_limits_hold_on_the_wire_and_the_record_is_the_wire(demo_db, tmp_path, capsys):
    log = tmp_path / "run.log"
    assert main(["run", "--sim", "--goal", "3.0,-2.0,-1.0", "--dataset", str(demo_db), "--json",
                 "--max-linear", "0.3", "--max-yaw-rate", "0.4", "--can-log", str(log)]) == 0
    import json
    out = json.loads(capsys.readouterr().out)
    wire = []
    with can.LogReader(str(log)) as reader:
        for msg in reader:
            if msg.arbitration_id == ids.COMMAND:
                cmd = codec.decode(ids.COMMAND, msg.data, RMP200)
                wire.append((cmd.velocity_counts / RMP200.velocity_cmd_counts_per_mps,
                             cmd.turn_counts / RMP200.turn_cmd_counts_per_radps))
    assert wire and max(abs(v) for v, _ in wire) <= 0.3 + 1e-9
    assert max(abs(w) for _, w in wire) <= 0.4 + 1e-9
    assert max(abs(v) for v, _ in wire) > 0.25           # it did drive near the limit
    with Dataset.open(demo_db, create=False) as ds:
        pts = ds.points(out["run_id"])
    recorded = [tuple(c) for c in pts.commanded]
    # every recorded command is one that went on the wire (counts, not the source's wish)
    assert set(recorded) <= set(wire)


def _tmux(*args: str) -> str:
    return subprocess.run(["tmux", *args], capture_output=True, text=True, check=True).stdout


needs_tmux = pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed")


@pytest.fixture
def tmux_session(tmp_path):
    name = f"aopi-test-{os.getpid()}-{time.monotonic_ns()}"
    sock = str(tmp_path / "tmux.sock")

    def start(cmd: list[str]) -> None:
        env = "PYTHONUNBUFFERED=1 COLUMNS=80 LINES=24"
        shell = env + " " + " ".join(cmd) + "; echo EXIT=$?; sleep 30"
        subprocess.run(["tmux", "-S", sock, "new-session", "-d", "-s", name, "-x", "80",
                        "-y", "24", shell], check=True)

    def capture() -> list[str]:
        return _tmux("-S", sock, "capture-pane", "-p", "-J", "-t", name).splitlines()

    def keys(*k: str) -> None:
        subprocess.run(["tmux", "-S", sock, "send-keys", "-t", name, *k], check=True)

    yield start, capture, keys
    subprocess.run(["tmux", "-S", sock, "kill-server"], capture_output=True)


def _wait_for(capture, pred, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    lines: list[str] = []
    while time.monotonic() < deadline:
        lines = capture()
        if pred(lines):
            return lines
        time.sleep(0.2)
    raise AssertionError("timed out; the pane showed:\n" + "\n".join(lines))


@needs_tmux
@pytest.mark.realtime
def test_run_status_line_fits_80_columns(demo_db, tmux_session):
    start, capture, _ = tmux_session
    start([*AOPI, "run", "--sim", "--realtime", "--goal", "3.0,-2.0,-1.0", "--dataset",
           str(demo_db)])
    lines = _wait_for(capture, lambda ls: any("d=" in ln and "|" in ln for ln in ls))
    status = [ln for ln in lines if "d=" in ln and "|" in ln]
    # -J joins wrapped lines: a line longer than the pane would show up here as > 80
    assert all(len(ln) <= 80 for ln in lines), lines
    assert len(status) == 1 and "(" in status[0] and "v" in status[0] and "ok" in status[0]


@needs_tmux
@pytest.mark.realtime
def test_teach_status_line_fits_80_columns_and_says_not_armed(tmp_path, tmux_session):
    start, capture, keys = tmux_session
    start([*AOPI, "teach", "--sim", "--realtime", "--keyboard", "--goal", "1,0,0",
           "--dataset", str(tmp_path / "t.db")])
    lines = _wait_for(capture, lambda ls: any("not armed" in ln for ln in ls))
    assert all(len(ln) <= 80 for ln in lines), lines
    keys("q")
    lines = _wait_for(capture, lambda ls: any("EXIT=" in ln for ln in ls))
    assert all(len(ln) <= 80 for ln in lines), lines
    demo = [ln for ln in lines if ln.startswith("demo 1/1")]
    assert demo and "0 points stored" in demo[0]           # never recorded: nothing stored


@needs_tmux
@pytest.mark.realtime
def test_robot_run_arms_on_enter_and_stops_on_space(demo_db, tmp_path, tmux_session):
    """Over a pty to a virtual-rmp process, as on the robot: zeros until Enter, then the
    policy drives; space stops (exit 130)."""
    start, capture, keys = tmux_session
    link = tmp_path / "rmp"
    emu = subprocess.Popen([sys.executable, "-m", "virtual_rmp.cli", "--pty-link", str(link)],
                           stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        while not link.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        db = tmp_path / "d.db"
        shutil.copy(demo_db, db)
        # this test is about arming, not staleness: a wide window keeps a loaded machine's
        # scheduling out of it (staleness has its own tests, at the far side of the wire)
        start([*AOPI, "run", "--goal", "3.0,-2.0,-1.0", "--dataset", str(db), "-i", "rmp_usb",
               "-c", str(link), "--stale-after", "0.5"])
        lines = _wait_for(capture, lambda ls: any("NOT ARMED" in ln for ln in ls))
        assert all(len(ln) <= 80 for ln in lines)
        time.sleep(1.0)
        with Dataset.open(db, create=False) as ds:
            n_runs = len(ds.runs())
        keys("Enter")
        _wait_for(capture, lambda ls: any("ARMED |" in ln for ln in ls))
        time.sleep(1.5)
        keys("Space")
        lines = _wait_for(capture, lambda ls: any("EXIT=" in ln for ln in ls))
        assert any("EXIT=130" in ln for ln in lines), lines
        with Dataset.open(db, create=False) as ds:
            runs = ds.runs()
            assert len(runs) == n_runs + 1                  # nothing stored while not armed
            pts = ds.points(runs[-1].id)
        assert len(pts.t_s) > 10 and max(abs(v) for v, _ in pts.commanded) > 0.05
        assert tuple(pts.commanded[-1]) == (0.0, 0.0)       # the stop key's tick
    finally:
        emu.terminate()
        emu.wait(10)
