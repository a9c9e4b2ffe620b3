"""The socketcand endpoint with python-can's own client, loopback-only refusal, the CLI's
argument handling and the real-time runner's lifetime."""

import os
import sys
import threading
import time

import can
import pytest

from rmp_can import codec, ids
from rmp_can.clock import FakeClock
from rmp_can.errors import ConfigurationError
from virtual_rmp import cli
from virtual_rmp.node import RealTimeRunner, VirtualRMP
from virtual_rmp.serve import SocketcandPort, check_loopback, parse_hostport


def test_socketcand_with_python_can_client():
    port = SocketcandPort("127.0.0.1", 0, raw_settle_s=0.05)
    node = VirtualRMP(port, close_port=True)
    stop = threading.Event()

    def serve():                     # the emulator's side, polled as a runner would
        while not stop.is_set():
            node.step(node.now_s + 0.01)
            time.sleep(0.002)

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    try:
        bus = can.Bus(interface="socketcand", host="127.0.0.1", port=port.address[1],
                      channel="can0")
        try:
            seen = {}
            deadline = time.monotonic() + 10.0
            while len(seen) < len(ids.STATUS_CYCLE_ORDER) and time.monotonic() < deadline:
                m = bus.recv(0.1)
                if m is not None:
                    seen[m.arbitration_id] = m
            assert set(seen) == set(ids.STATUS_CYCLE_ORDER)
            assert codec.decode_message(seen[ids.POWER]).mode == "balance"
            bus.send(can.Message(arbitration_id=ids.COMMAND, is_extended_id=False,
                                 data=codec.encode(codec.make_velocity_command(0.5, 0.0))))
            deadline = time.monotonic() + 10.0
            while node.firmware.commands_received == 0 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert node.firmware.last_command.velocity_counts == 166
        finally:
            bus.shutdown()
    finally:
        stop.set()
        t.join(2)
        node.close()


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.10", "example.com", "::"])
def test_socketcand_refuses_non_loopback(host):
    with pytest.raises(ConfigurationError):
        check_loopback(host)
    with pytest.raises(ConfigurationError):
        parse_hostport(f"{host}:29536")


def test_parse_hostport():
    assert parse_hostport("127.0.0.1:29536") == ("127.0.0.1", 29536)
    assert parse_hostport("localhost:0") == ("127.0.0.1", 0)


def test_cli_rejects_non_loopback_socketcand(capsys):
    assert cli.main(["--socketcand", "0.0.0.0:29536", "--duration", "0.1"]) == 2
    assert "loopback" in capsys.readouterr().err


def test_cli_fault_options():
    args = cli.build_parser().parse_args(["--drop-fraction", "0.2", "--drop-burst", "1", "2",
                                          "--estop", "--stuck-encoder", "left"])
    f = cli.faults_from_args(args)
    assert f.drop_fraction == 0.2 and f.drop_bursts[0].start_s == 1.0 and f.estop
    assert f.stuck_encoder == "left"


def test_cli_runs_on_virtual_bus_for_a_duration(capsys):
    assert cli.main(["--interface", "virtual", "--channel", "cli-test", "--duration",
                     "0.2"]) == 0
    assert capsys.readouterr().out.startswith("ready bus")


def test_runner_drives_node_from_a_clock(host):
    clock = FakeClock(0.0)            # sleep_until jumps: the thread runs as fast as it can
    runner = RealTimeRunner(host.node, clock)
    runner.period_s = 0.01
    with runner:
        deadline = time.monotonic() + 5.0
        while host.node.now_s < 0.5 and time.monotonic() < deadline:
            time.sleep(0.01)
    assert not runner.running and runner.error is None
    assert host.node.now_s >= 0.5
    runner.stop()                    # idempotent


def test_cli_issue14_fault_options():
    args = cli.build_parser().parse_args([
        "--only-ids", "0x402,0x407", "--undecodable-ids", "0x406", "--report-pitch-rad", "1.5",
        "--report-battery-v", "900", "--report-wheel-speed-mps", "98",
        "--integrator-jump-m", "50", "--motors-off", "--frozen-encoders",
        "--burst", "estop", "2", "1", "--burst", "missing", "5", "10", "--drop-burst", "1", "1"])
    f = cli.faults_from_args(args)
    assert set(f.missing_ids) == set(ids.STATUS_CYCLE_ORDER) - {0x402, 0x407}
    assert f.undecodable_ids == [0x406] and f.report_pitch_rad == 1.5
    assert (f.report_battery_v, f.report_wheel_speed_mps, f.integrator_jump_m) == (900, 98, 50)
    assert f.motors_off and f.frozen_encoders
    assert f.estop_bursts == [(2.0, 1.0)] and f.missing_bursts == [(5.0, 10.0)]
    assert f.drop_bursts == [(1.0, 1.0)]


def test_cli_bad_id_list_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as info:
        cli.build_parser().parse_args(["--missing-ids", "0x413"])
    assert info.value.code == 2 and "not a status id" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--burst", "teleport", "1", "1"], "unknown fault"),
    (["--burst", "estop", "1", "-1"], "negative"),
    (["--report-pitch-rad", "100"], "report_pitch_rad"),
    (["--missing-ids", "0x401", "--only-ids", "0x402"], "not both"),
])
def test_cli_bad_fault_options_say_why(argv, message, capsys):
    code = cli.main(["--interface", "virtual", "--channel", "cli-bad", "--duration", "0.1",
                     *argv])
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.startswith("virtual-rmp: ")
    assert len(err.strip().splitlines()) == 1


def test_cli_live_json_fault_windows(monkeypatch, capsys):
    """One JSON line on stdin: an E-stop for 0.2 s starting now, applied to the running
    emulator (lockstep-free: the real-time runner), then quit."""
    node_seen = {}
    real_runner = cli.RealTimeRunner

    class Spy(real_runner):
        def __init__(self, node, *a, **k):
            node_seen["node"] = node
            super().__init__(node, *a, **k)

    monkeypatch.setattr(cli, "RealTimeRunner", Spy)
    lines = ['{"estop_for_s": 0.2, "report_pitch_rad": 1.5}\n', '{"quit": true}\n']
    r, w = os.pipe()
    monkeypatch.setattr(sys, "stdin", os.fdopen(r, "r"))

    def feed():
        time.sleep(0.3)
        with os.fdopen(w, "w") as fh:
            for line in lines:
                fh.write(line)
                fh.flush()
                time.sleep(0.2)

    t = threading.Thread(target=feed)
    t.start()
    assert cli.main(["--interface", "virtual", "--channel", "cli-json", "--duration", "5"]) == 0
    t.join()
    f = node_seen["node"].faults
    assert len(f.estop_bursts) == 1 and f.estop_bursts[0].duration_s == 0.2
    assert f.estop_bursts[0].start_s > 0.1 and f.report_pitch_rad == 1.5
    assert 'faults {"estop_for_s": 0.2' in capsys.readouterr().out
