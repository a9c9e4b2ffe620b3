"""``aopi salvage``: copy what a damaged dataset still holds into a new dataset.

    aopi salvage D.db --out D-salvaged.db [--json]

Opens D.db read-only (it is never written) and copies, table by table, every row SQLite can
still read, stepping over damaged pages; prints what was copied and what was lost. Then use
the new file; keep the damaged one until you are sure.
"""

from __future__ import annotations

import argparse

from aopi_hw.cli.common import emit_json


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("salvage", help="copy the readable part of a damaged dataset",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("source", metavar="DATASET", help="the damaged dataset (only read)")
    p.add_argument("--out", required=True, metavar="NEW.db",
                   help="the new dataset (must not exist)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from aopi_hw.store.salvage import salvage

    rep = salvage(args.source, args.out)
    if args.json:
        emit_json(rep.to_dict())
        return 0
    copied = ", ".join(f"{n} {t}" for t, n in rep.copied.items())
    print(f"copied into {rep.destination}: {copied}")
    lost = [f"{t}: {g} unreadable stretch(es)" for t, g in rep.gaps.items() if g] + \
        [f"{t}: {n} row(s) whose parent was lost" for t, n in rep.orphans.items() if n]
    print("lost: " + ("; ".join(lost) if lost else "nothing"))
    return 0
