"""``rmp-can decode [FILE]``: a CAN capture to one JSON object per frame.

Reads candump text (log or plain form; also stdin) and every format python-can's
``can.LogReader`` reads: ``.asc``, ``.blf``, ``.csv``, ``.trc``, ``.mf4`` (with asammdf
installed), python-can's SQLite ``.db``, and their ``.gz`` forms. The format follows the
file name, or the content when the name says nothing (``.txt``, no suffix); a binary file
of no known format is refused, never printed as text.

Each output line is ``{"t": <timestamp or null>, "id": <int>, "name": <message name>, ...}``
with the message's SI fields (see :mod:`rmp_can.messages`). Frames with an ID the protocol
does not define are printed with ``"name": "unknown"`` and their raw data, never guessed;
error frames as ``"name": "error_frame"``. A malformed line (not candump, or a known ID
with a bad payload) is reported on stderr with its line number (frame number for binary
formats) and skipped; the exit code is 1 if any frame was bad, 2 if the file cannot be read.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any, NamedTuple

from rmp_can import codec
from rmp_can.candump import CandumpFrame, parse_line
from rmp_can.errors import CodecError, ConfigurationError, UnknownMessageError
from rmp_can.units import PROFILES, ModelProfile, get_profile


def add_parser(sub: Any) -> None:
    p = sub.add_parser("decode", help="decode a CAN capture (candump, .asc, .blf, .csv, .trc, "
                       ".mf4) to JSON lines", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", nargs="?", default="-",
                   help="capture file (default: candump text on stdin)")
    p.add_argument("--model", default="rmp200", choices=sorted(PROFILES),
                   help="RMP model profile for the scale factors (default rmp200)")
    p.add_argument("--strict-unknown", action="store_true",
                   help="count frames with unknown IDs as bad lines too")
    p.set_defaults(func=run)


class _Frame(NamedTuple):
    """One frame from any reader: where it was (line or frame number) and what it holds."""

    where: str
    timestamp: float | None
    can_id: int
    data: bytes
    is_extended: bool
    is_remote: bool
    is_error: bool = False


def _printable(text: str, limit: int = 120) -> str:
    """``text`` cut to ``limit`` characters, control and undecodable characters escaped."""
    cut = text.strip()[:limit]
    return cut if cut.isprintable() else cut.encode("unicode_escape", "replace").decode("ascii")


def _decode_frames(frames: Iterable[_Frame | tuple[str, str, Exception]], out: IO[str],
                   err: IO[str], profile: ModelProfile, strict_unknown: bool) -> int:
    bad = 0
    for item in frames:
        if isinstance(item, tuple) and len(item) == 3 and isinstance(item[2], Exception):
            where, text, exc = item
            bad += 1
            err.write(f"{where}: {exc}: {_printable(text)}\n")
            continue
        frame: _Frame = item
        if frame.is_error:
            out.write(json.dumps({"t": frame.timestamp, "id": frame.can_id,
                                  "name": "error_frame"}) + "\n")
            continue
        try:
            if frame.is_remote or frame.is_extended:
                raise UnknownMessageError(frame.can_id, f"id 0x{frame.can_id:X} "
                                          f"({'remote' if frame.is_remote else 'extended'} frame)"
                                          " is not an RMP message")
            msg = codec.decode(frame.can_id, frame.data, profile)
        except UnknownMessageError as exc:
            out.write(json.dumps({"t": frame.timestamp, "id": frame.can_id, "name": "unknown",
                                  "data": frame.data.hex()}) + "\n")
            if strict_unknown:
                bad += 1
                err.write(f"{frame.where}: {exc}\n")
            continue
        except CodecError as exc:
            bad += 1
            err.write(f"{frame.where}: {exc}: id 0x{frame.can_id:X} data {frame.data.hex()}\n")
            continue
        rec = {"t": frame.timestamp, "id": frame.can_id, "name": msg.NAME}
        rec.update(codec.to_dict(msg, profile))
        out.write(json.dumps(rec) + "\n")
    return bad


def _candump_frames(lines: Iterable[str]) -> Iterator[_Frame | tuple[str, str, Exception]]:
    for lineno, line in enumerate(lines, 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            f: CandumpFrame = parse_line(line)
        except CodecError as exc:
            yield (f"line {lineno}", line, exc)
            continue
        yield _Frame(f"line {lineno}", f.timestamp, f.can_id, f.data, f.is_extended, f.is_remote)


def decode_stream(lines: IO[str], out: IO[str], err: IO[str], model: str = "rmp200",
                  strict_unknown: bool = False) -> int:
    """Decode candump lines from ``lines``; returns the number of bad lines."""
    return _decode_frames(_candump_frames(lines), out, err, get_profile(model), strict_unknown)


# ----------------------------------------------------------------------------- formats
_MAGIC = ((b"LOGG", ".blf"), (b"MDF     ", ".mf4"), (b"SQLite format 3\x00", ".db"))


def detect_format(path: Path) -> tuple[str, bool]:
    """The reader for ``path`` as (suffix, chosen by the name): by its name (``.gz`` forms
    included), else by its content. Raises :class:`ConfigurationError` for a binary file of
    no known format."""
    suffixes = [s.lower() for s in path.suffixes]
    if (len(suffixes) > 1 and suffixes[-1] == ".gz"
            and suffixes[-2] in (".asc", ".csv", ".log", ".trc")):
        return suffixes[-2] + ".gz", True
    suffix = path.suffix.lower()
    if suffix in (".asc", ".blf", ".csv", ".trc", ".mf4"):  # .db: anyone's SQLite file, sniffed
        return suffix, True
    with open(path, "rb") as fh:
        head = fh.read(4096)
    for magic, fmt in _MAGIC:
        if head.startswith(magic):
            return fmt, False
    try:
        text = head.decode("utf-8")
        binary = "\x00" in text
    except UnicodeDecodeError as exc:
        binary = exc.start < len(head) - 4  # not just a character cut at the 4096 bytes
        text = head[:exc.start].decode("utf-8", "replace")
    if binary:
        raise ConfigurationError(
            f"{path} is a binary file in no CAN log format python-can reads (.asc .blf .csv "
            ".log .mf4 .trc, python-can .db); nothing decoded")
    first = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
    low = first.lower()
    if low.startswith(("date ", "base hex", "base dec")):
        return ".asc", False
    if low.startswith(";"):
        return ".trc", False
    if low.startswith("timestamp,arbitration_id"):
        return ".csv", False
    return ".log", suffix == ".log"


def _logreader_frames(path: Path, fmt: str, by_name: bool
                      ) -> Iterator[_Frame | tuple[str, str, Exception]]:
    import can
    from can.io.player import MESSAGE_READERS

    base = fmt[:-3] if fmt.endswith(".gz") else fmt
    reader_cls = MESSAGE_READERS.get(base)
    if reader_cls is None:
        raise ConfigurationError(
            f"{path}: this python-can ({can.__version__}) reads no {base} files")
    try:
        # by name: LogReader (it also unpacks .gz); by content: that format's reader
        reader = can.LogReader(path) if by_name else reader_cls(path)
    except (ImportError, NotImplementedError):  # python-can's readers say either
        raise ConfigurationError(f"reading {base} files needs an optional package"
                                 + (": pip install asammdf" if base == ".mf4" else "")) from None
    except Exception as exc:
        raise ConfigurationError(f"{path} is not a readable {base} file ({type(exc).__name__}: "
                                 f"{exc})") from None
    n = 0
    try:
        for n, msg in enumerate(reader, 1):
            yield _Frame(f"frame {n}", msg.timestamp, int(msg.arbitration_id), bytes(msg.data),
                         bool(msg.is_extended_id), bool(msg.is_remote_frame),
                         bool(msg.is_error_frame))
    except Exception as exc:  # a damaged or mislabelled file: stop, report where
        yield (f"frame {n + 1}", "", ConfigurationError(
            f"{path} is not a valid {base} file from here on ({type(exc).__name__}: {exc})"))
    finally:
        try:
            reader.stop()
        except Exception:  # closing a broken reader must not hide what it said
            pass


def run(args: argparse.Namespace) -> int:
    profile = get_profile(args.model)
    if args.file == "-":
        data = (sys.stdin.buffer.read() if hasattr(sys.stdin, "buffer")
                else sys.stdin.read().encode())
        if b"\x00" in data[:4096]:
            print("rmp-can decode: stdin is binary: give the capture's file name (binary "
                  "formats are read from files)", file=sys.stderr)
            return 2
        bad = _decode_frames(_candump_frames(data.decode("utf-8", "replace").splitlines()),
                             sys.stdout, sys.stderr, profile, args.strict_unknown)
    else:
        path = Path(args.file)
        try:
            if path.is_dir():
                raise ConfigurationError(f"{path} is a directory, not a capture file")
            fmt, by_name = detect_format(path)
        except OSError as exc:
            print(f"rmp-can decode: cannot open {args.file}: {exc.strerror}", file=sys.stderr)
            return 2
        except ConfigurationError as exc:
            print(f"rmp-can decode: {exc}", file=sys.stderr)
            return 2
        if fmt == ".log":
            with open(path, encoding="utf-8", errors="replace") as fh:
                bad = _decode_frames(_candump_frames(fh), sys.stdout, sys.stderr, profile,
                                     args.strict_unknown)
        else:
            try:
                bad = _decode_frames(_logreader_frames(path, fmt, by_name), sys.stdout,
                                     sys.stderr, profile, args.strict_unknown)
            except ConfigurationError as exc:
                print(f"rmp-can decode: {exc}", file=sys.stderr)
                return 2
    if bad:
        print(f"rmp-can decode: {bad} bad line(s)/frame(s)", file=sys.stderr)
    return 1 if bad else 0
