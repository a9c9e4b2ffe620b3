"""The rmp_usb python-can plugin over a real pseudo-terminal (os.openpty, raw mode)."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import can
import pytest

from rmp_can import usb_bus
from rmp_can.usb_bus import RMPUSBBus
from rmp_can.usbframe import CHANNEL_A, build_rmp_packet


def read_exactly(fd: int, n: int, timeout_s: float = 5.0) -> bytes:
    out = b""
    end = time.monotonic() + timeout_s
    while len(out) < n:
        left = end - time.monotonic()
        assert left > 0, f"only {len(out)} of {n} bytes arrived"
        r, _, _ = select.select([fd], [], [], left)
        if r:
            out += os.read(fd, n - len(out))
    return out


def recv_all(bus: can.BusABC, n: int, timeout_s: float = 5.0) -> list[can.Message]:
    out = []
    end = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < end:
        msg = bus.recv(0.2)
        if msg is not None:
            out.append(msg)
    return out


def test_packets_arrive_as_11bit_messages_and_b_copies_are_dropped(pty_pair, cycle, usb_stream):
    master, path = pty_pair
    frames = cycle(6356, left_mps=0.036, right_mps=-0.042)
    with RMPUSBBus(path) as bus:
        os.write(master, usb_stream(frames))  # each frame as A then B
        got = recv_all(bus, len(frames))
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == frames
        assert all(not m.is_extended_id and m.dlc == 8 and m.channel == "A" for m in got)
        assert bus.recv(0) is None
        st = bus.stats
        assert st.packets == 2 * len(frames)
        assert st.channel_b_dropped == len(frames)
        assert st.checksum_errors == 0 and st.garbage_bytes == 0


def test_keep_channel_b_delivers_both_copies(pty_pair, cycle, usb_stream):
    master, path = pty_pair
    frames = cycle(1)[:3]
    with RMPUSBBus(path, keep_channel_b=True) as bus:
        os.write(master, usb_stream(frames))
        got = recv_all(bus, 6)
        assert [m.channel for m in got] == ["A", "B"] * 3
        assert [m.arbitration_id for m in got[::2]] == [i for i, _ in frames]
        assert bus.stats.channel_b_dropped == 0


def test_noise_and_bad_checksums_are_counted_and_resynced(pty_pair):
    master, path = pty_pair
    good = build_rmp_packet(0x401, bytes.fromhex("FFF9000FFFFF0009"), CHANNEL_A)
    bad = bytearray(build_rmp_packet(0x402, bytes(8), CHANNEL_A))
    bad[17] ^= 0x01
    noise = b"\x00\x13\xf0\x00garbage\xf0\x55"
    with RMPUSBBus(path) as bus:
        os.write(master, noise + bytes(bad) + good + b"\xff\xfe" + good)
        got = recv_all(bus, 2)
        assert [m.arbitration_id for m in got] == [0x401, 0x401]
        assert bytes(got[0].data) == bytes.fromhex("FFF9000FFFFF0009")
        st = bus.stats
        assert st.checksum_errors >= 1
        assert st.garbage_bytes >= len(noise)
        assert st.packets == 2


def test_send_writes_exactly_the_host_packet(pty_pair):
    master, path = pty_pair
    with RMPUSBBus(path) as bus:
        bus.send(can.Message(arbitration_id=0x413, data=bytes(8), is_extended_id=False))
        assert read_exactly(master, 18) == bytes.fromhex(
            "F0 55 00 00 00 00 04 13 00 00 00 00 00 00 00 00 00 A3")
        reset_all = bytes.fromhex("000000000032000F")
        bus.send(can.Message(arbitration_id=0x413, data=reset_all, is_extended_id=False))
        assert read_exactly(master, 18) == bytes.fromhex(
            "F0 55 00 00 00 00 04 13 00 00 00 00 00 00 32 00 0F 62")
        r, _, _ = select.select([master], [], [], 0.05)
        assert not r, "send wrote more than one packet"
        assert bus.stats.bytes_written == 36


def test_send_refuses_frames_the_port_cannot_carry(pty_pair):
    _, path = pty_pair
    with RMPUSBBus(path) as bus:
        with pytest.raises(can.CanOperationError):
            bus.send(can.Message(arbitration_id=0x413, data=bytes(4), is_extended_id=False))
        with pytest.raises(can.CanOperationError):
            bus.send(can.Message(arbitration_id=0x413, data=bytes(8), is_extended_id=True))


def test_filters_apply_and_do_not_end_a_nonblocking_recv(pty_pair, cycle, usb_stream):
    master, path = pty_pair
    frames = cycle(7)
    with RMPUSBBus(path, can_filters=[{"can_id": 0x404, "can_mask": 0x7FF}]) as bus:
        os.write(master, usb_stream(frames))
        got = recv_all(bus, 1)
        assert [m.arbitration_id for m in got] == [0x404]
        assert bus.stats.filtered == len(frames) - 1


def test_shutdown_is_idempotent_and_recv_after_it_fails(pty_pair):
    _, path = pty_pair
    bus = RMPUSBBus(path)
    bus.shutdown()
    bus.shutdown()
    with pytest.raises(can.CanOperationError):
        bus.recv(0)
    with pytest.raises(can.CanOperationError):
        bus.send(can.Message(arbitration_id=0x413, data=bytes(8), is_extended_id=False))


def test_serial_failure_surfaces_as_can_operation_error():
    master, slave = os.openpty()
    path = os.ttyname(slave)
    bus = RMPUSBBus(path)
    try:
        os.close(slave)
        os.close(master)  # the far side hangs up: reads now fail with EIO
        with pytest.raises(can.CanOperationError) as info:
            for _ in range(50):
                bus.recv(0.05)
        assert info.value.__cause__ is not None
    finally:
        bus.shutdown()


def test_open_failure_is_a_can_initialization_error(tmp_path):
    with pytest.raises(can.CanInitializationError) as info:
        RMPUSBBus(str(tmp_path / "no-such-tty"))
    assert info.value.__cause__ is not None
    with pytest.raises(can.CanInitializationError):
        RMPUSBBus(None)


def test_entry_point_and_pyserial_url():
    bus = can.Bus(interface="rmp_usb", channel="loop://", bitrate=500000)
    try:
        assert isinstance(bus, RMPUSBBus)
        assert bus.recv(0) is None
        # loop:// echoes our host packet, which is not an RMP->host packet: counted as garbage
        bus.send(can.Message(arbitration_id=0x412, data=bytes(8), is_extended_id=False))
        assert bus.recv(0.05) is None
        assert bus.stats.garbage_bytes > 0
    finally:
        bus.shutdown()


#: Liveness guard for the subprocess tests (wall clock): this long without progress is a hang.
HANG_S = 600.0


def test_detect_available_configs_lists_only_rmp_ftdi_ports(monkeypatch):
    ports = [SimpleNamespace(device="/dev/ttyUSB0", vid=0x0403, pid=0xE729),
             SimpleNamespace(device="/dev/ttyUSB1", vid=0x0403, pid=0x6001),
             SimpleNamespace(device="/dev/ttyS0", vid=None, pid=None)]
    from serial.tools import list_ports
    monkeypatch.setattr(list_ports, "comports", lambda: ports)
    assert usb_bus.RMPUSBBus._detect_available_configs() == [
        {"interface": "rmp_usb", "channel": "/dev/ttyUSB0"}]


def test_python_can_logger_records_frames_from_the_pty(pty_pair, tmp_path, cycle_player):
    """`python -m can.logger -i rmp_usb -c <pty> -f run.log`, python-can's own tool."""
    master, path = pty_pair
    log_file = tmp_path / "run.log"
    proc = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "rmp_usb", "-c", path,
                             "-f", str(log_file)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        with cycle_player(master):
            # until the logger has written frames, however slowly the machine starts it (the
            # timeouts are hang guards, not a speed claim)
            hang = time.monotonic() + HANG_S
            while not (log_file.exists() and log_file.stat().st_size > 2000):
                assert proc.poll() is None, proc.communicate()[1].decode()
                assert time.monotonic() < hang, "can.logger wrote nothing: hung"
                time.sleep(0.05)
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=HANG_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert b"RMPUSBBus" in out, err.decode()
    lines = log_file.read_text().splitlines()
    ids = {line.split()[2].split("#")[0] for line in lines if line.startswith("(")}
    assert {"400", "401", "402", "403", "404", "405", "406", "407", "680"} <= ids
    assert all(line.split()[1] == "A" for line in lines if line.startswith("("))


def test_a_complete_write_is_not_a_failure_however_long_it_took(pty_pair, monkeypatch):
    """Regression (fault campaign, on a loaded machine): pyserial's write raised "Write
    timeout" after a complete write when the thread had been descheduled for longer than
    the write timeout, so a command the robot did receive looked failed. Time here jumps
    0.5 s at every look (pyserial's Timeout clock): the packet is still sent, once."""
    import serial.serialutil

    t = [0.0]

    def jumpy() -> float:
        t[0] += 0.5
        return t[0]
    monkeypatch.setattr(serial.serialutil.Timeout, "TIME", staticmethod(jumpy))
    master, path = pty_pair
    with RMPUSBBus(path) as bus:
        bus.send(can.Message(arbitration_id=0x413, data=bytes(8), is_extended_id=False))
        assert read_exactly(master, 18) == bytes.fromhex(
            "F0 55 00 00 00 00 04 13 00 00 00 00 00 00 00 00 00 A3")
        assert bus.stats.bytes_written == 18


class TtyLikeSerial:
    """A hand-written stand-in for a tty after a stall of its reader: ``backlog`` bytes are
    queued, but the reader sees at most the line discipline's 4095 bytes at a time, and the
    kernel refills that buffer only while the reader waits on the descriptor
    (:meth:`waited`, called by the test's ``select``)."""

    def __init__(self, backlog: bytes) -> None:
        self.queued = bytearray(backlog)
        self.visible = min(4095, len(self.queued))
        self.write_timeout = 0.1

    def waited(self) -> None:
        self.visible = min(4095, len(self.queued))      # the kernel pushes the next piece

    @property
    def in_waiting(self) -> int:
        return self.visible

    def read(self, n: int) -> bytes:
        n = min(n, self.visible)
        out = bytes(self.queued[:n])
        del self.queued[:n]
        self.visible -= n
        return out

    def fileno(self) -> int:
        return 99

    def close(self) -> None:
        pass


def test_a_backlog_behind_a_full_tty_buffer_is_read_in_the_same_poll(pty_pair, cycle,
                                                                     monkeypatch):
    """Regression (fault campaign, pty): after a 200 ms stall of the host the tty held 4 KB
    (the oldest ~12 cycles) and the rest waited in the kernel; the drain stopped at the
    first 4 KB, so the host judged the robot by data 110 ms old and latched a stale stop
    for its own pause. The whole backlog is read in one drain now, newest frame included."""
    _master, path = pty_pair
    frames = [f for k in range(60) for f in cycle(k + 1)]          # 0.6 s, ~19 KB with B
    stream = b"".join(build_rmp_packet(i, d, CHANNEL_A) + build_rmp_packet(i, d, 0xBB)
                      for i, d in frames)
    tty = TtyLikeSerial(stream)

    def waiting_select(r, w, x, timeout):
        tty.waited()
        return (r, [], [])
    monkeypatch.setattr(usb_bus.select, "select", waiting_select)
    with RMPUSBBus(path) as bus:
        real = bus._serial
        bus._serial = tty
        try:
            got = []
            while (msg := bus.recv(0)) is not None:                # one non-blocking drain
                got.append(msg)
        finally:
            bus._serial.close()
            bus._serial = real
    assert len(got) == len(frames)
    assert bytes(got[-1].data) == frames[-1][1]
