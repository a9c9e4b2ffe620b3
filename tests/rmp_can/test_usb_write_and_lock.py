"""The rmp_usb plugin's port handling on a raw pty: one client at a time (pyserial's
``exclusive`` lock), and a write is an error only when bytes stay unsent past the timeout
(pyserial's own write() raised "Write timeout" after bytes had gone out)."""

import os

import can
import pytest

from rmp_can.usbframe import build_host_packet

CMD = can.Message(arbitration_id=0x413, data=bytes(8), is_extended_id=False)


def test_one_client_at_a_time(pty_pair):
    _, path = pty_pair
    first = can.Bus(interface="rmp_usb", channel=path)
    try:
        with pytest.raises(can.CanInitializationError, match="already in use"):
            can.Bus(interface="rmp_usb", channel=path)
        shared = can.Bus(interface="rmp_usb", channel=path, exclusive=False)  # asked for
        shared.shutdown()
    finally:
        first.shutdown()
    can.Bus(interface="rmp_usb", channel=path).shutdown()


def test_a_full_port_times_out_with_the_reason_and_recovers(pty_pair):
    master, path = pty_pair
    bus = can.Bus(interface="rmp_usb", channel=path, write_timeout_s=0.05)
    try:
        sent = 0
        with pytest.raises(can.CanOperationError, match="not accepted within 0.05 s"):
            for _ in range(100_000):   # nobody reads the master: the pty buffer fills up
                bus.send(CMD)
                sent += 1
        assert sent > 10
        os.set_blocking(master, False)
        drained = 0
        while True:                    # the RMP reads again
            try:
                chunk = os.read(master, 65536)
            except BlockingIOError:
                break
            if not chunk:
                break
            drained += len(chunk)
        assert drained >= 18 * sent
        bus.send(CMD)
        assert os.read(master, 64) == build_host_packet(0x413, bytes(8))
    finally:
        bus.shutdown()
