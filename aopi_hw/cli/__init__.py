"""``aopi``: teach, run, evaluate and advise policies on the robot or the emulator.

One module per subcommand, each with ``add_parser(sub)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from rmp_can.cli import framework

SUBCOMMANDS: dict[str, str] = {
    "teach": "aopi_hw.cli.teach",
    "run": "aopi_hw.cli.run",
    "evaluate": "aopi_hw.cli.evaluate",
    "demo": "aopi_hw.cli.demo",
    "advise": "aopi_hw.cli.advise",
    "advice": "aopi_hw.cli.advice",
    "practice": "aopi_hw.cli.practice",
    "experiment": "aopi_hw.cli.experiment",
    "runs": "aopi_hw.cli.runs",
    "discard": "aopi_hw.cli.discard",
    "relabel": "aopi_hw.cli.relabel",
    "salvage": "aopi_hw.cli.salvage",
    "show": "aopi_hw.cli.show",
    "export": "aopi_hw.cli.export",
}


#: Optional dependencies -> the extra that installs them (pip install 'aopi-hw[EXTRA]').
EXTRAS: dict[str, str] = {
    "textual": "advise", "rich": "advise",
    "matplotlib": "experiment", "tqdm": "experiment", "distributed": "experiment",
    "dask": "experiment",
    "evdev": "evdev",
    "rosbags": "export",
}


def build_parser() -> argparse.ArgumentParser:
    return framework.build_parser(
        "aopi", "A-OPI on a Segway RMP: demonstrations, policy runs, advice.", SUBCOMMANDS)


def _translate(exc: BaseException) -> str | None:
    """One-line messages for errors of the libraries under us."""
    import sqlite3

    if isinstance(exc, sqlite3.DatabaseError):
        return (f"the dataset file could not be read or written (SQLite: {exc}); if it is "
                "damaged, `aopi salvage FILE --out NEW.db` copies what is still readable")
    return None


def main(argv: Sequence[str] | None = None) -> int:
    from aopi_hw.errors import AopiError
    from rmp_can.errors import RMPError

    return framework.run_cli(build_parser(), argv, (AopiError, RMPError), _translate,
                             extras=EXTRAS)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
