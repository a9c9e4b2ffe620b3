"""Parsing CAN frames written as text by can-utils' candump (pure).

Two forms are accepted:

- log form (``candump -l``, python-can's ``.log``)::

      (1700000000.000000) can0 401#0007000200020008

- plain form (``candump can0``, optionally with ``-t a`` timestamps)::

      can0  401   [8]  00 07 00 02 00 02 00 08
      (1700000000.000000)  can0  401   [8]  00 07 00 02 00 02 00 08

A 3-hex-digit id is an 11-bit standard frame, an 8-digit id a 29-bit extended frame.
Remote frames (``R``) parse with empty data and ``is_remote=True``. Anything else raises
:class:`CandumpParseError` with the reason.
"""

from __future__ import annotations

import math
import re
from typing import NamedTuple

from rmp_can.errors import CodecError


class CandumpParseError(CodecError):
    """A text line that is not a candump frame."""


class CandumpFrame(NamedTuple):
    timestamp: float | None
    channel: str
    can_id: int
    data: bytes
    is_extended: bool = False
    is_remote: bool = False


_TS = r"\(\s*(?P<ts>[0-9]+(?:\.[0-9]*)?)\s*\)"
_LOG = re.compile(
    rf"^\s*{_TS}\s+(?P<ch>\S+)\s+(?P<id>[0-9A-Fa-f]+)#(?P<rest>\S*)\s*(?:[A-Za-z]\s*)?$")
_PLAIN = re.compile(
    rf"^\s*(?:{_TS}\s+)?(?P<ch>[A-Za-z0-9_.\-]+)\s+(?P<id>[0-9A-Fa-f]+)\s+"
    r"\[(?P<dlc>\d+)\]\s*(?P<rest>.*?)\s*$")
_HEX_BYTES = re.compile(r"^(?:[0-9A-Fa-f]{2})*$")


def _parse_id(text: str) -> tuple[int, bool]:
    if len(text) == 3:
        value = int(text, 16)
        if value > 0x7FF:  # three digits can spell 0x800-0xFFF, which is not an 11-bit id
            raise CandumpParseError(f"standard id {text} exceeds 11 bits (max 7FF)")
        return value, False
    if len(text) == 8:
        value = int(text, 16)
        if value > 0x1FFFFFFF:
            raise CandumpParseError(f"extended id {text} exceeds 29 bits")
        return value, True
    raise CandumpParseError(f"CAN id {text!r} must have 3 (standard) or 8 (extended) hex digits")


def _parse_ts(text: str | None) -> float | None:
    if text is None:
        return None
    ts = float(text)
    if not math.isfinite(ts):
        raise CandumpParseError(f"timestamp {text!r} is not finite")
    return ts


def parse_line(line: str) -> CandumpFrame:
    """Parse one candump line (log or plain form) into a :class:`CandumpFrame`."""
    m = _LOG.match(line)
    if m:
        can_id, ext = _parse_id(m["id"])
        rest = m["rest"]
        if rest.startswith("#"):
            raise CandumpParseError("CAN FD frames ('##') are not RMP frames")
        if rest[:1] in ("R", "r"):
            return CandumpFrame(_parse_ts(m["ts"]), m["ch"], can_id, b"", ext, True)
        if len(rest) > 16 or not _HEX_BYTES.match(rest):
            raise CandumpParseError(f"data {rest!r} is not 0-8 hex byte pairs")
        return CandumpFrame(_parse_ts(m["ts"]), m["ch"], can_id, bytes.fromhex(rest), ext)
    m = _PLAIN.match(line)
    if m:
        can_id, ext = _parse_id(m["id"])
        dlc = int(m["dlc"])
        if dlc > 8:
            raise CandumpParseError(f"DLC {dlc} > 8 (classic CAN)")
        rest = m["rest"]
        if rest.lower().startswith("remote request"):
            return CandumpFrame(_parse_ts(m["ts"]), m["ch"], can_id, b"", ext, True)
        tokens = rest.split()
        if any(len(t) != 2 or not _HEX_BYTES.match(t) for t in tokens):
            raise CandumpParseError(f"data {rest!r} is not space-separated hex bytes")
        if len(tokens) != dlc:
            raise CandumpParseError(f"DLC [{dlc}] but {len(tokens)} data bytes")
        return CandumpFrame(_parse_ts(m["ts"]), m["ch"], can_id, bytes.fromhex("".join(tokens)),
                            ext)
    raise CandumpParseError("not a candump line: expected '(TS) CH ID#DATA' or "
                            "'CH ID [DLC] BYTES'")


def format_log_line(timestamp: float, channel: str, can_id: int, data: bytes) -> str:
    """The candump -l form of one standard frame (used by tests and sample generators)."""
    return f"({timestamp:.6f}) {channel} {can_id:03X}#{data.hex().upper()}"
