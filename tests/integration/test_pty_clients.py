"""Over a pseudo-terminal to a separate `virtual-rmp` process, as a robot on USB is reached:

- an integrator reset while the robot drives (what `aopi run` does: the loop starts at once)
  is judged a hardware reset (the emulator does reset; the driver used to demand counters
  below 1 mm while the wheels kept turning, and warned on every run);
- a second client on the same pty is refused with the reason, and the port opens again once
  the first client has gone;
- `rmp-can doctor -i rmp_usb -c PTY` checks that connection.
No timed assertions: the wall clock only paces the commands, as a robot's driver does."""

import select
import subprocess
import sys
import time

import can
import pytest

from rmp_can.cli import main as rmp_can_main
from rmp_can.clock import MonotonicClock
from rmp_can.driver import RMPDriver


@pytest.fixture(scope="module")
def emulator(tmp_path_factory):
    link = str(tmp_path_factory.mktemp("pty") / "rmp")
    proc = subprocess.Popen([sys.executable, "-m", "virtual_rmp.cli", "--pty-link", link],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    ready = ""
    while time.monotonic() < deadline and proc.poll() is None:
        if select.select([proc.stdout], [], [], 0.2)[0]:
            ready = proc.stdout.readline()
            if ready.startswith("ready"):
                break
    if not ready.startswith("ready"):
        proc.kill()
        pytest.fail(f"virtual-rmp did not start: {proc.stderr.read()}")
    yield link
    proc.terminate()
    try:
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
        for f in (proc.stdin, proc.stdout, proc.stderr):
            f.close()


def _drive(driver, clock, seconds, v):
    t0 = clock.now()
    for k in range(int(seconds * 30)):
        clock.sleep_until(t0 + (k + 1) / 30)
        driver.poll()
        driver.send_velocity(v, 0.0)
    return driver.poll()


def test_reset_while_driving_is_a_hardware_reset(emulator):
    clock = MonotonicClock()
    with RMPDriver(can.Bus(interface="rmp_usb", channel=emulator), clock=clock,
                   owns_bus=True) as driver:
        driver.wait_for_cycle(5.0)
        before = _drive(driver, clock, 1.5, 0.4)      # counters well away from zero
        assert before.fore_aft_m > 0.2
        driver.reset_integrators()
        while driver.integrator_reset_pending:          # the loop drives on at once
            _drive(driver, clock, 1 / 30, 0.4)
        assert driver.integrator_reset_result == "hardware"
        assert driver.offsets.counts == [0, 0, 0, 0]
        state = _drive(driver, clock, 0.3, 0.0)
        # the pose restarted at zero and holds only what was driven since the reset
        assert 0.0 <= state.x_m < before.fore_aft_m and state.fore_aft_m < before.fore_aft_m


def test_a_second_client_on_the_pty_is_refused(emulator):
    first = can.Bus(interface="rmp_usb", channel=emulator)
    try:
        with pytest.raises(can.CanInitializationError, match="already in use by another program"):
            can.Bus(interface="rmp_usb", channel=emulator)
        assert first.recv(2.0) is not None              # the first client still gets frames
    finally:
        first.shutdown()
    again = can.Bus(interface="rmp_usb", channel=emulator)
    try:
        assert again.recv(2.0) is not None
    finally:
        again.shutdown()


def test_doctor_checks_the_given_pty(emulator, capsys, tmp_path):
    rmp_can_main(["doctor", "-i", "rmp_usb", "-c", emulator])
    out = capsys.readouterr().out
    assert f"OK    connection rmp_usb {emulator}: status cycle received: mode balance" in out
    assert "RMP connection" not in out                 # the given connection reaches an RMP
    missing = str(tmp_path / "nothing-here")
    assert rmp_can_main(["doctor", "-i", "rmp_usb", "-c", missing, "--timeout", "0.5"]) == 1
    out = capsys.readouterr().out
    assert f"FAIL  connection rmp_usb {missing}" in out and "fix:" in out
