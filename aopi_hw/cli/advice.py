"""``aopi advice``: list and undo advice records.

    aopi advice list --dataset D.db [--run ID] [--active] [--json]
    aopi advice undo 7 --dataset D.db

``--dataset`` defaults to $AOPI_DATASET. Undo retracts the record: its points leave the
training set, the record stays for audit (an undone advice cannot be undone twice).
"""

from __future__ import annotations

import argparse
import os
from typing import TYPE_CHECKING

from aopi_hw.cli.common import emit_json
from aopi_hw.errors import AopiError
from rmp_can.argtypes import int_range

if TYPE_CHECKING:
    from aopi_hw.store.records import AdviceRecord


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("advice", help="list or undo advice", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    cmds = p.add_subparsers(dest="advice_command", metavar="ACTION", required=True)
    ls = cmds.add_parser("list", help="list advice records")
    _dataset_argument(ls)
    ls.add_argument("--run", type=int_range(1), default=None, help="only advice on this run")
    ls.add_argument("--active", action="store_true", help="only advice still in the training set")
    ls.add_argument("--json", action="store_true", help="print JSON")
    ls.set_defaults(func=run_list)
    undo = cmds.add_parser("undo", help="retract one advice record")
    undo.add_argument("advice_id", type=int_range(1), metavar="ID",
                      help="advice id (see 'aopi advice list')")
    _dataset_argument(undo)
    undo.add_argument("--json", action="store_true", help="print JSON")
    undo.set_defaults(func=run_undo)


def _dataset_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dataset", default=os.environ.get("AOPI_DATASET"),
                   help="dataset file (default $AOPI_DATASET)")


def _dataset_path(args: argparse.Namespace) -> str:
    if not args.dataset:
        raise AopiError("no dataset: pass --dataset D.db or set AOPI_DATASET")
    return str(args.dataset)


def record_dict(rec: AdviceRecord) -> dict[str, object]:
    return {"id": rec.id, "run_id": rec.run_id, "op": rec.op_number, "op_name": rec.op_name,
            "param": rec.parameter, "segment": f"{rec.seg_start}:{rec.seg_end}",
            "n_points": rec.seg_end - rec.seg_start, "advisor": rec.advisor,
            "created_utc": rec.created_utc, "retracted_utc": rec.retracted_utc}


def run_list(args: argparse.Namespace) -> int:
    from aopi_hw.advise.core import describe_advice
    from aopi_hw.store.dataset import Dataset

    with Dataset.open(_dataset_path(args), mode="r") as ds:
        recs = ds.advice_list(args.run, include_retracted=not args.active)
    if args.json:
        emit_json([record_dict(r) for r in recs])
    elif not recs:
        print("no advice")
    else:
        for r in recs:
            print(f"{describe_advice(r)} by {r.advisor} at {r.created_utc}")
    return 0


def run_undo(args: argparse.Namespace) -> int:
    from aopi_hw.advise.core import Advising
    from aopi_hw.store.dataset import Dataset

    with Dataset.open(_dataset_path(args), mode="w") as ds:
        rec = Advising(ds).undo(args.advice_id)
    if args.json:
        emit_json(record_dict(rec))
    else:
        print(f"advice {rec.id} undone: its {rec.seg_end - rec.seg_start} points left the "
              "training set")
    return 0
