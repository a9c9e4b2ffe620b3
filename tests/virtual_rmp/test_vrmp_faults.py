"""Every fault option has a visible effect (fake time line, lockstep over a link)."""

import pytest

from rmp_can import ids
from virtual_rmp.faults import FaultConfig, FaultInjector, burst


def ids_of(frames):
    return [m.arbitration_id for m in frames if not m.is_error_frame]


N_PER_CYCLE = len(ids.STATUS_CYCLE_ORDER)


def test_drop_fraction(host_factory):
    h = host_factory(faults=FaultConfig(drop_fraction=0.5))
    h.node.step(1.0)
    n = len(h.drain())
    assert 0.35 * 100 * N_PER_CYCLE < n < 0.65 * 100 * N_PER_CYCLE


def test_drop_burst(host_factory):
    h = host_factory(faults=FaultConfig(drop_bursts=[burst(0.195, 0.1)]))
    h.node.step(0.5)
    stamps = {round(m.timestamp, 3) for m in h.drain()}
    assert 0.25 not in stamps and 0.2 not in stamps and 0.3 in stamps and 0.19 in stamps
    assert len(stamps) == 50 - 10


def test_duplicate(host_factory):
    h = host_factory(faults=FaultConfig(duplicate_fraction=1.0))
    h.node.step(0.01)
    got = ids_of(h.drain())
    assert got == [i for i in ids.STATUS_CYCLE_ORDER for _ in (0, 1)]


def test_reorder(host_factory):
    h = host_factory(faults=FaultConfig(reorder_bursts=[burst(0.0, 1.0)]))
    h.node.step(0.01)
    got = ids_of(h.drain())
    assert sorted(got) == sorted(ids.STATUS_CYCLE_ORDER)
    assert got != list(ids.STATUS_CYCLE_ORDER)
    assert got[:2] == [ids.ATTITUDE, ids.HEADER]


def test_delay(host_factory):
    h = host_factory(faults=FaultConfig(delay_s=0.05))
    h.node.step(0.04)
    assert h.drain() == []
    h.node.step(0.065)
    got = h.drain()
    assert got and {round(m.timestamp, 3) for m in got} == {0.06}


def test_corrupt_can_payload_is_refused_by_codec(host_factory):
    h = host_factory(faults=FaultConfig(corrupt_fraction=1.0))
    h.node.step(0.1)
    frames = h.drain()
    assert frames and all(m.dlc == 7 for m in frames)
    assert h.bad == len(frames)


def test_silent_still_obeys_commands(host_factory):
    h = host_factory(faults=FaultConfig(silent=True))
    h.run(3.0, 0.5)
    assert h.frames == []
    assert h.node.ground_truth.x_m > 0.5


def test_bus_off_error_frames(host_factory):
    h = host_factory(faults=FaultConfig(bus_off_bursts=[burst(0.0, 0.1)]))
    h.node.step(0.2)
    frames = h.drain()
    errors = [m for m in frames if m.is_error_frame]
    assert len(errors) == 9 and errors[0].arbitration_id == 0x40
    assert len(frames) - len(errors) == 11 * N_PER_CYCLE


@pytest.mark.parametrize("wheel", ["left", "right"])
def test_stuck_encoder(host_factory, wheel):
    h = host_factory(faults=FaultConfig(stuck_encoder=wheel))
    h.run(3.0, 0.5)
    wd, ws = h.latest[ids.WHEEL_DISPLACEMENT], h.latest[ids.WHEEL_SPEEDS]
    stuck, free = ((wd.left_wheel_m, wd.right_wheel_m) if wheel == "left"
                   else (wd.right_wheel_m, wd.left_wheel_m))
    assert stuck == 0.0 and free > 0.5
    assert (ws.left_wheel_mps if wheel == "left" else ws.right_wheel_mps) == 0.0
    # odometry from the integrators now sees a turn that the ground truth did not make
    assert abs(h.latest[ids.BODY_DISPLACEMENT].yaw_rad) > 0.5
    assert h.node.ground_truth.theta_rad == pytest.approx(0.0, abs=1e-9)


def test_low_battery(host_factory):
    h = host_factory(faults=FaultConfig(low_battery=True))
    h.node.step(0.2)
    h.drain()
    assert h.latest[ids.POWER].base_battery_v < 66.0
    cu = h.latest[ids.CU_STATUS]
    assert cu.status_word_1 & 0x4000 and "low_battery_hazard" in cu.flags


def test_estop_disables_motors_and_stops(host_factory):
    faults = FaultConfig()
    h = host_factory(faults=faults)
    h.run(3.0, 0.5)
    assert h.latest[ids.CU_STATUS].motors_enabled
    faults.estop = True                                 # while running
    h.run(3.0, 0.5)
    cu = h.latest[ids.CU_STATUS]
    assert not cu.motors_enabled and cu.status_word_2 & 0x0002 and cu.estop_open
    assert abs(h.node.ground_truth.linear_mps) < 1e-9
    faults.update({"estop": False})
    h.run(3.0, 0.5)
    assert h.node.ground_truth.linear_mps == pytest.approx(0.5, abs=0.02)


def test_faults_change_while_running_and_json(host_factory):
    h = host_factory()
    h.node.step(0.1)
    assert len(h.drain()) == 10 * N_PER_CYCLE
    h.node.update_faults({"silent": True})
    h.node.step(0.2)
    assert h.drain() == []
    h.node.faults.update_json('{"silent": false, "drop_bursts": [[0.195, 0.05]]}')
    h.node.step(0.3)
    assert len(h.drain()) == 6 * N_PER_CYCLE          # 0.21..0.30 minus 0.21..0.24


def test_fault_config_validation():
    with pytest.raises(ValueError):
        FaultConfig(drop_fraction=1.5)
    with pytest.raises(ValueError):
        FaultConfig(stuck_encoder="middle")
    f = FaultConfig()
    with pytest.raises(KeyError):
        f.update({"no_such_fault": 1})
    with pytest.raises(ValueError):
        f.update({"drop_fraction": -1})
    assert f.drop_fraction == 0.0                    # a rejected update changes nothing


def test_injector_is_seeded():
    frames = [(i, bytes(8)) for i in ids.STATUS_CYCLE_ORDER] * 20

    def run(seed):
        inj = FaultInjector(FaultConfig(drop_fraction=0.3, duplicate_fraction=0.2), seed)
        return [(o.can_id, o.t_s) for o in inj.process(frames, 1.0)]

    assert run(1) == run(1) and run(1) != run(2)


def test_cycle_faults_set_mid_run_leave_the_clean_path(host_factory):
    """A clean cycle goes straight to the port (VirtualRMP._clean_cycles, judged where the
    faults are re-read): a cycle fault assigned mid-run must reach the next cycle, and the
    clean path must come back when it is cleared."""
    h = host_factory()
    h.node.step(0.1)
    assert ids.ATTITUDE in ids_of(h.drain())
    h.node.faults.missing_ids = [ids.ATTITUDE]      # a plain assignment, no update call
    h.node.step(0.2)
    got = ids_of(h.drain())
    assert len(got) == 10 * (N_PER_CYCLE - 1) and ids.ATTITUDE not in got
    h.node.faults.missing_ids = []
    h.node.step(0.3)
    assert len(ids_of(h.drain())) == 10 * N_PER_CYCLE
    h.node.faults.bus_off = True
    h.node.step(0.4)
    assert ids_of(h.drain()) == []
