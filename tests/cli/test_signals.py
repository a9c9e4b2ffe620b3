"""SIGTERM during a real-time run: a zero command, then a clean exit; the raw CAN log
(python-can's Logger via --can-log) shows the last command sent was zero."""

import os
import signal
import subprocess
import sys
import time

import can

from aopi_hw.cli import main


def test_sigterm_sends_zero_then_exits(tmp_path):
    db = tmp_path / "d.db"
    assert main(["teach", "--sim", "--synthetic", "--demos", "2", "--seed", "5", "--dataset", str(db)]) == 0
    log = tmp_path / "run.log"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "aopi_hw.cli", "run", "--sim", "--realtime",
                             "--goal", "3.0,-2.0,-1.0", "--dataset", str(db), "--can-log", str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # wait until commands are flowing
        if log.exists() and log.stat().st_size > 20000:
            break
        time.sleep(0.1)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "stop_requested:SIGTERM" in out
    cmds = [m for m in can.LogReader(str(log)) if m.arbitration_id == 0x413]
    assert len(cmds) > 10
    assert any(bytes(m.data[:4]) != bytes(4) for m in cmds)  # it was moving
    assert bytes(cmds[-1].data[:4]) == bytes(4)             # and the last command is zero
