"""The other driver subcommands over a pty: send, config, record, monitor; doctor on a fake
system probe."""

from __future__ import annotations

import argparse
import os
import select

import can
import pytest

from rmp_can import codec, ids
from rmp_can.cli import doctor, main
from rmp_can.cli.send import STOP_REPEATS, stream
from rmp_can.clock import FakeClock
from rmp_can.driver import RMPDriver
from rmp_can.link import make_link_pair
from rmp_can.messages import Command
from rmp_can.usbframe import USBDeframer


def host_commands(master: int) -> list[tuple[int, bytes]]:
    """Everything the host wrote into the pty so far, deframed."""
    data = b""
    while select.select([master], [], [], 0.05)[0]:
        data += os.read(master, 65536)
    deframer = USBDeframer("host_to_rmp")
    frames = deframer.feed(data)
    assert deframer.stats.checksum_errors == 0 and deframer.stats.garbage_bytes == 0
    return [(f.can_id, f.data) for f in frames]


def test_send_streams_then_stops(pty_pair, cycle_player, capsys):
    master, path = pty_pair
    with cycle_player(master):
        rc = main(["send", "-i", "rmp_usb", "-c", path, "--velocity", "0.5", "--yaw-rate",
                   "0.2", "--for", "0.15"])
    assert rc == 0, capsys.readouterr().err
    cmds = [codec.decode(i, d) for i, d in host_commands(master)]
    motion, stops = cmds[:-STOP_REPEATS], cmds[-STOP_REPEATS:]
    assert motion and all(c == Command(166, round(0.2 * 446.9071)) for c in motion)
    assert stops == [Command(0, 0)] * STOP_REPEATS


def test_send_reports_a_clamp(pty_pair, capsys):
    _, path = pty_pair
    rc = main(["send", "-i", "rmp_usb", "-c", path, "--velocity", "9", "--for", "0"])
    assert rc == 0
    assert "clamped to +1.000 m/s" in capsys.readouterr().err


class InterruptingClock(FakeClock):
    """Raises KeyboardInterrupt on the n-th sleep, as Ctrl-C would."""

    def __init__(self, n: int) -> None:
        super().__init__()
        self.n = n

    def sleep_until(self, deadline_s: float) -> None:
        self.n -= 1
        if self.n == 0:
            raise KeyboardInterrupt
        super().sleep_until(deadline_s)


def test_send_stops_the_robot_on_ctrl_c():
    a, b = make_link_pair()
    clock = InterruptingClock(3)
    with RMPDriver(a, clock=clock, owns_bus=True) as driver:
        with pytest.raises(KeyboardInterrupt):
            stream(driver, clock, 0.5, 0.0, 10.0, 30.0)
    got = []
    while (m := b.recv(0)) is not None:
        got.append(codec.decode(m.arbitration_id, m.data))
    assert got[:3] == [Command(166, 0)] * 3
    assert got[3:] == [Command(0, 0)] * STOP_REPEATS
    b.shutdown()


def test_config_sends_the_configuration_command(pty_pair, cycle_player, capsys):
    master, path = pty_pair
    with cycle_player(master):
        rc = main(["config", "-i", "rmp_usb", "-c", path, "velocity-scale", "0.5"])
        assert rc == 0, capsys.readouterr().err
        rc = main(["config", "gain-schedule", "tall", "-i", "rmp_usb", "-c", path])
        assert rc == 0
        rc = main(["config", "-i", "rmp_usb", "-c", path, "balance-lockout", "on"])
        assert rc == 0
    assert [codec.decode(i, d) for i, d in host_commands(master)] == [
        Command(0, 0, 10, 8), Command(0, 0, 13, 1), Command(0, 0, 15, 1)]
    assert "sent velocity_scale = 8" in capsys.readouterr().out


def test_config_rejects_bad_values_before_touching_the_bus(capsys):
    assert main(["config", "velocity-scale", "fast", "-i", "rmp_usb", "-c", "loop://"]) == 1
    assert main(["config", "shutdown", "-i", "rmp_usb", "-c", "loop://"]) == 1
    err = capsys.readouterr().err
    assert "expected a number" in err and "--yes" in err


@pytest.mark.parametrize("counts,rc", [(0, 0), (40_000, 1)])
def test_config_reset_integrators_reports_the_outcome(pty_pair, cycle_player, capsys,
                                                      counts, rc):
    master, path = pty_pair
    with cycle_player(master, fore_aft_counts=counts, yaw_counts=counts):
        assert main(["config", "-i", "rmp_usb", "-c", path, "reset-integrators"]) == rc
    assert codec.decode(*host_commands(master)[0]) == Command(0, 0, 50, 0x0F)
    captured = capsys.readouterr()
    if rc == 0:
        assert "the integrators reset" in captured.out
    else:
        assert "software offsets" in captured.err


def test_record_writes_a_python_can_log(pty_pair, cycle_player, tmp_path, capsys):
    master, path = pty_pair
    out = tmp_path / "run.log"
    with cycle_player(master) as player:
        while player.sent < 1:
            pass
        rc = main(["record", "-i", "rmp_usb", "-c", path, "-f", str(out), "--duration", "0.3"])
    assert rc == 0
    frames = list(can.LogReader(str(out)))
    assert frames and {ids.ATTITUDE, ids.COMMAND_ECHO} <= {m.arbitration_id for m in frames}
    assert "recorded" in capsys.readouterr().err


def test_monitor_prints_a_line_per_cycle(pty_pair, cycle_player, capsys):
    master, path = pty_pair
    with cycle_player(master):
        rc = main(["monitor", "-i", "rmp_usb", "-c", path, "--count", "3", "--timeout", "10"])
    assert rc == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 and all("Hz cyc=" in line and "tractor" in line for line in lines)


# --- doctor ----------------------------------------------------------------------------------

class FakeProbe(doctor.SystemProbe):
    def __init__(self, *, af_can=None, links=(), ports=(), rw=True, files=None, rtprio=0,
                 memlock=64 * 1024, root=False, exists=()):
        self._af, self._links, self._ports, self._rw = af_can, list(links), list(ports), rw
        self._files = files or {}
        self._rl = {doctor.resource.RLIMIT_RTPRIO: (rtprio, rtprio),
                    doctor.resource.RLIMIT_MEMLOCK: (memlock, memlock)}
        self._root, self._exists = root, set(exists)

    def python_can_version(self): return "4.6.1"
    def af_can(self): return self._af
    def ip_links(self): return self._links
    def serial_ports(self): return self._ports
    def access_rw(self, path): return self._rw
    def exists(self, path): return path in self._exists
    def read_text(self, path): return self._files.get(path)
    def glob(self, pattern):
        d = pattern.rsplit("/", 1)[0]
        return [p for p in self._files if p.startswith(d + "/") and p.endswith(".rules")]
    def rlimit(self, which): return self._rl[which]
    def is_root(self): return self._root


RMP_PORT = doctor.SerialPort("/dev/ttyUSB0", 0x0403, 0xE729, "Robotic Mobile Platform")
CAN0_GOOD = {"ifname": "can0", "flags": ["NOARP", "UP", "LOWER_UP"], "txqlen": 1000,
             "link_type": "can", "linkinfo": {"info_kind": "can", "info_data": {
                 "state": "ERROR-ACTIVE", "restart_ms": 100, "bittiming": {"bitrate": 500000}}}}


def levels(checks):
    return {c.name: c.level for c in checks}


def test_doctor_fails_without_any_way_to_reach_the_rmp():
    checks = doctor.run_checks(FakeProbe(af_can="no AF_CAN"))
    assert levels(checks)["RMP connection"] == "FAIL"
    assert levels(checks)["SocketCAN"] == "WARN"
    assert levels(checks)["rtprio limit"] == "WARN" and levels(checks)["memlock limit"] == "WARN"


def test_doctor_usb_permissions_and_udev():
    checks = doctor.run_checks(FakeProbe(ports=[RMP_PORT], rw=False))
    bad = [c for c in checks if c.name == "RMP USB /dev/ttyUSB0"][0]
    assert bad.level == "FAIL" and "dialout" in bad.fix
    rule = "/etc/udev/rules.d/99-segway-rmp.rules"
    with open(os.path.join(os.path.dirname(__file__), "..", "..", "deploy",
                           "99-segway-rmp.rules")) as fh:
        files = {rule: fh.read(), "/sys/bus/usb-serial/devices/ttyUSB0/latency_timer": "1\n"}
    checks = doctor.run_checks(FakeProbe(ports=[RMP_PORT], files=files, rtprio=95,
                                         memlock=doctor.resource.RLIM_INFINITY,
                                         exists={"/dev/segway_rmp"}))
    assert all(c.level == "OK" for c in checks if c.name != "SocketCAN"), checks


def test_doctor_can_interface_settings():
    slow = {**CAN0_GOOD, "txqlen": 10, "linkinfo": {"info_kind": "can", "info_data": {
        "restart_ms": 0, "bittiming": {"bitrate": 250000}}}}
    down = {**CAN0_GOOD, "ifname": "can1", "flags": ["NOARP"], "operstate": "DOWN"}
    checks = doctor.run_checks(FakeProbe(links=[CAN0_GOOD]))
    assert levels(checks)["CAN can0"] == "OK" and "RMP connection" not in levels(checks)
    checks = doctor.run_checks(FakeProbe(links=[slow, down]))
    can0 = [c for c in checks if c.name == "CAN can0"][0]
    assert can0.level == "WARN" and "250000" in can0.detail and "restart-ms" in can0.detail
    assert "txqueuelen 1000" in can0.fix
    assert levels(checks)["CAN can1"] == "WARN"


def test_doctor_exit_status(capsys):
    ns = argparse.Namespace(probe_factory=lambda: FakeProbe(links=[CAN0_GOOD], root=True))
    assert doctor.run(ns) == 0
    ns = argparse.Namespace(probe_factory=lambda: FakeProbe())
    assert doctor.run(ns) == 1
    out = capsys.readouterr().out
    assert "FAIL  RMP connection" in out and "fix:" in out
