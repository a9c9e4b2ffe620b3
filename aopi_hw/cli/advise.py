"""``aopi advise``: the advising terminal, or one piece of scripted advice (same code path).

    aopi advise --dataset D.db [--run ID]                       # the Textual app
    aopi advise --dataset D.db --run 12 --op 7 --param ac --segment 120:150 [--json]
    aopi advise --dataset D.db --op 0 --param=2.0,-1.5,-0.8 --segment 0:90 --dry-run

Segments are half-open START:END over the run's points (END excluded). Without --run the
latest complete execution is advised. Operator 0 (reset goal) takes a goal X,Y,THETA
(``--param -1,2,0`` works); without one it uses the run's final pose. Advice on a
demonstration is allowed, with a warning (advice is meant for policy executions); the same
advice twice (operator, parameter and segment on the same run) is refused as a duplicate.
On bad input the command prints why, exits non-zero and changes nothing.
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from aopi_hw.cli.common import (
    add_limit_arguments,
    default_advisor,
    emit_json,
    limits_from_args,
)
from aopi_hw.errors import AopiError
from aopi_hw.store.records import JSONDict
from rmp_can.argtypes import int_range

if TYPE_CHECKING:
    from aopi_hw.advise.core import Preview
    from aopi_hw.store.records import RunInfo


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("advise", help="advise an execution (terminal app or scripted)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True, help="dataset file")
    p.add_argument("--run", type=int_range(1), default=None,
                   help="run id (default: latest complete execution)")
    p.add_argument("--op", default=None, help="scripted: operator number 0-8 or name")
    p.add_argument("--param", default=None,
                   help="scripted: cw|ccw, less|more, ac|de, or X,Y,THETA for op 0")
    p.add_argument("--segment", default=None, help="scripted: START:END, half-open point indices")
    p.add_argument("--advisor", default=None,
                   help="who advises (default $AOPI_ADVISOR or login name)")
    p.add_argument("--dry-run", action="store_true", help="scripted: preview only, commit nothing")
    p.add_argument("--json", action="store_true", help="scripted: print JSON")
    add_limit_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.op is None:
        if args.segment is not None or args.param is not None or args.dry_run or args.json:
            raise AopiError("--segment, --param, --dry-run and --json need --op (scripted advice)")
        return run_app(args)
    if args.segment is None:
        raise AopiError("scripted advice needs --segment START:END (half-open point indices)")
    return run_scripted(args)


def run_app(args: argparse.Namespace) -> int:
    """Open the Textual app (after checking the dataset and run, so errors are plain text)."""
    from aopi_hw.advise.app import AdviseApp
    from aopi_hw.advise.core import Advising
    from aopi_hw.store.dataset import Dataset

    with Dataset.open(args.dataset, mode="r") as ds:
        warn_if_demonstration(Advising(ds).load(args.run).info)
    AdviseApp(args.dataset, args.run, advisor=args.advisor or default_advisor(),
              limits=limits_from_args(args)).run()
    return 0


def warn_if_demonstration(info: RunInfo) -> None:
    """Advice corrects the policy's own executions (the paper's Fig. 2); on a demonstration
    it is allowed, with a warning."""
    if info.kind != "execution":
        print(f"aopi advise: warning: run {info.id} is a {info.kind} ({info.teacher} teacher); "
              "advice is meant for policy executions (aopi run / practice): advising it anyway",
              file=sys.stderr)


def scripted_result(preview: Preview, advice_id: int | None) -> JSONDict:
    """The JSON of one scripted advice: its id, the summary and every synthesised point."""
    out = {"advice_id": advice_id, "committed": advice_id is not None, **preview.summary()}
    seg = preview.segment_out
    out["points"] = [
        {"source_idx": int(i), "observation": [float(x) for x in z],
         "action": [float(x) for x in a]}
        for i, z, a in zip(preview.source_idx, seg.observations, seg.actions, strict=True)
    ]
    return out


def run_scripted(args: argparse.Namespace) -> int:
    from aopi_hw.advise.core import Advising, Selection
    from aopi_hw.store.dataset import Dataset

    sel = Selection.parse(args.segment)
    # read-only until the commit (a dry run never writes)
    with Dataset.open(args.dataset, mode="r" if args.dry_run else "w") as ds:
        advising = Advising(ds, advisor=args.advisor or default_advisor(),
                            limits=limits_from_args(args))
        ex = advising.load(args.run)
        warn_if_demonstration(ex.info)
        pv = advising.preview(ex, args.op, args.param, sel, with_policy=args.dry_run)
        advice_id = None if args.dry_run else advising.commit(ex, args.op, args.param, sel)
    out = scripted_result(pv, advice_id)
    if args.json:
        emit_json(out)
        return 0
    head = "dry run, nothing committed" if advice_id is None else f"advice {advice_id}"
    print(f"{head}: run {out['run_id']} op {out['op']} {out['op_name']} param {out['param']} "
          f"segment {out['segment']} ({out['n_points']} points, "
          f"t {out['t_s'][0]:.2f}..{out['t_s'][1]:.2f} s)")
    mv, mw = out["mean_v_mps"], out["mean_w_radps"]
    recomputed = ", observations recomputed" if out["observations_changed"] else ""
    print(f"mean v {mv['before']:+.3f} -> {mv['after']:+.3f} m/s, mean w {mw['before']:+.3f} -> "
          f"{mw['after']:+.3f} rad/s{recomputed}")
    if mv["policy_after"] is not None:
        print(f"policy there: v {mv['policy_now']:+.3f} -> {mv['policy_after']:+.3f} m/s, "
              f"w {mw['policy_now']:+.3f} -> {mw['policy_after']:+.3f} rad/s")
    return 0
