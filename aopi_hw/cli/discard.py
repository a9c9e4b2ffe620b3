"""``aopi discard``: take a run (a bad demonstration, a broken execution) out of D.

    aopi discard 7 --dataset D.db --reason "robot slipped at the start"
    aopi discard 7 --dataset D.db --undo

Nothing is deleted: the run stays listed (``aopi runs``) with its points, its status becomes
``discarded``, and the change is recorded with who (``--by``, default $AOPI_ADVISOR or the
login name), when and why. Its points and the advice given on it leave the training set.
``--undo`` gives the run back the status it had (also recorded).
"""

from __future__ import annotations

import argparse

from aopi_hw.cli.common import dataset_argument, dataset_path, emit_json, who, who_argument
from rmp_can.argtypes import int_range


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("discard", help="take a run out of the training set (recorded, undoable)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_id", type=int_range(1), metavar="RUN", help="run id (see `aopi runs`)")
    dataset_argument(p)
    p.add_argument("--reason", default="", metavar="TEXT", help="why (kept with the change)")
    p.add_argument("--undo", action="store_true", help="undo the discard: restore the run")
    who_argument(p)
    p.add_argument("--json", action="store_true", help="print the change as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from aopi_hw.store.dataset import Dataset

    with Dataset.open(dataset_path(args), mode="w") as ds:
        if args.undo:
            change = ds.restore(args.run_id, who=who(args), reason=args.reason)
        else:
            change = ds.discard(args.run_id, who=who(args), reason=args.reason)
        info = ds.run(args.run_id)
    if args.json:
        emit_json({**change.to_dict(), "in_training": info.in_training})
    elif args.undo:
        print(f"run {info.id} restored as {info.status}"
              f"{' (its points are in D again)' if info.in_training else ''}")
    else:
        print(f"run {info.id} discarded ({change.old_value} before): its {info.n_points} points "
              f"stay listed, out of D; undo with `aopi discard {info.id} --undo`")
    return 0
