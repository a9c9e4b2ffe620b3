"""The status cycle: 100 Hz, the captured ID order, the servo-frame counter, 0x407 echo."""

import os
import select
import time
from itertools import pairwise

from rmp_can import codec, ids, usbframe
from rmp_can.messages import Command, Header
from virtual_rmp.node import VirtualRMP
from virtual_rmp.serve import PtyPort


def test_cycle_order_rate_and_counter(host):
    host.node.step(1.0)
    frames = host.drain()
    order = list(ids.STATUS_CYCLE_ORDER)
    assert len(frames) == 100 * len(order)
    for i in range(100):
        cyc = frames[i * len(order):(i + 1) * len(order)]
        assert [m.arbitration_id for m in cyc] == order
        assert {m.timestamp for m in cyc} == {round(0.01 * (i + 1), 9)} or \
            all(abs(m.timestamp - 0.01 * (i + 1)) < 1e-9 for m in cyc)
        assert all(m.dlc == 8 and not m.is_extended_id for m in cyc)
        ws = codec.decode_message(cyc[4])
        assert ws.servo_frames == i + 1
    # header slot 3 counts by 2 per frame, as in the capture
    h = [codec.decode_message(m) for m in frames if m.arbitration_id == ids.HEADER]
    assert all(isinstance(x, Header) and x.build_id == 0x07F0 for x in h)
    assert [x.words[2] for x in h[:3]] == [0x0425, 0x0427, 0x0429]


def test_cycle_completes_with_0x407_at_10ms_spacing(host):
    host.node.step(0.105)
    closes = [m.timestamp for m in host.drain() if m.arbitration_id == ids.COMMAND_ECHO]
    assert len(closes) == 10
    assert all(abs(b - a - 0.01) < 1e-9 for a, b in pairwise(closes))
    assert abs(host.node.now_s - 0.105) < 1e-9


def test_step_in_odd_increments_gives_same_frames(host_factory):
    a, b = host_factory(), host_factory()
    a.node.step(0.5)
    t = 0.0
    while t < 0.5:
        t = min(t + 0.0037, 0.5)
        b.node.step(t)
    fa, fb = a.drain(), b.drain()
    assert [(m.arbitration_id, bytes(m.data), m.timestamp) for m in fa] == \
        [(m.arbitration_id, bytes(m.data), m.timestamp) for m in fb]


def test_servo_frames_wrap(host):
    host.node.firmware.servo_frames = 0xFFFE
    host.node.step(0.03)
    got = [codec.decode_message(m).servo_frames for m in host.drain()
           if m.arbitration_id == ids.WHEEL_SPEEDS]
    assert got == [0xFFFF, 0, 1]


def test_0x407_echoes_last_command_as_received(host):
    host.send(Command(500, -300))
    host.send_raw(ids.COMMAND, bytes.fromhex("7FFF800000000000"))   # out of range: saturated
    host.node.step(0.01)
    host.drain()
    echo = host.latest[ids.COMMAND_ECHO]
    assert (echo.velocity_counts, echo.turn_counts) == (0x7FFF, -0x8000)
    host.send(Command(166, 20))
    host.node.step(0.02)
    host.drain()
    assert (host.latest[ids.COMMAND_ECHO].velocity_counts,
            host.latest[ids.COMMAND_ECHO].turn_counts) == (166, 20)


def _read_exactly(fd: int, n: int, timeout_s: float = 5.0) -> bytes:
    """pty transfers are asynchronous in the kernel: wait for the bytes to arrive."""
    buf = b""
    deadline = time.monotonic() + timeout_s
    while len(buf) < n and time.monotonic() < deadline:
        if select.select([fd], [], [], 0.05)[0]:
            buf += os.read(fd, 65536)
    return buf


def test_usb_pty_sends_each_frame_twice_without_0x688():
    port = PtyPort()
    try:
        node = VirtualRMP(port)
        node.step(0.02)
        order = [i for i in ids.STATUS_CYCLE_ORDER if i != ids.UI_HEARTBEAT]
        expect = [(ch, i) for i in order for ch in (0xAA, 0xBB)] * 2
        fd = os.open(port.slave_name, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            data = _read_exactly(fd, 18 * len(expect))
            # a host packet in through the pty reaches the firmware
            os.write(fd, usbframe.build_host_packet(ids.COMMAND,
                                                    codec.encode(Command(166, 0))))
            deadline = time.monotonic() + 5.0
            while node.firmware.commands_received == 0 and time.monotonic() < deadline:
                node.step(node.now_s + 0.01)
                time.sleep(0.005)
        finally:
            os.close(fd)
        d = usbframe.USBDeframer("rmp_to_host")
        got = d.feed(data)
        assert [(f.channel, f.can_id) for f in got] == expect
        assert d.stats.checksum_errors == 0
        assert node.firmware.last_command == Command(166, 0)
        node.close()
    finally:
        port.close()


def test_the_emulator_sets_the_same_bits(host_factory):
    h = host_factory()
    h.run(0.2, 0.0)
    cu = h.latest[ids.CU_STATUS]
    assert cu.motors_enabled and not cu.estop_open and "balance_mode" in cu.flags
    h.node.update_faults({"estop": True})
    h.run(0.1, 0.0)
    cu = h.latest[ids.CU_STATUS]
    assert cu.estop_open and not cu.motors_enabled
    assert cu.status_word_2 & 0x0202 == 0x0202
