"""``rmp-can decode [FILE]``: candump text (log or plain form) to one JSON object per frame.

Each output line is ``{"t": <timestamp or null>, "id": <int>, "name": <message name>, ...}``
with the message's SI fields (see :mod:`rmp_can.messages`). Frames with an ID the protocol
does not define are printed with ``"name": "unknown"`` and their raw data, never guessed.
A malformed line (not candump, or a known ID with a bad payload) is reported on stderr with
its line number and skipped; the exit code is 1 if any line was bad.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import IO, Any

from rmp_can import codec
from rmp_can.candump import parse_line
from rmp_can.errors import CodecError, UnknownMessageError
from rmp_can.units import PROFILES, get_profile


def add_parser(sub: Any) -> None:
    p = sub.add_parser("decode", help="decode candump text to JSON lines",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", nargs="?", default="-", help="candump text file (default: stdin)")
    p.add_argument("--model", default="rmp200", choices=sorted(PROFILES),
                   help="RMP model profile for the scale factors (default rmp200)")
    p.add_argument("--strict-unknown", action="store_true",
                   help="count frames with unknown IDs as bad lines too")
    p.set_defaults(func=run)


def decode_stream(lines: IO[str], out: IO[str], err: IO[str], model: str = "rmp200",
                  strict_unknown: bool = False) -> int:
    """Decode candump lines from ``lines``; returns the number of bad lines."""
    profile = get_profile(model)
    bad = 0
    for lineno, line in enumerate(lines, 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            frame = parse_line(line)
            if frame.is_remote or frame.is_extended:
                raise UnknownMessageError(frame.can_id, f"id 0x{frame.can_id:X} "
                                          f"({'remote' if frame.is_remote else 'extended'} frame)"
                                          " is not an RMP message")
            msg = codec.decode(frame.can_id, frame.data, profile)
        except UnknownMessageError as exc:
            rec = {"t": frame.timestamp, "id": frame.can_id, "name": "unknown",
                   "data": frame.data.hex()}
            out.write(json.dumps(rec) + "\n")
            if strict_unknown:
                bad += 1
                err.write(f"line {lineno}: {exc}\n")
            continue
        except CodecError as exc:
            bad += 1
            err.write(f"line {lineno}: {exc}: {line.strip()[:120]}\n")
            continue
        rec = {"t": frame.timestamp, "id": frame.can_id, "name": msg.NAME}
        rec.update(codec.to_dict(msg, profile))
        out.write(json.dumps(rec) + "\n")
    return bad


def run(args: argparse.Namespace) -> int:
    if args.file == "-":
        bad = decode_stream(sys.stdin, sys.stdout, sys.stderr, args.model, args.strict_unknown)
    else:
        try:
            fh = open(args.file, encoding="utf-8", errors="replace")
        except OSError as exc:
            print(f"rmp-can decode: cannot open {args.file}: {exc.strerror}", file=sys.stderr)
            return 2
        with fh:
            bad = decode_stream(fh, sys.stdout, sys.stderr, args.model, args.strict_unknown)
    if bad:
        print(f"rmp-can decode: {bad} bad line(s)", file=sys.stderr)
    return 1 if bad else 0
