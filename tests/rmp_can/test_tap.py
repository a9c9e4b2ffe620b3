"""TapBus logs both directions with python-can's own Logger/LogReader formats."""

import can
import pytest

from rmp_can import codec
from rmp_can.link import make_link_pair
from rmp_can.messages import Command, WheelSpeeds
from rmp_can.tap import logging_bus


@pytest.mark.parametrize("suffix", [".log", ".blf", ".asc"])
def test_tap_logs_rx_and_tx(tmp_path, suffix):
    near, far = make_link_pair()
    path = str(tmp_path / f"run{suffix}")
    bus = logging_bus(near, path, owns_bus=True)
    cid, data = codec.encode_frame(WheelSpeeds(0.5, 0.5, 0.0, 7))
    far.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False, timestamp=1.0))
    got = bus.recv(0)
    assert got.arbitration_id == 0x402
    cid, data = codec.encode_frame(Command(166, 0))
    bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
    assert far.recv(0).data == data
    bus.shutdown()
    far.shutdown()
    frames = list(can.LogReader(path))
    assert [f.arbitration_id for f in frames] == [0x402, 0x413]
    assert bytes(frames[1].data) == data
