"""The 0.4 s command watchdog ramps speeds to zero at the acceleration limit."""

import pytest

from rmp_can import ids


@pytest.mark.parametrize("mode", ["balance", "tractor"])
def test_watchdog_stops_robot_after_commands_cease(host_factory, mode):
    host = host_factory(mode=mode)
    host.run(4.0, 1.0, period_s=0.1)
    t_last = host.node.firmware.last_command_s
    assert host.node.ground_truth.linear_mps == pytest.approx(1.0, abs=0.02)
    # silence: still obeying the last command until 0.4 s have passed
    host.node.step(t_last + 0.39)
    assert host.node.ground_truth.linear_mps == pytest.approx(1.0, abs=0.02)
    assert not host.node.firmware.watchdog_tripped
    host.node.step(t_last + 0.42)
    assert host.node.firmware.watchdog_tripped
    # ramps down at the acceleration limit (1.5 m/s^2): about 0.67 s, plus the lag (a
    # balancing robot first speeds up a little to lean back)
    host.node.step(t_last + 0.4 + 1.0)
    assert 0.0 < host.node.ground_truth.linear_mps < 0.6
    host.node.step(t_last + 0.4 + 3.0)
    host.drain()
    assert abs(host.node.ground_truth.linear_mps) < 0.01
    assert abs(host.latest[ids.WHEEL_SPEEDS].left_wheel_mps) < 0.01
    x = host.node.ground_truth.x_m
    host.node.step(host.node.now_s + 2.0)
    assert host.node.ground_truth.x_m == pytest.approx(x, abs=0.01)


def test_commands_resume_after_watchdog(host):
    host.run(1.0, 0.5)
    host.node.step(host.node.now_s + 2.0)
    assert host.node.firmware.watchdog_tripped
    host.run(3.0, 0.5)
    assert host.node.ground_truth.linear_mps == pytest.approx(0.5, abs=0.01)


def test_no_motion_before_first_command(host):
    host.node.step(2.0)
    assert host.node.ground_truth.x_m == 0.0
