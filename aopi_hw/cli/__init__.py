"""``aopi``: teach, run, evaluate and advise policies on the robot or the emulator.

One module per subcommand, each with ``add_parser(sub)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

SUBCOMMANDS: dict[str, str] = {
    "teach": "aopi_hw.cli.teach",
    "run": "aopi_hw.cli.run",
    "evaluate": "aopi_hw.cli.evaluate",
    "demo": "aopi_hw.cli.demo",
    "advise": "aopi_hw.cli.advise",
    "advice": "aopi_hw.cli.advice",
    "practice": "aopi_hw.cli.practice",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="aopi", description="A-OPI on a Segway RMP: demonstrations, policy runs, advice.")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more logging (-v info, -vv debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module in SUBCOMMANDS.items():
        try:
            importlib.import_module(module).add_parser(sub)
        except ImportError as exc:
            p = sub.add_parser(name, help=f"(unavailable: {exc})")
            p.set_defaults(_unavailable=str(exc))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from aopi_hw.errors import AopiError
    from rmp_can.errors import RMPError

    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=(logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)],
                        format="%(levelname)s %(name)s: %(message)s")
    if getattr(args, "_unavailable", None):
        print(f"aopi {args.command}: unavailable: {args._unavailable}", file=sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except (AopiError, RMPError) as exc:
        print(f"aopi {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
