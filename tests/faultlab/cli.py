"""``python -m tools.fault_campaign`` (or ``python -m faultlab``): run the campaign, print
the table (or JSON). Exit status 1 if any scenario did not survive."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence

from tests.faultlab.campaign import run_scenario, scenario_names
from tests.faultlab.report import summary, table


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="fault_campaign",
        description="The reliability fault campaign: the whole stack under each injected "
                    "fault, judged at the robot's side of the wire.")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    ap.add_argument("--transport", choices=("lockstep", "pty"), default=None,
                    help="only the scenarios of one rig")
    ap.add_argument("--only", action="append", default=None, metavar="NAME",
                    help="only this scenario (repeatable); see --list")
    ap.add_argument("--list", action="store_true", help="list the scenarios")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.CRITICAL)   # the stack's words are in the results
    known = scenario_names(args.transport)
    if args.list:
        print("\n".join(known))
        return 0
    names = args.only or known
    unknown = [n for n in names if n not in scenario_names()]
    if unknown:
        print(f"fault_campaign: unknown scenario(s) {', '.join(unknown)}; see --list",
              file=sys.stderr)
        return 2
    results = [run_scenario(n) for n in names]
    if args.json:
        json.dump([r.to_dict() for r in results], sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(table(results))
        print(f"\n{summary(results)}")
    return 0 if all(r.survived for r in results) else 1
