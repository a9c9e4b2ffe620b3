"""Operational modes as a table; 0x412 shutdown; status bits; battery sag."""

import pytest

from rmp_can import codec, ids
from rmp_can.errors import ConfigurationError
from virtual_rmp.firmware import MODE_TRANSITIONS
from virtual_rmp.params import params_for


@pytest.mark.parametrize("start,event,expected", [
    ("disabled", "tractor", "tractor"),
    ("disabled", "balance", "balance"),
    ("tractor", "balance", "balance"),
    ("balance", "tractor", "tractor"),
    ("balance", "power_down", "power_down"),
    ("tractor", "power_down", "power_down"),
    ("power_down", "balance", "power_down"),      # terminal
    ("power_down", "tractor", "power_down"),
])
def test_mode_changes_by_config_16(host_factory, start, event, expected):
    h = host_factory(mode=start)
    h.send(codec.make_config_command("operational_mode", {"tractor": 1, "balance": 2,
                                                          "power_down": 3}[event]))
    h.node.step(0.02)
    h.drain()
    assert h.node.mode == expected
    assert h.latest[ids.POWER].mode == expected
    hw = h.latest[ids.CU_STATUS].hardware_mode
    assert hw == {"disabled": 0, "tractor": 1, "balance": 2, "power_down": 3}[expected]


def test_table_is_consistent():
    states = {"disabled", "tractor", "balance", "power_down"}
    for (src, _ev), (dst, guard) in MODE_TRANSITIONS.items():
        assert src in states and dst in states and src != "power_down"
        assert guard in (None, "balance_allowed")


def test_balance_lockout_refuses_balance(host_factory):
    h = host_factory(mode="tractor")
    h.send(codec.make_config_command("balance_lockout", 1))
    h.send(codec.make_config_command("operational_mode", 2))
    h.node.step(0.02)
    assert h.node.mode == "tractor"
    h.send(codec.make_config_command("balance_lockout", 0))
    h.send(codec.make_config_command("operational_mode", 2))
    h.node.step(0.04)
    assert h.node.mode == "balance"


def test_non_balancing_model_cannot_balance(host_factory):
    h = host_factory(profile="rmp50")
    assert h.node.mode == "tractor"
    h.send(codec.make_config_command("operational_mode", 2, profile=h.profile))
    h.node.step(0.02)
    assert h.node.mode == "tractor"
    h.run(3.0, 0.5)
    assert h.node.ground_truth.linear_mps == pytest.approx(0.5, abs=0.01)
    assert h.node.dynamics.params.track_m == pytest.approx(0.464, abs=1e-3)


def test_unknown_mode_is_a_configuration_error(host_factory):
    with pytest.raises(ConfigurationError):
        host_factory(mode="flying")


def test_disabled_does_not_move_and_reports_motors_off(host_factory):
    h = host_factory(mode="disabled")
    h.run(2.0, 0.5)
    assert h.node.ground_truth.x_m == 0.0
    cu = h.latest[ids.CU_STATUS]
    assert not cu.motors_enabled and h.latest[ids.POWER].mode == "disabled"


def test_balance_status_bits(host):
    host.node.step(0.02)
    host.drain()
    sw1 = host.latest[ids.CU_STATUS].status_word_1
    assert sw1 & 0x0080 and sw1 & 0x0100 and not sw1 & 0x4000


def test_shutdown_0x412_powers_down_and_stops(host):
    host.run(3.0, 0.8)
    host.send_raw(ids.SHUTDOWN, bytes(8))
    host.run(3.0, 0.8)
    assert host.node.mode == "power_down"
    assert abs(host.node.ground_truth.linear_mps) < 1e-9
    x = host.node.ground_truth.x_m
    host.run(1.0, 0.8)
    assert host.node.ground_truth.x_m == x
    assert host.latest[ids.POWER].mode == "power_down"
    assert not host.latest[ids.CU_STATUS].motors_enabled


def test_battery_sags_with_use(host_factory):
    small = params_for("rmp200", battery_capacity_wh=2.0)
    idle, moving = host_factory(params=small), host_factory(params=small)
    idle.run(20.0)
    moving.run(20.0, 1.0, 0.5, period_s=0.1)
    v_idle = idle.latest[ids.POWER].base_battery_v
    v_moving = moving.latest[ids.POWER].base_battery_v
    assert v_idle < 78.0
    assert v_moving <= v_idle
    assert moving.node.firmware.energy_used_wh > idle.node.firmware.energy_used_wh


def test_gain_schedule_reported(host):
    host.send(codec.make_config_command("gain_schedule", 2))
    host.node.step(0.02)
    host.drain()
    assert host.latest[ids.POWER].gain_schedule == "heavy"
