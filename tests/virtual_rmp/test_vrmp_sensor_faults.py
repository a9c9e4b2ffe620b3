"""The faults a host must catch (issue 14): frozen sensors with a live counter, missing IDs,
implausible readings, undecodable frames of required IDs, E-stop / motors-off windows.
Judged on the far side of the wire: what a host decodes from the emulator's frames."""

import pytest

from rmp_can import codec, ids
from virtual_rmp.faults import FaultConfig, burst, parse_ids


def ids_of(frames):
    return [m.arbitration_id for m in frames if not m.is_error_frame]


def test_frozen_encoders_keep_the_counter_counting(host_factory):
    faults = FaultConfig()
    h = host_factory(faults=faults)
    h.run(2.0, 0.6)
    before_servo = h.latest[ids.WHEEL_SPEEDS].servo_frames
    h.node.update_faults({"frozen_encoders": True})
    h.run(0.01, 0.6)
    frozen = (h.latest[ids.WHEEL_DISPLACEMENT], h.latest[ids.BODY_DISPLACEMENT],
              h.latest[ids.WHEEL_SPEEDS])
    x0 = h.node.ground_truth.x_m
    seen = []
    h.run(3.0, 0.6, each=lambda hh: seen.append((hh.latest[ids.WHEEL_DISPLACEMENT],
                                                 hh.latest[ids.BODY_DISPLACEMENT],
                                                 hh.latest[ids.WHEEL_SPEEDS])))
    assert len(seen) == 300
    for wd, bd, ws in seen:
        assert wd == frozen[0] and bd == frozen[1]
        assert (ws.left_wheel_mps, ws.right_wheel_mps) == (frozen[2].left_wheel_mps,
                                                           frozen[2].right_wheel_mps)
    servo = [s[2].servo_frames for s in seen]
    assert servo == list(range(servo[0], servo[0] + 300)) and servo[0] > before_servo
    assert frozen[2].left_wheel_mps > 0.5                    # frozen while moving
    assert h.node.ground_truth.x_m - x0 > 1.5                # the robot moved on
    # released: the integrators show the travel again
    h.node.update_faults({"frozen_encoders": False})
    h.run(0.05, 0.6)
    assert h.latest[ids.BODY_DISPLACEMENT].fore_aft_m > frozen[1].fore_aft_m + 1.5


def test_frozen_encoders_window(host_factory):
    h = host_factory(faults=FaultConfig(frozen_encoders_bursts=[burst(1.0, 0.5)]))
    fa = []
    h.run(2.0, 0.5, each=lambda hh: fa.append(hh.latest[ids.BODY_DISPLACEMENT].fore_aft_m))
    inside = fa[102:149]
    assert len(set(inside)) == 1 and fa[160] > inside[0] > fa[90]


@pytest.mark.parametrize("missing", [[ids.CU_STATUS],
                                     [0x400, 0x401, 0x403, 0x404, 0x405, 0x406, 0x680, 0x688],
                                     [ids.ATTITUDE, ids.WHEEL_DISPLACEMENT,
                                      ids.BODY_DISPLACEMENT]])
def test_missing_ids_stop_arriving(host_factory, missing):
    h = host_factory(faults=FaultConfig(missing_ids=missing))
    h.node.step(0.5)
    got = ids_of(h.drain())
    assert len(got) == 50 * (len(ids.STATUS_CYCLE_ORDER) - len(missing))
    assert not set(got) & set(missing)
    assert set(got) == set(ids.STATUS_CYCLE_ORDER) - set(missing)


def test_only_0x402_and_0x407_keep_arriving_from_a_live_json_window(host_factory):
    h = host_factory()
    h.node.step(0.5)
    h.drain()
    keep = {ids.WHEEL_SPEEDS, ids.COMMAND_ECHO}
    h.node.update_faults({"missing_ids": [f"0x{i:03X}" for i in ids.STATUS_CYCLE_ORDER
                                          if i not in keep], "missing_for_s": 0.3})
    h.node.step(1.0)
    frames = h.drain()
    during = {m.arbitration_id for m in frames if m.timestamp < 0.795}
    after = {m.arbitration_id for m in frames if m.timestamp > 0.805}
    assert during == keep and after == set(ids.STATUS_CYCLE_ORDER)


@pytest.mark.parametrize("change, check", [
    ({"report_pitch_rad": 1.5},
     lambda h: h.latest[ids.ATTITUDE].pitch_rad == pytest.approx(1.5, abs=0.003)),
    ({"report_battery_v": 0.0}, lambda h: h.latest[ids.POWER].base_battery_v == 0.0),
    ({"report_battery_v": 900.0}, lambda h: h.latest[ids.POWER].base_battery_v == 900.0),
    ({"report_wheel_speed_mps": 98.0},
     lambda h: h.latest[ids.WHEEL_SPEEDS].left_wheel_mps == pytest.approx(98.0, abs=0.002)
     and h.latest[ids.WHEEL_SPEEDS].right_wheel_mps == pytest.approx(98.0, abs=0.002)),
])
def test_implausible_readings(host_factory, change, check):
    h = host_factory()
    h.run(0.5, 0.3)
    assert not check(h)
    h.node.update_faults(change)
    h.run(0.05, 0.3)
    assert check(h)
    h.node.update_faults({k: None for k in change})
    h.run(0.05, 0.3)
    assert not check(h)


def test_a_50_m_jump_of_the_integrators(host_factory):
    h = host_factory()
    h.run(1.0, 0.4)
    wd0, bd0 = h.latest[ids.WHEEL_DISPLACEMENT], h.latest[ids.BODY_DISPLACEMENT]
    h.node.update_faults({"integrator_jump_m": 50.0})
    h.node.step(h.node.now_s + 0.01)
    h.drain()
    wd1, bd1 = h.latest[ids.WHEEL_DISPLACEMENT], h.latest[ids.BODY_DISPLACEMENT]
    assert bd1.fore_aft_m - bd0.fore_aft_m == pytest.approx(50.0, abs=0.01)
    assert wd1.left_wheel_m - wd0.left_wheel_m == pytest.approx(50.0, abs=0.01)
    assert wd1.right_wheel_m - wd0.right_wheel_m == pytest.approx(50.0, abs=0.01)
    assert bd1.yaw_rad == pytest.approx(bd0.yaw_rad, abs=1e-3)
    assert h.node.ground_truth.x_m < 1.0                       # nothing moved 50 m


def test_implausible_window_from_start(host_factory):
    h = host_factory(faults=FaultConfig(report_pitch_rad=1.5, implausible_bursts=[burst(0.3, 0.2)]))
    pitch = []
    h.run(0.8, 0.0, each=lambda hh: pitch.append(hh.latest[ids.ATTITUDE].pitch_rad))
    assert max(pitch[:28]) < 0.1 and min(pitch[31:48]) > 1.49 and max(pitch[52:]) < 0.1


@pytest.mark.parametrize("can_id", [ids.POWER, ids.WHEEL_SPEEDS, ids.CU_STATUS])
def test_undecodable_frames_of_a_required_id_on_can(host_factory, can_id):
    h = host_factory(faults=FaultConfig(undecodable_ids=[can_id]))
    h.node.step(0.3)
    frames = h.drain()
    bad = [m for m in frames if m.arbitration_id == can_id]
    assert len(bad) == 30 and all(m.dlc == 7 for m in bad)     # wrong length
    assert all(m.dlc == 8 for m in frames if m.arbitration_id != can_id)
    assert h.bad == 30 and can_id not in h.latest


def test_undecodable_0x406_on_usb_is_an_undefined_mode(pty_host):
    node, read_frames = pty_host(FaultConfig(undecodable_ids=[ids.POWER]))
    frames = read_frames(0.3)
    power = [d for i, d in frames if i == ids.POWER]
    assert len(power) >= 20 and all(len(d) == 8 for d in power)
    for d in power:
        with pytest.raises(codec.CodecError, match="unknown operational mode"):
            codec.decode(ids.POWER, d)
    assert any(i == ids.ATTITUDE for i, _ in frames)


@pytest.mark.parametrize("kind", ["estop", "motors_off"])
def test_estop_or_motors_off_for_a_second_then_released(host_factory, kind):
    h = host_factory()
    h.run(3.0, 0.5)
    assert h.latest[ids.CU_STATUS].motors_enabled
    h.node.update_faults({f"{kind}_for_s": 1.0})
    t_on = h.node.now_s
    seen = []
    h.run(3.0, 0.5, each=lambda hh: seen.append((hh.node.now_s, hh.latest[ids.CU_STATUS],
                                                 hh.node.ground_truth.linear_mps)))
    during = [(t, cu, v) for t, cu, v in seen if t_on + 0.02 < t < t_on + 0.99]
    after = [(t, cu, v) for t, cu, v in seen if t > t_on + 1.02]
    assert during and all(not cu.motors_enabled for _, cu, _ in during)
    assert all(cu.estop_open == (kind == "estop") for _, cu, _ in during)
    assert abs(during[-1][2]) < 0.05                           # braked
    assert all(cu.motors_enabled and not cu.estop_open for _, cu, _ in after)
    assert after[-1][2] == pytest.approx(0.5, abs=0.02)       # the emulator resumes by itself


def test_new_fault_validation():
    with pytest.raises(ValueError, match="status id"):
        FaultConfig(missing_ids=[0x413])
    with pytest.raises(ValueError, match="status id"):
        FaultConfig(undecodable_ids=["0x999"])
    with pytest.raises(ValueError, match="report_pitch_rad"):
        FaultConfig(report_pitch_rad=float("nan"))
    with pytest.raises(ValueError, match="report_battery_v"):
        FaultConfig(report_battery_v=20000.0)
    with pytest.raises(ValueError, match="motors_off"):
        FaultConfig(motors_off="yes")
    assert parse_ids("0x402, 0x407,1024") == [0x400, 0x402, 0x407]
    f = FaultConfig(missing_ids="0x401")
    assert f.missing_ids == [0x401]
    with pytest.raises(ValueError):
        f.update({"missing_ids": ["nope"]})
    assert f.missing_ids == [0x401]


def test_for_s_windows_refuse_unknown_kinds_and_bad_durations(host):
    with pytest.raises(KeyError, match="unknown fault window"):
        host.node.update_faults({"teleport_for_s": 1.0})
    with pytest.raises(ValueError):
        host.node.update_faults({"estop_for_s": -1.0})
    assert host.node.faults.estop_bursts == []


def test_clean_fast_path_is_restored_after_faults(host_factory):
    """After every fault is cleared the node goes back to sending whole clean cycles."""
    h = host_factory(faults=FaultConfig(missing_ids=[0x401], frozen_encoders=True))
    h.node.step(0.1)
    h.node.update_faults({"missing_ids": [], "frozen_encoders": False})
    h.drain()
    h.node.step(0.2)
    assert ids_of(h.drain()) == list(ids.STATUS_CYCLE_ORDER) * 10
