"""``rmp-can``: the RMP protocol tool. One module per subcommand, each with
``add_parser(subparsers)`` and ``run(args) -> int``; add a subcommand to ``SUBCOMMANDS``."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from rmp_can.errors import RMPError

#: subcommand name -> module under rmp_can.cli (imported lazily so `decode` stays light)
SUBCOMMANDS: dict[str, str] = {
    "decode": "rmp_can.cli.decode",
    "status": "rmp_can.cli.status",
    "monitor": "rmp_can.cli.monitor",
    "record": "rmp_can.cli.record",
    "send": "rmp_can.cli.send",
    "config": "rmp_can.cli.config",
    "doctor": "rmp_can.cli.doctor",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rmp-can", description="Segway RMP protocol tool: decode captures, talk to a robot.")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more logging (-v info, -vv debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module in SUBCOMMANDS.items():
        try:
            importlib.import_module(module).add_parser(sub)
        except ImportError as exc:  # a subcommand whose optional dependency is missing
            p = sub.add_parser(name, help=f"(unavailable: {exc})")
            p.set_defaults(_unavailable=str(exc))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=(logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)],
                        format="%(levelname)s %(name)s: %(message)s")
    if getattr(args, "_unavailable", None):
        print(f"rmp-can {args.command}: unavailable: {args._unavailable}", file=sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except RMPError as exc:
        print(f"rmp-can {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `rmp-can decode ... | head`: the reader left, not an error
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
