"""Golden tests: the captured packets of docs/protocol.md §11 (LIB-T captures)."""

import math

import pytest

from rmp_can import codec, ids
from rmp_can.messages import (
    Attitude,
    BodyDisplacement,
    MotorTorque,
    Power,
    WheelDisplacement,
    WheelSpeeds,
)
from rmp_can.units import RMP200

DEG = math.pi / 180

CAPTURED = {
    0x401: "FF F9 00 0F FF FF 00 09",
    0x402: "00 0C FF F2 00 4B 18 D4",
    0x403: "FE 06 FF FF 00 4F 00 00",
    0x404: "FC 19 FF FF FF AC FF FF",
    0x405: "FF F9 00 A7 00 80 00 00",
    0x406: "00 01 00 00 02 7A 01 38",
}


def frame(can_id):
    return bytes.fromhex(CAPTURED[can_id])


def test_attitude_capture():
    m = codec.decode(0x401, frame(0x401))
    assert isinstance(m, Attitude)
    assert m.pitch_rad / DEG == pytest.approx(-0.897, abs=5e-4)
    assert m.pitch_rate_radps / DEG == pytest.approx(1.92, abs=5e-3)
    assert m.roll_rad / DEG == pytest.approx(-0.128, abs=5e-4)
    assert m.roll_rate_radps / DEG == pytest.approx(1.15, abs=5e-3)


def test_wheel_speeds_capture_and_yaw_sign():
    m = codec.decode(0x402, frame(0x402))
    assert isinstance(m, WheelSpeeds)
    assert m.left_wheel_mps == pytest.approx(0.0361, abs=1e-4)
    assert m.right_wheel_mps == pytest.approx(-0.0422, abs=1e-4)
    # raw +75 is +9.62 deg/s clockwise; the project's convention is CCW-positive.
    assert m.yaw_rate_radps / DEG == pytest.approx(-9.62, abs=5e-3)
    # left forward, right backward is a clockwise (right) turn: negative CCW rate.
    assert m.yaw_rate_radps < 0 and m.left_wheel_mps > m.right_wheel_mps
    assert m.servo_frames == 6356


def test_wheel_displacement_capture_low_word_first():
    m = codec.decode(0x403, frame(0x403))
    assert isinstance(m, WheelDisplacement)
    assert codec.integrator_counts(m) == (-506, 79)
    assert m.left_wheel_m == pytest.approx(-0.01523, abs=1e-5)
    assert m.right_wheel_m == pytest.approx(0.00238, abs=1e-5)


def test_body_displacement_capture():
    m = codec.decode(0x404, frame(0x404))
    assert isinstance(m, BodyDisplacement)
    assert codec.integrator_counts(m) == (-999, -84)
    assert m.fore_aft_m == pytest.approx(-0.03008, abs=1e-5)
    assert m.yaw_rad / DEG == pytest.approx(-0.2685, abs=1e-4)


def test_motor_torque_capture():
    m = codec.decode(0x405, frame(0x405))
    assert isinstance(m, MotorTorque)
    assert m.left_torque_nm == pytest.approx(-0.0064, abs=1e-4)
    assert m.right_torque_nm == pytest.approx(0.1527, abs=1e-4)
    assert m.words == (0x0080, 0)


def test_power_capture():
    m = codec.decode(0x406, frame(0x406))
    assert m == Power("tractor", "light", pytest.approx(9.325), pytest.approx(78.0))


@pytest.mark.parametrize("can_id", sorted(CAPTURED))
def test_captured_frames_reencode_exactly(can_id):
    assert codec.encode(codec.decode(can_id, frame(can_id))) == frame(can_id)


def test_cu_status_motors_enabled_is_a_bit_test():
    # docs/protocol.md pitfall 16: another low-byte flag alongside 0x80 must not hide "motors enabled"
    m = codec.decode(ids.CU_STATUS, bytes.fromhex("0005 0090 0000 3E57"))
    assert m.motors_enabled and "speed_limit_4mph" in m.flags
    assert m.hardware_mode == 1
    assert not codec.decode(ids.CU_STATUS, bytes(8)).motors_enabled


def test_rmp50_profile_scales_differ():
    m200 = codec.decode(0x402, frame(0x402), RMP200)
    from rmp_can.units import get_profile
    m50 = codec.decode(0x402, frame(0x402), get_profile("rmp50"))
    assert m50.left_wheel_mps == pytest.approx(12 / 401)
    assert m200.left_wheel_mps == pytest.approx(12 / 332)
