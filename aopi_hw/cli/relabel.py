"""``aopi relabel``: correct a run's labels, or keep an unfinished demonstration in D.

    aopi relabel 7 --dataset D.db --kind execution --reason "was the policy, not me"
    aopi relabel 7 --dataset D.db --teacher human
    aopi relabel 9 --dataset D.db --keep --reason "crash after the robot had stopped"
    aopi relabel 9 --dataset D.db --no-keep

``--keep`` puts the points of an interrupted (left recording by a crash), aborted or
safety-stopped demonstration into D; ``--no-keep`` takes them out again. Every change is
recorded with who (``--by``), when and why; a relabel that changes nothing is refused.
"""

from __future__ import annotations

import argparse

from aopi_hw.cli.common import dataset_argument, dataset_path, emit_json, who, who_argument
from aopi_hw.errors import AopiError
from rmp_can.argtypes import int_range


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("relabel", help="change a run's kind/teacher, or keep an unfinished "
                       "demonstration in D (recorded)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_id", type=int_range(1), metavar="RUN", help="run id (see `aopi runs`)")
    dataset_argument(p)
    p.add_argument("--kind", choices=("demonstration", "execution"), help="the run's kind")
    p.add_argument("--teacher", choices=("synthetic", "human", "policy"), help="who drove it")
    keep = p.add_mutually_exclusive_group()
    keep.add_argument("--keep", dest="kept", action="store_const", const=True, default=None,
                      help="keep an interrupted/aborted/safety-stopped demonstration in D")
    keep.add_argument("--no-keep", dest="kept", action="store_const", const=False,
                      help="take a kept run out of D again")
    p.add_argument("--reason", default="", metavar="TEXT", help="why (kept with the change)")
    who_argument(p)
    p.add_argument("--json", action="store_true", help="print the changes as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from aopi_hw.store.dataset import Dataset

    if args.kind is None and args.teacher is None and args.kept is None:
        raise AopiError("nothing to relabel: give --kind, --teacher, --keep or --no-keep")
    with Dataset.open(dataset_path(args), mode="w") as ds:
        changes = ds.relabel(args.run_id, who=who(args), reason=args.reason, kind=args.kind,
                             teacher=args.teacher, kept=args.kept)
        info = ds.run(args.run_id)
    if args.json:
        emit_json({"changes": [c.to_dict() for c in changes], "in_training": info.in_training})
        return 0
    for c in changes:
        print(f"run {info.id}: {c.field} {c.old_value} -> {c.new_value}")
    print(f"run {info.id} is {'in' if info.in_training else 'not in'} D")
    return 0
