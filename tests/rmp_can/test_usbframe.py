"""USB framing: the worked vectors of docs/protocol.md §8.4 and a resynchronising deframer."""

import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rmp_can import codec
from rmp_can.errors import CodecError, FrameLengthError
from rmp_can.messages import Command, Shutdown
from rmp_can.usbframe import (
    CHANNEL_A,
    CHANNEL_B,
    USBDeframer,
    build_host_packet,
    build_rmp_packet,
    checksum,
    parse_host_packet,
    parse_rmp_packet,
)

VECTORS = {
    "zero": (Command(0, 0), "F0 55 00 00 00 00 04 13 00 00 00 00 00 00 00 00 00 A3"),
    "shutdown": (Shutdown(), "F0 55 00 00 00 00 04 12 00 00 00 00 00 00 00 00 00 A4"),
    "half_mps": (Command(166, 0), "F0 55 00 00 00 00 04 13 00 00 A6 00 00 00 00 00 00 FC"),
    "reset_all": (Command(0, 0, 0x32, 0x0F), "F0 55 00 00 00 00 04 13 00 00 00 00 00 00 32 00 0F 62"),
}


@pytest.mark.parametrize("name", sorted(VECTORS))
def test_worked_vectors(name):
    msg, hexstr = VECTORS[name]
    can_id, data = codec.encode_frame(msg)
    packet = build_host_packet(can_id, data)
    assert packet == bytes.fromhex(hexstr)
    assert parse_host_packet(packet) == (0, can_id, data)


def test_half_mps_builder_gives_the_vector():
    cmd = codec.make_velocity_command(0.5, 0.0)
    assert build_host_packet(0x413, codec.encode(cmd)).hex().upper().endswith("FC")


def test_receive_side_id_packing():
    p = build_rmp_packet(0x401, bytes(8))
    assert p[4] == 0x80 and p[5] & 0xE0 == 0x20
    assert parse_rmp_packet(p).can_id == 0x401


@given(st.integers(0, 0x7FF), st.binary(min_size=8, max_size=8), st.sampled_from([CHANNEL_A, CHANNEL_B]))
def test_rmp_packet_round_trip(can_id, data, ch):
    p = build_rmp_packet(can_id, data, ch)
    assert len(p) == 18 and checksum(p) == p[17]
    assert parse_rmp_packet(p) == (ch, can_id, data)


def test_parse_rejects_bad_packets():
    p = bytearray(build_rmp_packet(0x402, bytes(8)))
    with pytest.raises(FrameLengthError):
        parse_rmp_packet(p[:17])
    p[10] ^= 0x01
    with pytest.raises(CodecError, match="checksum"):
        parse_rmp_packet(p)
    with pytest.raises(CodecError):
        build_host_packet(0x800, bytes(8))
    with pytest.raises(FrameLengthError):
        build_host_packet(0x413, bytes(7))


def _stream(seed, n=200):
    """Valid packets interleaved with garbage and corrupted packets; returns the bytes,
    the expected frames and the number of corrupted packets."""
    rng = random.Random(seed)
    out, expected, corrupted = bytearray(), [], 0
    for _ in range(n):
        r = rng.random()
        can_id = rng.choice([0x400, 0x401, 0x402, 0x403, 0x404, 0x405, 0x406, 0x407, 0x680])
        data = bytes(rng.getrandbits(8) for _ in range(8))
        pkt = bytearray(build_rmp_packet(can_id, data, rng.choice([CHANNEL_A, CHANNEL_B])))
        if r < 0.15:
            # garbage without a start byte, so it cannot hide a packet
            out += bytes(rng.choice([b for b in range(256) if b != 0xF0]) for _ in range(rng.randint(1, 30)))
        elif r < 0.25:
            pkt[rng.randint(3, 16)] ^= 1 << rng.randint(0, 7)  # a flipped bit: checksum error
            out += pkt
            corrupted += 1
            continue
        out += pkt
        expected.append((pkt[2], can_id, data))
    return bytes(out), expected, corrupted


@pytest.mark.parametrize("seed", range(8))
def test_deframer_finds_exactly_the_valid_frames_in_split_reads(seed):
    data, expected, corrupted = _stream(seed)
    rng = random.Random(seed + 100)
    d = USBDeframer()
    got, i = [], 0
    while i < len(data):
        k = rng.randint(1, 40)
        got += d.feed(data[i:i + k])
        i += k
    assert got == expected
    assert d.stats.packets == len(expected)
    assert d.stats.checksum_errors >= corrupted  # each corrupted packet counts at least once
    assert d.pending < 18


def test_deframer_counts_checksum_errors_and_garbage():
    good = build_rmp_packet(0x401, bytes(range(8)))
    bad = bytearray(good)
    bad[17] ^= 0x01
    d = USBDeframer()
    frames = d.feed(b"\x00\x11\x22" + bytes(bad) + good)
    assert [f.can_id for f in frames] == [0x401]
    assert d.stats.checksum_errors == 1
    assert d.stats.garbage_bytes == 3 + 18


def test_host_direction_deframer():
    pkts = b"".join(build_host_packet(*codec.encode_frame(Command(i, -i))) for i in range(5))
    d = USBDeframer("host_to_rmp")
    frames = d.feed(b"\xf0\x55" + pkts)  # a truncated header first
    assert [codec.decode(f.can_id, f.data).velocity_counts for f in frames] == list(range(5))


@given(st.binary(max_size=400))
def test_deframer_never_raises_on_arbitrary_bytes(blob):
    d = USBDeframer()
    for f in d.feed(blob):
        assert 0 <= f.can_id <= 0x7FF and len(f.data) == 8


def test_checksum_is_blind_to_00_ff_swaps():
    """The folded sum is an end-around-carry (mod 255) sum: a byte changed between 0x00 and
    0xFF keeps the checksum. A property of the RMP protocol we cannot fix, only know about
    (the driver therefore also checks decoded values for plausibility)."""
    p = bytearray(build_rmp_packet(0x402, bytes(8)))
    p[10] = 0xFF
    assert checksum(p) == p[17]
