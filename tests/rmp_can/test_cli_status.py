"""`rmp-can status --interface rmp_usb --channel <pty> --json` against a far side that plays
status cycles into the pty master."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from rmp_can.cli import main

RMP_CAN = Path(sys.executable).with_name("rmp-can")


def test_status_json_prints_the_decoded_state(pty_pair, cycle_player, capsys):
    master, path = pty_pair
    with cycle_player(master, left_mps=0.3, right_mps=0.5, yaw_rate_radps=0.25,
                      mode="balance", gain="tall", echo=(100, 112)):
        rc = main(["status", "--interface", "rmp_usb", "--channel", path, "--json",
                   "--timeout", "10"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    state = json.loads(out)
    assert state["cycles"] >= 1 and state["t_s"] is not None
    assert state["mode"] == "balance" and state["gain_schedule"] == "tall"
    assert state["linear_mps"] == pytest.approx(0.4, abs=0.01)
    assert state["yaw_rate_radps"] == pytest.approx(0.25, abs=0.003)
    assert state["base_battery_v"] == pytest.approx(78.0)
    assert state["motors_enabled"] is True and state["faults"] == []
    assert (state["echo_velocity_counts"], state["echo_turn_counts"]) == (100, 112)
    assert state["duplicates"] == 0  # the plugin dropped the channel-B copies


def test_status_human_readable(pty_pair, cycle_player, capsys):
    master, path = pty_pair
    with cycle_player(master):
        rc = main(["status", "-i", "rmp_usb", "-c", path, "--timeout", "10"])
    out, _ = capsys.readouterr()
    assert rc == 0
    assert "tractor" in out and "78.00 V" in out and "motors enabled" in out


def test_status_times_out_with_a_clear_message(pty_pair, capsys):
    _, path = pty_pair
    rc = main(["status", "-i", "rmp_usb", "-c", path, "--timeout", "0.2"])
    out, err = capsys.readouterr()
    assert rc == 1 and out == ""
    assert "no complete status cycle from the RMP within 0.2 s" in err
    assert "connect USB first" in err


def test_status_without_any_interface_says_how_to_configure(capsys):
    rc = main(["status", "--timeout", "0.1"])
    _, err = capsys.readouterr()
    assert rc == 1 and "no CAN interface given" in err and "CAN_INTERFACE" in err


@pytest.mark.skipif(not RMP_CAN.exists(), reason=f"{RMP_CAN} is not installed")
def test_installed_console_script_status_json(pty_pair, cycle_player):
    master, path = pty_pair
    with cycle_player(master, left_mps=0.2, right_mps=0.2):
        proc = subprocess.run([str(RMP_CAN), "status", "--interface", "rmp_usb", "--channel",
                               path, "--json", "--timeout", "10"],
                              capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    state = json.loads(proc.stdout)
    assert state["linear_mps"] == pytest.approx(0.2, abs=0.01) and state["cycles"] >= 1
