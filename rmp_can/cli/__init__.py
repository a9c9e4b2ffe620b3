"""``rmp-can``: the RMP protocol tool. One module per subcommand, each with
``add_parser(subparsers)`` and ``run(args) -> int``; add a subcommand to ``SUBCOMMANDS``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from rmp_can.cli import framework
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
    return framework.build_parser(
        "rmp-can", "Segway RMP protocol tool: decode captures, talk to a robot.", SUBCOMMANDS)


def main(argv: Sequence[str] | None = None) -> int:
    return framework.run_cli(build_parser(), argv, (RMPError,))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
