"""The in-process link bus is a real can.BusABC: delivery, filters, shutdown."""

import threading

import can
import pytest

from rmp_can.link import make_link_pair


def test_delivery_both_ways_and_filters():
    a, b = make_link_pair()
    with a, b:
        a.send(can.Message(arbitration_id=0x413, data=bytes(8), is_extended_id=False))
        assert b.recv(0).arbitration_id == 0x413
        assert b.recv(0) is None and a.recv(0) is None
        b.set_filters([{"can_id": 0x400, "can_mask": 0x7F8}])
        b.send(can.Message(arbitration_id=0x402, data=bytes(8), is_extended_id=False))
        a.send(can.Message(arbitration_id=0x680, data=bytes(8), is_extended_id=False))
        a.send(can.Message(arbitration_id=0x401, data=bytes(8), is_extended_id=False))
        assert a.recv(0).arbitration_id == 0x402
        assert b.recv(0).arbitration_id == 0x401


def test_blocking_recv_wakes_on_send():
    a, b = make_link_pair()
    got = []
    t = threading.Thread(target=lambda: got.append(b.recv(2.0)))
    t.start()
    a.send(can.Message(arbitration_id=0x401, data=bytes(8), is_extended_id=False))
    t.join(3)
    assert got and got[0].arbitration_id == 0x401
    a.shutdown(); b.shutdown()


def test_send_after_shutdown_raises():
    a, b = make_link_pair()
    a.shutdown(); b.shutdown()
    with pytest.raises(can.CanOperationError):
        a.send(can.Message(arbitration_id=1))
