"""The in-process link bus is a real can.BusABC: delivery, filters, shutdown."""

import threading

import can
import pytest

from rmp_can.link import LinkBus, make_link_pair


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
    a.shutdown()
    b.shutdown()


def test_send_after_shutdown_raises():
    a, b = make_link_pair()
    a.shutdown()
    b.shutdown()
    with pytest.raises(can.CanOperationError):
        a.send(can.Message(arbitration_id=1))


def _cycle(n=3, base=0x400):
    return [(base + i, bytes([i] * 8)) for i in range(n)]


def test_batches_reach_recv_as_can_messages_in_order():
    a, b = make_link_pair()
    with a, b:
        a.send(can.Message(arbitration_id=0x413, data=bytes(8), is_extended_id=False))
        a.send_frames(_cycle(3), 1.25)
        a.send(can.Message(arbitration_id=0x412, data=bytes(8), is_extended_id=False))
        assert b.pending == 5
        got = [b.recv(0) for _ in range(5)]
        assert b.recv(0) is None and b.pending == 0
    assert [m.arbitration_id for m in got] == [0x413, 0x400, 0x401, 0x402, 0x412]
    for m in got[1:4]:
        assert isinstance(m, can.Message)
        assert m.timestamp == 1.25 and m.dlc == 8 and not m.is_extended_id
        assert not m.is_error_frame and not m.is_remote_frame
    assert bytes(got[2].data) == bytes([1] * 8)


def test_drain_gives_tuples_for_batches_and_messages_for_sends():
    a, b = make_link_pair()
    with a, b:
        err = can.Message(arbitration_id=0x40, is_error_frame=True, is_extended_id=True)
        a.send_frames(_cycle(2), 0.5)
        a.send(err)
        a.send_frames(_cycle(1, 0x680), 0.51)
        out = b.drain()
        assert out == [(0x400, bytes(8), 0.5), (0x401, bytes([1] * 8), 0.5), err,
                       (0x680, bytes(8), 0.51)]
        assert b.drain() == []


def test_drain_and_recv_share_one_queue_and_max_frames():
    a, b = make_link_pair()
    with a, b:
        a.send_frames(_cycle(4), 2.0)
        assert b.recv(0).arbitration_id == 0x400          # half-read batch
        assert [f[0] for f in b.drain(2)] == [0x401, 0x402]
        assert b.pending == 1
        assert b.recv(0).arbitration_id == 0x403


def test_filters_apply_to_batches_alike_on_both_paths():
    a, b = make_link_pair()
    with a, b:
        b.set_filters([{"can_id": 0x402, "can_mask": 0x7FF, "extended": False}])
        a.send_frames(_cycle(4), 0.0)
        assert [f[0] for f in b.drain()] == [0x402]
        a.send_frames(_cycle(4), 0.0)
        assert b.recv(0).arbitration_id == 0x402 and b.recv(0) is None
        b.set_filters([{"can_id": 0x402, "can_mask": 0x7FF, "extended": True}])
        a.send_frames(_cycle(4), 0.0)
        assert b.drain() == []


def test_receive_own_and_shutdown_for_batches():
    a = LinkBus("solo", receive_own_messages=True)
    a.send_frames(_cycle(2), 0.0)
    assert [f[0] for f in a.drain()] == [0x400, 0x401]
    a.shutdown()
    with pytest.raises(can.CanOperationError):
        a.send_frames(_cycle(1), 0.0)


def test_blocking_recv_wakes_on_a_batch():
    a, b = make_link_pair()
    got = []
    t = threading.Thread(target=lambda: got.append(b.recv(2.0)))
    t.start()
    a.send_frames(_cycle(1), 3.0)
    t.join(3)
    assert got and got[0].arbitration_id == 0x400 and got[0].timestamp == 3.0
    a.shutdown()
    b.shutdown()
