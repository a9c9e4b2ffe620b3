"""Fuzz the byte-facing parsers: the codec (``rmp_can.codec.decode`` / ``encode``), the USB
deframer (``rmp_can.usbframe.USBDeframer.feed``) and the candump-line parser
(``rmp_can.candump.parse_line``).

    .venv/bin/python -m tools.fuzz                         # 1,000,000 inputs (make fuzz)
    .venv/bin/python -m tools.fuzz --iterations 200000 --engine random --seed 3
    .venv/bin/python -m tools.fuzz --engine atheris        # coverage-guided (pip install atheris)

Each target takes raw bytes and checks: no exception escapes other than the package's own
(``rmp_can.errors.RMPError`` subclasses), and what is accepted is consistent (a decoded
payload encodes back to the same bytes; the deframer yields only well-formed frames and
counts every byte; a parsed candump line is a classic CAN frame that prints back to an
equivalent line). A property failure raises ``AssertionError``; anything else that escapes
is a bug too. ``--engine random`` (default without atheris) mixes random bytes with mutated
valid inputs from a seeded RNG; ``--engine atheris`` runs libFuzzer over the same targets.
The suite runs these targets with hypothesis (tests/faults/test_fuzz_parsers.py).
"""

from __future__ import annotations

import argparse
import json
import math
import random
import struct
import sys
import time
from collections.abc import Callable, Sequence

from rmp_can import codec, messages, usbframe
from rmp_can.candump import CandumpFrame, format_log_line, parse_line
from rmp_can.errors import RMPError

_IDS = sorted(codec.KNOWN_IDS)
_MESSAGE_TYPES = (messages.Header, messages.Attitude, messages.WheelSpeeds,
                  messages.WheelDisplacement, messages.BodyDisplacement, messages.MotorTorque,
                  messages.Power, messages.CommandEcho, messages.CUStatus,
                  messages.UIHeartbeat, messages.Shutdown, messages.Command)
_STRINGS = ("disabled", "tractor", "balance", "power_down", "light", "tall", "heavy", "", "x")


class _Bytes:
    """Reads typed values off a byte string (zeros once it runs out)."""

    def __init__(self, data: bytes) -> None:
        self.data, self.i = data, 0

    def take(self, n: int) -> bytes:
        out = self.data[self.i:self.i + n]
        self.i += n
        return out + bytes(n - len(out))

    def u8(self) -> int:
        return self.take(1)[0]

    def u16(self) -> int:
        return struct.unpack(">H", self.take(2))[0]

    def rest(self) -> bytes:
        out = self.data[self.i:]
        self.i = len(self.data)
        return out

    def integer(self) -> int:
        kind = self.u8() % 3
        if kind == 0:
            return struct.unpack(">h", self.take(2))[0]
        if kind == 1:
            return struct.unpack(">q", self.take(8))[0]
        return self.u16()

    def number(self) -> float | int:
        kind = self.u8() % 6
        if kind == 0:
            return struct.unpack(">d", self.take(8))[0]         # any double: NaN, inf, huge
        if kind == 1:
            return struct.unpack(">h", self.take(2))[0] / 100.0
        if kind == 2:
            return struct.unpack(">i", self.take(4))[0]
        if kind == 3:
            return (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e308)[self.u8() % 6]
        if kind == 4:
            return struct.unpack(">q", self.take(8))[0]
        return self.u16()


# --- targets -------------------------------------------------------------------------------


def target_decode(data: bytes) -> None:
    """``decode(id, payload)``: RMPError or a message that encodes back to the payload."""
    b = _Bytes(data)
    sel = b.u8()
    can_id = _IDS[sel % len(_IDS)] if sel < 200 else (b.u16() if sel < 250 else -b.u16())
    payload = b.take(8) if b.u8() < 220 else b.rest()
    strict = b.u8() % 4 != 0
    try:
        msg = codec.decode(can_id, payload, strict=strict)
    except RMPError:
        return
    assert len(payload) == 8 and can_id in codec.KNOWN_IDS
    if strict or not isinstance(msg, messages.Command):
        assert codec.encode(msg) == payload, (hex(can_id), payload.hex(), msg)


def target_encode(data: bytes) -> None:
    """``encode(message)`` of messages with arbitrary field values: CodecError or bytes that
    decode to a message encoding to the same bytes."""
    b = _Bytes(data)
    cls = _MESSAGE_TYPES[b.u8() % len(_MESSAGE_TYPES)]
    values = []
    for name in cls.__dataclass_fields__:
        if name in ("mode", "gain_schedule"):
            values.append(_STRINGS[b.u8() % len(_STRINGS)])
        elif name.startswith("words"):
            n = {messages.Header: 3, messages.MotorTorque: 2, messages.CommandEcho: 2}.get(cls, 4)
            n = n if b.u8() < 230 else b.u8() % 6
            values.append(tuple(b.integer() if b.u8() < 200 else b.u16()
                                for _ in range(n)) if b.u8() < 250 else "bad")
        else:
            v = b.number()
            values.append(v if b.u8() < 200 or not isinstance(v, float) or not math.isfinite(v)
                          else int(v))
    try:
        msg = cls(*values)
    except (TypeError, ValueError, OverflowError):
        return
    try:
        payload = codec.encode(msg)
    except RMPError:
        return
    except (TypeError, OverflowError, ValueError) as exc:     # only ours may escape
        raise AssertionError(f"encode({msg!r}) raised {type(exc).__name__}: {exc}") from exc
    assert isinstance(payload, bytes) and len(payload) == 8
    try:
        again = codec.decode(cls.CAN_ID, payload, strict=False)
    except RMPError as exc:
        raise AssertionError(f"encode({msg!r}) gave {payload.hex()}, which decode refuses: "
                             f"{exc}") from exc
    if not isinstance(again, messages.Command):
        assert codec.encode(again) == payload


def target_deframer(data: bytes) -> None:
    """``USBDeframer.feed`` in random pieces: never raises; every byte is accounted for; the
    frames it yields are well-formed; a valid packet after garbage without 0xF0 is found."""
    b = _Bytes(data)
    direction = "rmp_to_host" if b.u8() % 2 else "host_to_rmp"
    d = usbframe.USBDeframer(direction)
    stream = b.rest()
    plant = None
    if stream and stream[0] % 3 == 0:          # plant one valid packet in garbage
        garbage = bytes(x for x in stream[1:] if x != usbframe.START)
        can_id = _IDS[stream[0] % len(_IDS)]
        body = (stream[1:9] + bytes(8))[:8]
        pkt = (usbframe.build_rmp_packet(can_id, body, usbframe.CHANNEL_B)
               if direction == "rmp_to_host" else usbframe.build_host_packet(can_id, body))
        cut = len(garbage) // 2
        stream = garbage[:cut] + pkt + garbage[cut:]
        plant = (can_id, body)
    frames = []
    i = 0
    rng = random.Random(len(stream))
    while i < len(stream):
        n = rng.randint(1, 40)
        frames += d.feed(stream[i:i + n])
        i += n
    s = d.stats
    assert s.packets == len(frames)
    assert s.packets * usbframe.PACKET_LEN + s.garbage_bytes + d.pending == len(stream)
    assert d.pending < usbframe.PACKET_LEN
    for f in frames:
        assert 0 <= f.can_id <= 0x7FF and len(f.data) == 8
    if plant is not None:
        assert any((f.can_id, f.data) == plant for f in frames), "planted packet not found"


def target_candump(data: bytes) -> None:
    """``parse_line`` of arbitrary text: CandumpParseError or a classic CAN frame that
    prints back (log form) to a line parsing to the same frame."""
    b = _Bytes(data)
    mode = b.u8() % 4
    raw = b.rest()
    if mode == 0:
        text = raw.decode("latin-1")
    elif mode == 1:
        text = raw.decode("utf-8", "replace")
    else:   # mutate a valid line so the fuzzer gets past the regex often
        base = (format_log_line(1700000000.0 + (raw[:1] or b"\0")[0], "can0", 0x401,
                                bytes(raw[1:9].ljust(8, b"\0")))
                if mode == 2 else "  can0  401   [8]  00 07 00 02 00 02 00 08")
        chars = list(base)
        for k in range(0, len(raw) - 1, 2):
            pos = raw[k] % (len(chars) + 1)
            c = chr(raw[k + 1] % 128)
            if raw[k + 1] & 0x80:
                chars.insert(pos, c)
            elif pos < len(chars):
                chars[pos] = c
        text = "".join(chars)
    try:
        f = parse_line(text)
    except RMPError:
        return
    assert isinstance(f, CandumpFrame)
    assert len(f.data) <= 8
    assert 0 <= f.can_id <= (0x1FFFFFFF if f.is_extended else 0x7FF)
    assert f.timestamp is None or math.isfinite(f.timestamp)
    if not f.is_extended and not f.is_remote and f.timestamp is not None \
            and f.timestamp < 1e15:
        again = parse_line(format_log_line(f.timestamp, "can0", f.can_id, f.data))
        assert (again.can_id, again.data) == (f.can_id, f.data)


TARGETS: dict[str, Callable[[bytes], None]] = {
    "decode": target_decode,
    "encode": target_encode,
    "deframer": target_deframer,
    "candump": target_candump,
}


def dispatch(data: bytes) -> None:
    """One input for all targets: the first byte picks the target."""
    if not data:
        return
    names = list(TARGETS)
    TARGETS[names[data[0] % len(names)]](data[1:])


# --- engines -------------------------------------------------------------------------------


def _seeds() -> list[bytes]:
    """Valid inputs to mutate: real payloads, packets and lines."""
    from rmp_can.messages import Attitude, Command, Power, WheelSpeeds
    out = [codec.encode(Attitude(0.01, -0.02, 0.0, 0.1)),
           codec.encode(WheelSpeeds(0.5, 0.4, 0.1, 77)),
           codec.encode(Power("balance", "light", 9.3, 76.0)), codec.encode(Command(166, -20))]
    pk = [usbframe.build_rmp_packet(0x401, out[0]), usbframe.build_host_packet(0x413, out[3])]
    return out + pk + [format_log_line(1.5, "can0", 0x402, out[1]).encode()]


def run_random(iterations: int, seed: int) -> dict[str, int]:
    rng = random.Random(seed)
    seeds = _seeds()
    names = list(TARGETS)
    counts = dict.fromkeys(names, 0)
    for k in range(iterations):
        name = names[k % len(names)]
        r = rng.random()
        if r < 0.5:
            data = rng.randbytes(rng.randint(0, 64))
        else:                                   # mutate a valid input
            buf = bytearray(rng.choice(seeds))
            for _ in range(rng.randint(1, 4)):
                op = rng.random()
                pos = rng.randint(0, len(buf))
                if op < 0.5 and buf:
                    buf[min(pos, len(buf) - 1)] = rng.randrange(256)
                elif op < 0.8:
                    buf[pos:pos] = rng.randbytes(rng.randint(1, 4))
                else:
                    del buf[pos:pos + rng.randint(1, 4)]
            data = bytes((rng.randrange(256),)) + bytes(buf)
        try:
            TARGETS[name](data)
        except Exception:
            sys.stderr.write(f"fuzz: target {name} failed on input {data.hex()}\n")
            raise
        counts[name] += 1
    return counts


def run_atheris(iterations: int, seed: int) -> None:  # pragma: no cover - exits the process
    """libFuzzer over :func:`dispatch`; it prints its own summary ("Done N runs in T s") and
    exits the process (non-zero, with the input saved as crash-*, on a failure)."""
    import atheris

    atheris.instrument_all()
    atheris.Setup([sys.argv[0], f"-runs={iterations}", f"-seed={seed}", "-max_len=256"],
                  dispatch)
    atheris.Fuzz()


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=1_000_000, help="inputs in total")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--engine", choices=("auto", "random", "atheris"), default="auto",
                    help="auto: atheris if installed, else random")
    args = ap.parse_args(argv)
    if args.iterations < 1:
        ap.error("--iterations must be >= 1")
    engine = args.engine
    if engine == "auto":
        try:
            import atheris  # noqa: F401
            engine = "atheris"
        except ImportError:
            engine = "random"
    if engine == "atheris":
        run_atheris(args.iterations, args.seed)
        return 0
    t0 = time.perf_counter()
    counts = run_random(args.iterations, args.seed)
    wall = time.perf_counter() - t0
    print(json.dumps({"engine": "random", "iterations": sum(counts.values()), "per_target": counts,
                      "wall_s": round(wall, 1), "seed": args.seed,
                      "inputs_per_s": round(sum(counts.values()) / wall)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
