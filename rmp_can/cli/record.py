"""``rmp-can record -f FILE``: log raw CAN frames with python-can's ``can.Logger``.

The format follows the file name: ``.log`` (candump), ``.blf``, ``.asc``, ``.csv``, ...
(whatever ``can.Logger`` supports). Records until Ctrl-C or ``--duration`` seconds.
Replay with ``can.LogReader`` or decode ``.log`` files with ``rmp-can decode``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import can

from rmp_can.argtypes import positive_seconds
from rmp_can.bus import add_bus_arguments, open_buses
from rmp_can.clock import MonotonicClock
from rmp_can.errors import ConfigurationError, TransportError


def add_parser(sub: Any) -> None:
    p = sub.add_parser("record", help="log raw frames to .log/.blf/.asc with can.Logger",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
    p.add_argument("-f", "--file", required=True, help="output file; the suffix picks the format")
    p.add_argument("--duration", type=positive_seconds, default=None, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C)")
    p.set_defaults(func=run)


def record(buses: list[can.BusABC], writer: Any, clock: Any, duration_s: float | None) -> int:
    """Copy frames from ``buses`` to ``writer`` until ``duration_s`` passes or Ctrl-C;
    returns the count."""
    count = 0
    end = None if duration_s is None else clock.now() + duration_s
    single = len(buses) == 1
    try:
        while end is None or clock.now() < end:
            got = False
            for bus in buses:
                msg = bus.recv(0.05 if single else 0)
                if msg is not None:
                    writer(msg)
                    count += 1
                    got = True
            if not got and not single:
                clock.sleep_until(clock.now() + 0.001)
    except KeyboardInterrupt:
        pass
    return count


def _check_output(path: str) -> None:
    """Refuse an output path that cannot be written, before anything is opened."""
    p = Path(path)
    if p.is_dir():
        raise ConfigurationError(f"-f {path} is a directory; give a file name such as run.blf")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigurationError(f"cannot write {path}: {parent} is not a directory")
    if not p.suffix:
        raise ConfigurationError(f"-f {path} has no suffix: the suffix picks the format "
                                 "(.log .blf .asc .csv ...)")


def run(args: argparse.Namespace) -> int:
    _check_output(args.file)
    count = 0
    buses = open_buses(args)  # the bus first: a bus that does not open leaves no file
    try:
        try:
            writer = can.Logger(args.file)
        except (ValueError, OSError, ImportError, NotImplementedError) as exc:
            raise ConfigurationError(f"cannot write {args.file}: {exc}") from exc
        try:
            count = record(buses, writer, MonotonicClock(), args.duration)
        except can.CanError as exc:
            raise TransportError(f"receiving failed: {exc}") from exc
        finally:
            writer.stop()
    finally:
        for bus in buses:
            bus.shutdown()
    print(f"recorded {count} frames to {args.file}", file=sys.stderr)
    return 0
