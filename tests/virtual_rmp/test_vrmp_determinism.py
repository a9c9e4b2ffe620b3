"""Same seed, same commands -> identical frames; integrator wrap; codec packers == encode."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from rmp_can import codec, ids
from rmp_can.messages import (
    Attitude,
    BodyDisplacement,
    MotorTorque,
    Power,
    WheelDisplacement,
    WheelSpeeds,
)
from rmp_can.units import counter_delta32
from virtual_rmp.faults import FaultConfig
from virtual_rmp.params import Realism


def transcript(host_factory, seed):
    h = host_factory(seed=seed, realism=Realism(slip_noise=0.05, yaw_drift_radps=0.01),
                     faults=FaultConfig(drop_fraction=0.1, duplicate_fraction=0.1))
    h.run(2.0, 0.7, 0.4)
    return [(m.arbitration_id, bytes(m.data), m.timestamp) for m in h.frames] + \
        [tuple(h.node.ground_truth)]


def test_same_seed_identical_frames(host_factory):
    a, b = transcript(host_factory, 7), transcript(host_factory, 7)
    assert a == b and len(a) > 1000
    assert transcript(host_factory, 8) != a


def test_integrators_wrap_int32(host):
    top = (1 << 31) - 100
    host.node.dynamics.set_encoder_counts(top, top, top, top)
    host.node.step(0.01)
    host.drain()
    first = codec.integrator_counts(host.latest[ids.BODY_DISPLACEMENT])
    host.run(1.0, 0.5)
    last = codec.integrator_counts(host.latest[ids.BODY_DISPLACEMENT])
    assert last[0] < 0 < first[0]                             # wrapped
    d = counter_delta32(last[0], first[0]) / 33215.0
    assert 0.05 < d < 0.5


finite = st.floats(-50, 50, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(a=finite, b=finite, c=finite, d=finite, frames=st.integers(0, 0xFFFF),
       big=st.floats(-7e4, 7e4, allow_nan=False))
def test_packers_equal_encode(a, b, c, d, frames, big):
    p = codec.DEFAULT_PROFILE
    for msg in (Attitude(a, b, c, d), WheelSpeeds(a, b, c, frames), WheelDisplacement(big, a),
                BodyDisplacement(big, c), MotorTorque(a / 2, b / 2), Power("tractor", "tall",
                                                                           9.3, 70.0)):
        fields = tuple(getattr(msg, f) for f in msg.__slots__)
        try:
            want = codec.encode(msg, p)
        except codec.CodecError:
            try:
                codec.encode_fields(type(msg).CAN_ID, fields, p)
            except codec.CodecError:
                continue
            raise AssertionError(f"packer accepted {msg}") from None
        assert codec.encode_fields(type(msg).CAN_ID, fields, p) == want


def test_packer_refuses_like_encode():
    import pytest
    with pytest.raises(codec.CodecError, match="not a finite"):
        codec.packer(ids.ATTITUDE)(codec.DEFAULT_PROFILE, math.nan, 0.0, 0.0, 0.0)
    with pytest.raises(codec.CodecError, match="outside"):
        codec.packer(ids.WHEEL_SPEEDS)(codec.DEFAULT_PROFILE, 200.0, 0.0, 0.0, 0)
    with pytest.raises(codec.UnknownMessageError):
        codec.packer(0x123)


def test_link_batches_equal_per_message_sends():
    """The link's batch path and a bus that gets one can.Message per frame (python-can's
    virtual interface) carry the same frames in the same order; the link keeps the
    emulator's send times (python-can's virtual bus stamps its own wall-clock time)."""
    import can

    from rmp_can.link import make_link_pair
    from virtual_rmp.node import VirtualRMP

    def run(near, far):
        node = VirtualRMP(far, seed=3, faults=FaultConfig(drop_fraction=0.05))
        cmd = codec.encode(codec.make_velocity_command(0.6, 0.3))
        out = []
        for i in range(150):
            if i % 3 == 0:
                near.send(can.Message(arbitration_id=ids.COMMAND, data=cmd, is_extended_id=False))
            node.step(node.now_s + 0.01)
            while (m := near.recv(0)) is not None:
                out.append((m.arbitration_id, bytes(m.data), m.timestamp, m.is_extended_id))
        near.shutdown()
        far.shutdown()
        return out

    linked = run(*make_link_pair("cmp"))
    virtual = run(can.Bus(interface="virtual", channel="cmp-v"),
                  can.Bus(interface="virtual", channel="cmp-v"))
    assert len(linked) > 1300
    assert [f[:2] + f[3:] for f in linked] == [f[:2] + f[3:] for f in virtual]
    assert all(abs(f[2] * 100 - round(f[2] * 100)) < 1e-6 for f in linked)   # 10 ms cycles
