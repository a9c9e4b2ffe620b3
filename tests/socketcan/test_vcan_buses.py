"""The RMP's two redundant buses on vcan0 and vcan1 (``-c vcan0,vcan1``), and CAN error
frames on SocketCAN.

The redundant-bus rule (rmp_can.driver): the driver reads the first bus (the second is
drained, its frames counted as duplicates, its error frames still counted) and writes every
command to all of them, even after one fails.

What vcan can and cannot show: vcan is a software loopback with no controller and no wire,
so it never produces a bus error, error counters, error-passive or bus-off states, a
controller restart, or a full transmit queue by itself. What it does carry is error frames
(``CAN_ERR_FLAG``) that a program sends from a raw socket, exactly as a controller's driver
would deliver them, and a link taken down (``ip link set vcan1 down``), on which sending
fails with ENETDOWN. Those are tested here; the rest needs a real controller.
"""

from __future__ import annotations

import json
import os
import subprocess
import time

import can
import pytest

from rmp_can import codec, ids
from rmp_can.bus import open_buses
from rmp_can.driver import RMPDriver
from rmp_can.errors import TransportError
from rmp_can.messages import Command

pytestmark = pytest.mark.socketcan


def test_status_reads_the_first_of_two_buses(vcan0, vcan1, emulators, run_cli):
    """Bus A (vcan0) carries a healthy robot, bus B (vcan1) one with its E-stop open: the
    state comes from whichever bus is given first; the other's frames are duplicates."""
    emulators(vcan0)
    emulators(vcan1, "--estop")
    r = run_cli("rmp-can", "status", "-i", "socketcan", "-c", f"{vcan0},{vcan1}", "--json",
                "--timeout", "60")
    assert r.returncode == 0, r.stderr
    a_first = json.loads(r.stdout)
    assert a_first["faults"] == [] and a_first["motors_enabled"] is True
    assert a_first["duplicates"] > 0
    r = run_cli("rmp-can", "status", "-i", "socketcan", "-c", vcan1, "-c", vcan0, "--json",
                "--timeout", "60")
    assert r.returncode == 0, r.stderr
    b_first = json.loads(r.stdout)
    assert "estop_open_a" in b_first["faults"] and b_first["motors_enabled"] is False
    assert b_first["duplicates"] > 0


def test_status_with_nothing_on_the_bus_fails_with_the_reason(vcan0, run_cli):
    r = run_cli("rmp-can", "status", "-i", "socketcan", "-c", vcan0, "--timeout", "1")
    assert r.returncode == 1 and r.stdout == ""
    assert "no complete status cycle" in r.stderr and "nothing received" in r.stderr
    assert vcan0 in r.stderr


def test_status_does_not_read_the_second_bus(vcan0, vcan1, emulators, run_cli):
    """The robot only on bus B: a driver told vcan0 first sees no cycle, and says so."""
    emulators(vcan1)
    r = run_cli("rmp-can", "status", "-i", "socketcan", "-c", f"{vcan0},{vcan1}",
                "--timeout", "3")
    assert r.returncode == 1
    assert "no complete status cycle" in r.stderr and "nothing received" in r.stderr


def _frames(msgs: list[can.Message]) -> list[tuple[int, bytes]]:
    return [(m.arbitration_id, bytes(m.data)) for m in msgs]


def test_every_command_goes_to_both_buses(vcan0, vcan1, sniffers):
    a, b = sniffers(vcan0, ids.COMMAND, ids.SHUTDOWN), sniffers(vcan1, ids.COMMAND, ids.SHUTDOWN)
    with RMPDriver(open_buses({"interface": "socketcan", "channel": [vcan0, vcan1]}),
                   owns_bus=True) as driver:
        sent = [driver.send_velocity(0.3, -0.2), driver.set_velocity_scale(0.5),
                driver.send_velocity(2.0, 0.0), driver.stop()]
        driver.shutdown()
    expected = [codec.encode_frame(c) for c in sent] + [(ids.SHUTDOWN, bytes(8))]
    got_a, got_b = _frames(a.drain()), _frames(b.drain())
    assert got_a == expected and got_b == expected
    assert codec.decode(ids.COMMAND, expected[2][1]).velocity_counts == 332  # clamped: 1 m/s


@pytest.mark.skipif(os.geteuid() != 0, reason="taking vcan1 down needs root (CAP_NET_ADMIN)")
def test_stop_reaches_bus_a_when_bus_b_is_down(vcan0, vcan1, sniffers):
    a = sniffers(vcan0, ids.COMMAND)
    with RMPDriver(open_buses({"interface": "socketcan", "channel": [vcan0, vcan1]}),
                   owns_bus=True) as driver:
        subprocess.run(["ip", "link", "set", vcan1, "down"], check=True)
        try:
            with pytest.raises(TransportError, match=f"{vcan1}.*Network is down") as info:
                driver.stop()
            assert isinstance(info.value.__cause__, can.CanError)
        finally:
            subprocess.run(["ip", "link", "set", vcan1, "up"], check=True)
        assert driver.counters["commands_sent"] == 1
    assert _frames(a.drain()) == [codec.encode_frame(Command(0, 0))]


def _error_frame(cls: int, data: bytes = bytes(8)) -> can.Message:
    return can.Message(arbitration_id=cls, is_extended_id=True, is_error_frame=True, data=data)


def test_error_frames_are_counted_and_described_on_both_buses(vcan0, vcan1):
    with can.Bus(interface="socketcan", channel=vcan0) as inj_a, \
            can.Bus(interface="socketcan", channel=vcan1) as inj_b, \
            RMPDriver(open_buses({"interface": "socketcan", "channel": [vcan0, vcan1]}),
                      owns_bus=True) as driver:
        inj_a.send(_error_frame(0x040))                          # CAN_ERR_BUSOFF
        state = _poll_until(driver, lambda s: s.error_frames == 1)
        assert state.bus_error == f"bus-off on {vcan0}"
        # controller problem, RX error-passive (CAN_ERR_CRTL, CAN_ERR_CRTL_RX_PASSIVE), on B
        inj_b.send(_error_frame(0x004, bytes([0, 0x10, 0, 0, 0, 0, 0, 0])))
        state = _poll_until(driver, lambda s: s.error_frames == 2)
        assert state.bus_error == f"controller problem, RX error-passive on {vcan1}"
        assert state.duplicates == 0 and state.unknown_frames == 0 and state.cycles == 0


def _poll_until(driver: RMPDriver, done, timeout_s: float = 30.0):
    """Poll until ``done(state)``; the kernel delivers within microseconds, the guest's
    scheduler may take longer (a hang guard, not a timing check)."""
    deadline = time.monotonic() + timeout_s
    state = driver.poll()
    while not done(state):
        assert time.monotonic() < deadline, f"not reached: {state}"
        time.sleep(0.01)
        state = driver.poll()
    return state


def test_emulated_bus_off_makes_status_fail_with_the_reason(vcan0, emulators, run_cli):
    emulators(vcan0, "--bus-off")      # error frames (bus-off) instead of status
    r = run_cli("rmp-can", "status", "-i", "socketcan", "-c", vcan0, "--timeout", "3")
    assert r.returncode == 1
    assert "no complete status cycle" in r.stderr
    assert f"last bus error: bus-off on {vcan0}" in r.stderr
