"""SIGTERM, SIGHUP (the terminal or ssh session lost) and SIGQUIT during a real-time run: a
zero command, then a clean exit; the raw CAN log (python-can's Logger via --can-log) shows
the last command sent was zero, and the run is stored as ended by the stop."""

import os
import signal
import subprocess
import sys
import time

import can
import pytest

from aopi_hw.cli import main
from aopi_hw.store.dataset import Dataset
from aopi_hw.store.ending import RunStatus

#: Liveness guard (wall clock): this long without progress is a hang, not a slow machine.
HANG_S = 600.0


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT],
                         ids=lambda s: s.name)
def test_a_signal_sends_zero_then_exits(tmp_path, sig):
    db = tmp_path / "d.db"
    assert main(["teach", "--sim", "--synthetic", "--demos", "2", "--seed", "5", "--dataset", str(db)]) == 0
    log = tmp_path / "run.log"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "aopi_hw.cli", "run", "--sim", "--realtime",
                             "--goal", "3.0,-2.0,-1.0", "--dataset", str(db), "--can-log", str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    hang = time.monotonic() + HANG_S
    while not (log.exists() and log.stat().st_size > 20000):  # until commands are flowing
        assert proc.poll() is None, proc.communicate()[1]
        assert time.monotonic() < hang, "no commands flowed: hung"
        time.sleep(0.1)
    time.sleep(0.5)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=HANG_S)
    assert proc.returncode == 130, err
    assert f"stop_requested:{sig.name}" in out
    assert "Traceback" not in err, err
    with Dataset.open(db, create=False) as ds:
        run = ds.runs(kind="execution")[-1]
        assert run.status == RunStatus.ABORTED and run.end_reason == "stop_requested"
    cmds = [m for m in can.LogReader(str(log)) if m.arbitration_id == 0x413]
    assert len(cmds) > 10
    assert any(bytes(m.data[:4]) != bytes(4) for m in cmds)  # it was moving
    assert bytes(cmds[-1].data[:4]) == bytes(4)             # and the last command is zero
