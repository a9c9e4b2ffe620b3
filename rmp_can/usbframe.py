"""The RMP's USB framing (docs/protocol.md §8): pure builders, parsers and a deframer.

Every USB message is 18 bytes carrying one CAN frame.

Host -> RMP::

    F0 55 CH 00 00 00 IDH IDL 00 D0..D7 CK      CH = 0x00 (what drivers send; LIB uses 1/2)

RMP -> host::

    F0 55 AB 00 ID[10:3] ID[2:0]<<5 00 00 00 D0..D7 CK      AB = 0xAA (channel A) / 0xBB (B)

``CK`` is the folded checksum of bytes 0-16 (:func:`checksum`). The fold makes it an
end-around-carry sum (mod 255), so it misses a byte changed between 0x00 and 0xFF and any
two errors that cancel; it catches every single-bit error. Bytes 3 and 5 (low bits)
to 8 of RMP -> host packets have no confirmed meaning; we send zeros and ignore them.

:class:`USBDeframer` finds packets in a byte stream that may hold garbage, arrive in
pieces of any size, or carry corrupted packets: it yields exactly the valid packets and
*counts* the rest (checksum errors, bytes skipped), never raises on stream content.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from rmp_can.errors import CodecError, FrameLengthError

PACKET_LEN = 18
START = 0xF0
STATUS_MARK = 0x55
CHANNEL_A = 0xAA
CHANNEL_B = 0xBB
HOST_CHANNEL_BYTES = frozenset({0x00, 0x01, 0x02})


def checksum(first17: bytes | bytearray | memoryview) -> int:
    """The RMP USB checksum of bytes 0..16: 16-bit sum, folded twice, two's complement."""
    acc = sum(first17[:17]) & 0xFFFF
    acc = (acc & 0xFF) + (acc >> 8)
    acc = (acc & 0xFF) + (acc >> 8)
    return (-acc) & 0xFF


def _check_frame(can_id: int, data: bytes | bytearray) -> None:
    if not 0 <= can_id <= 0x7FF:
        raise CodecError(f"CAN id 0x{can_id:X} is not an 11-bit id")
    if len(data) != 8:
        raise FrameLengthError(f"RMP USB packets carry 8 data bytes, got {len(data)}")


def build_host_packet(can_id: int, data: bytes | bytearray, channel: int = 0x00) -> bytes:
    """Host -> RMP packet for one CAN frame (commands 0x413, shutdown 0x412)."""
    _check_frame(can_id, data)
    if channel not in HOST_CHANNEL_BYTES:
        raise CodecError(f"host packet channel byte must be 0, 1 or 2, got {channel}")
    head = bytes((START, STATUS_MARK, channel, 0, 0, 0, can_id >> 8, can_id & 0xFF, 0))
    body = head + bytes(data)
    return body + bytes((checksum(body),))


def build_rmp_packet(can_id: int, data: bytes | bytearray, channel: int = CHANNEL_A) -> bytes:
    """RMP -> host packet (what the emulator sends): the 11-bit id packed in bytes 4-5."""
    _check_frame(can_id, data)
    if channel not in (CHANNEL_A, CHANNEL_B):
        raise CodecError(f"RMP packet channel must be 0xAA or 0xBB, got 0x{channel:02X}")
    head = bytes((START, STATUS_MARK, channel, 0, (can_id >> 3) & 0xFF, (can_id & 0x7) << 5,
                  0, 0, 0))
    body = head + bytes(data)
    return body + bytes((checksum(body),))


class USBFrame(NamedTuple):
    """One CAN frame recovered from a USB packet; ``channel`` is the raw channel byte."""

    channel: int
    can_id: int
    data: bytes


def _validate(packet: bytes | bytearray) -> None:
    if len(packet) != PACKET_LEN:
        raise FrameLengthError(f"RMP USB packets are {PACKET_LEN} bytes, got {len(packet)}")
    if packet[0] != START or packet[1] != STATUS_MARK:
        raise CodecError(f"bad packet header {packet[0]:02X} {packet[1]:02X}, want F0 55")
    if checksum(packet) != packet[17]:
        raise CodecError(f"bad checksum 0x{packet[17]:02X}, want 0x{checksum(packet):02X}")


def parse_rmp_packet(packet: bytes | bytearray) -> USBFrame:
    """Parse one RMP -> host packet; raises :class:`CodecError` if it is not valid."""
    _validate(packet)
    if packet[2] not in (CHANNEL_A, CHANNEL_B):
        raise CodecError(f"bad channel byte 0x{packet[2]:02X}, want 0xAA or 0xBB")
    can_id = (((packet[4] << 8) | packet[5]) >> 5) & 0x7FF
    return USBFrame(packet[2], can_id, bytes(packet[9:17]))


def parse_host_packet(packet: bytes | bytearray) -> USBFrame:
    """Parse one host -> RMP packet (what the emulator receives)."""
    _validate(packet)
    if packet[2] not in HOST_CHANNEL_BYTES:
        raise CodecError(f"bad host channel byte 0x{packet[2]:02X}")
    can_id = ((packet[6] << 8) | packet[7]) & 0x7FF
    return USBFrame(packet[2], can_id, bytes(packet[9:17]))


@dataclass
class DeframerStats:
    """What the deframer saw: valid packets, checksum failures and bytes skipped to resync."""

    packets: int = 0
    checksum_errors: int = 0
    garbage_bytes: int = 0


class USBDeframer:
    """Incremental, resynchronising parser of an RMP USB byte stream.

    ``direction="rmp_to_host"`` (the driver's side) or ``"host_to_rmp"`` (the emulator's).
    :meth:`feed` takes any number of bytes and returns the complete valid frames found.
    A packet-shaped run of bytes with a wrong checksum counts one checksum error and the
    search resumes at the next byte, so a real packet hidden behind garbage is still found.
    """

    def __init__(self, direction: str = "rmp_to_host") -> None:
        if direction not in ("rmp_to_host", "host_to_rmp"):
            raise ValueError(f"direction must be 'rmp_to_host' or 'host_to_rmp', not {direction!r}")
        self.direction = direction
        self._channels = (frozenset({CHANNEL_A, CHANNEL_B}) if direction == "rmp_to_host"
                          else HOST_CHANNEL_BYTES)
        self._buf = bytearray()
        self.stats = DeframerStats()

    def reset(self) -> None:
        """Drop any partial packet (e.g. after reopening the port)."""
        self._buf.clear()

    @property
    def pending(self) -> int:
        """Bytes held waiting for the rest of a packet."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> list[USBFrame]:
        buf = self._buf
        buf += data
        out: list[USBFrame] = []
        stats = self.stats
        channels = self._channels
        rmp = self.direction == "rmp_to_host"
        while True:
            i = buf.find(START)
            if i < 0:
                stats.garbage_bytes += len(buf)
                buf.clear()
                break
            if i:
                stats.garbage_bytes += i
                del buf[:i]
            n = len(buf)
            if n >= 2 and buf[1] != STATUS_MARK or n >= 3 and buf[2] not in channels:
                stats.garbage_bytes += 1
                del buf[:1]
                continue
            if n < PACKET_LEN:
                break
            if checksum(buf) != buf[17]:
                stats.checksum_errors += 1
                stats.garbage_bytes += 1
                del buf[:1]
                continue
            if rmp:
                can_id = (((buf[4] << 8) | buf[5]) >> 5) & 0x7FF
            else:
                can_id = ((buf[6] << 8) | buf[7]) & 0x7FF
            out.append(USBFrame(buf[2], can_id, bytes(buf[9:17])))
            stats.packets += 1
            del buf[:PACKET_LEN]
        return out
