"""What a user's CI checks on SocketCAN: ``virtual-rmp -i socketcan -c vcan0`` as a separate
process, and the project's tools against it, each as its own process: ``rmp-can status``,
``rmp-can monitor``, ``rmp-can record`` (read back with python-can's ``can.LogReader``) and
``aopi run`` end to end."""

from __future__ import annotations

import json
import re
import threading
from itertools import pairwise

import can
import pytest

from aopi_hw.store.dataset import Dataset
from rmp_can import codec, ids
from rmp_can.messages import Command

pytestmark = pytest.mark.socketcan

STATUS_FROM_EMULATOR = set(ids.STATUS_CYCLE_ORDER)


def test_status_reads_the_emulator_over_vcan0(vcan0, robot, run_cli):
    r = run_cli("rmp-can", "status", "-i", "socketcan", "-c", vcan0, "--json", "--timeout", "60")
    assert r.returncode == 0, r.stderr
    state = json.loads(r.stdout)
    assert state["cycles"] >= 1 and state["t_s"] is not None
    assert state["build_id"] == 0x07F0
    assert state["mode"] == "balance" and state["motors_enabled"] is True
    assert 75.0 < state["base_battery_v"] < 79.0
    assert state["faults"] == [] and state["bad_frames"] == 0 and state["error_frames"] == 0
    assert state["unknown_frames"] == 0      # 0x688 (UI heartbeat) is known, not unknown


_LINE = re.compile(r"t=\s*(?P<t>[\d.]+) fr=\s*(?P<fr>\d+) v=(?P<v>[+-][\d.]+) .* "
                   r"balance/light motors=on faults=- \| .*cyc=(?P<cyc>\d+) drop=\d+ bad=0 "
                   r"unk=0 err=0 dup=0$")


def test_monitor_prints_one_line_per_cycle(vcan0, robot, run_cli):
    r = run_cli("rmp-can", "monitor", "-i", "socketcan", "-c", vcan0, "--count", "20",
                "--timeout", "60")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 20
    rows = [_LINE.match(line) for line in lines]
    assert all(rows), [line for line, m in zip(lines, rows, strict=True) if not m]
    frames = [int(m["fr"]) for m in rows]
    cycles = [int(m["cyc"]) for m in rows]
    times = [float(m["t"]) for m in rows]
    # every line is a newer cycle; a slow reader may print fewer than all of them, never one
    # twice, and the servo counter moves with the cycle count (one frame per cycle; a line's
    # fields are the newest of each frame, so the counter may be one into the next cycle)
    assert all(b > a for a, b in pairwise(cycles)), lines
    assert all(abs((b - a) - (cb - ca)) <= 1
               for (a, b), (ca, cb) in zip(pairwise(frames), pairwise(cycles), strict=True)), lines
    assert all(b >= a for a, b in pairwise(times)), lines


def _send_commands(channel: str, stop: threading.Event, sent: list[bytes]) -> None:
    """Commands with a distinct payload each, every 50 ms (turn counts -1000..999, then the
    velocity count goes up by one: unique for 28 hours)."""
    with can.Bus(interface="socketcan", channel=channel) as bus:
        k = 0
        while not stop.is_set():
            _, data = codec.encode_frame(Command(k // 2000, k % 2000 - 1000))
            bus.send(can.Message(arbitration_id=ids.COMMAND, data=data, is_extended_id=False))
            sent.append(bytes(data))
            k += 1
            stop.wait(0.05)


def test_record_writes_a_log_python_can_reads_back(vcan0, robot, run_cli, tmp_path):
    path = tmp_path / "session.log"       # candump format: rmp-can decode reads it too
    stop, sent = threading.Event(), []
    sender = threading.Thread(target=_send_commands, args=(vcan0, stop, sent))
    sender.start()
    try:
        r = run_cli("rmp-can", "record", "-i", "socketcan", "-c", vcan0, "-f", str(path),
                    "--duration", "3")
    finally:
        stop.set()
        sender.join()
    assert r.returncode == 0, r.stderr
    count = int(re.search(r"recorded (\d+) frames", r.stderr).group(1))
    msgs = list(can.LogReader(str(path)))
    assert len(msgs) == count > 100
    assert all(not m.is_error_frame and not m.is_extended_id for m in msgs)
    assert {m.arbitration_id for m in msgs} == STATUS_FROM_EMULATOR | {ids.COMMAND}
    # receive times rise per sender (two senders' frames may pass each other in the kernel)
    for sender in (STATUS_FROM_EMULATOR, {ids.COMMAND}):
        t = [m.timestamp for m in msgs if m.arbitration_id in sender]
        assert all(b >= a for a, b in pairwise(t))
    for m in msgs:  # every frame is one the protocol defines, with a valid payload
        codec.decode(m.arbitration_id, bytes(m.data))
    # the commands in the log are the ones sent, in order, none lost or duplicated
    logged = [bytes(m.data) for m in msgs if m.arbitration_id == ids.COMMAND]
    first = sent.index(logged[0])
    assert logged == sent[first:first + len(logged)]
    # ... and so are the status cycles: consecutive servo-frame counters
    servo = [codec.decode(ids.WHEEL_SPEEDS, bytes(m.data)).servo_frames
             for m in msgs if m.arbitration_id == ids.WHEEL_SPEEDS]
    assert len(servo) > 50
    assert all((b - a) & 0xFFFF == 1 for a, b in pairwise(servo))


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """Two synthetic demonstrations, recorded in lockstep on the in-process emulator."""
    from aopi_hw.cli import main
    path = tmp_path_factory.mktemp("vcan-aopi") / "demos.db"
    assert main(["teach", "--sim", "--synthetic", "--demos", "2", "--seed", "4",
                 "--dataset", str(path)]) == 0
    return path


def test_aopi_run_over_vcan0_end_to_end(vcan0, robot, run_cli, demos, tmp_path):
    wire = tmp_path / "run.log"
    goal = (1.0, -0.5, -0.3)
    r = run_cli("aopi", "run", "-i", "socketcan", "-c", vcan0, "--arm", "now", "--goal",
                ",".join(map(str, goal)), "--dataset", str(demos), "--json",
                "--can-log", str(wire))
    out = json.loads(r.stdout)
    assert r.returncode == (3 if out["end_reason"] == "safety_stop" else 0), r.stderr
    with Dataset.open(demos, create=False) as ds:
        run = ds.run(out["run_id"])
        points = ds.points(out["run_id"])
    assert run.kind == "execution" and run.teacher == "policy"
    assert run.n_points == out["ticks"] == out["loop"]["ticks"] > 0
    # stored as it ended (schema 2: a safety stop is its own status, not "aborted")
    assert run.status == out["status"]
    assert (run.status == "safety_stop") == (out["end_reason"] == "safety_stop")
    # the far side of the wire: what the loop recorded as commanded is what went out, and
    # the last command left the robot at rest
    sent = [codec.decode(ids.COMMAND, bytes(m.data)) for m in can.LogReader(str(wire))
            if m.arbitration_id == ids.COMMAND]
    motion = [c for c in sent if c.config_id == 0]
    assert len(motion) >= run.n_points
    assert (motion[-1].velocity_counts, motion[-1].turn_counts) == (0, 0)
    on_wire = {(c.velocity_counts, c.turn_counts) for c in motion}
    for v, w in points.commanded:
        c = codec.make_velocity_command(v, w)
        assert (c.velocity_counts, c.turn_counts) in on_wire
    health = out["loop"]
    if health["overruns"] == 0 and health["stale_ticks"] == 0:
        # the loop kept its 30 Hz deadlines (a host, a GitHub runner): the policy's run
        # reaches the goal and ends at rest, the strict rule
        assert out["end_reason"] in ("stopped", "goal_reached") and out["status"] == "complete"
        assert out["success"] is True
        assert out["position_error_m"] < 1.0
    else:
        # it did not (the emulated guest of tools/vcan_guest.py needs ~1 ms per CAN frame, a
        # robot sends 1000 a second): a safety rule (overruns, or stale state) stopped the
        # robot, the run is stored as ended by it and counts as a failure
        assert out["end_reason"] in ("overrun", "safety_stop"), out["reason"]
        assert out["status"] in ("aborted", "safety_stop")
        assert out["success"] is False
