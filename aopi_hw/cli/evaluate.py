"""``aopi evaluate``: the paper's test protocol on a set of goals.

Success is strict: the execution ended with the policy bringing the robot to rest, with
e_xy < 1.0 m and e_theta < pi/2 (section IV-C); a run still moving at the time limit failed.
The end-pose rule (bounds only) is reported beside it: ``success_rate`` and
``end_pose_success_rate`` in the JSON, both in the table. Test goals never receive advice.

    aopi evaluate --sim --dataset D.db --random 25 --seed 7 [--json]
    aopi evaluate --sim --dataset D.db --goals goals.csv
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
from typing import cast

import numpy as np

from aopi_hw.cli.common import (
    add_policy_arguments,
    add_robot_arguments,
    apply_rt_options,
    emit_json,
    seed_type,
    session_factory,
)
from aopi_hw.errors import AopiError
from rmp_can.argtypes import int_range


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("evaluate", help="evaluate the policy on test goals", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True, help="dataset file")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--goals", help="CSV of x,y,theta goals (m, m, rad)")
    src.add_argument("--random", type=int_range(1, 100_000), metavar="N",
                     help="N goals drawn within the paper's bounds")
    p.add_argument("--seed", type=seed_type, default=0,
                   help="seed for random goals and the emulator")
    p.add_argument("--store", action="store_true", help="store the test executions in the dataset")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--plot", metavar="FILE.png", default=None,
                   help="draw the test goals and every executed path on one figure (PNG)")
    add_robot_arguments(p)
    add_policy_arguments(p)
    p.set_defaults(func=run)


def test_goals(args: argparse.Namespace) -> np.ndarray:
    from aopi_hw.experiment.evaluation import read_goals_csv
    from aopi_hw.experiment.evaluation import test_goals as seeded_test_goals
    if args.goals:
        from aopi_hw.learning.observation import check_workspace
        if os.path.isdir(args.goals):
            raise AopiError(f"--goals {args.goals} is a directory, not a CSV file of goals")
        try:
            goals = read_goals_csv(args.goals)
        except (UnicodeDecodeError, csv.Error) as exc:
            raise AopiError(f"--goals {args.goals} is not a CSV text file of x,y,theta rows "
                            f"({type(exc).__name__})") from None
        for i, g in enumerate(goals, 1):
            check_workspace(g, f"{args.goals}: goal {i}:")
        return goals
    return seeded_test_goals(args.seed, args.random)


def run(args: argparse.Namespace) -> int:
    from aopi_hw.experiment.evaluation import evaluate_policy, test_session_seed
    from aopi_hw.learning.derive import derive_policy
    from aopi_hw.store.dataset import Dataset

    goals = test_goals(args)
    if args.plot is not None and not args.plot.lower().endswith(".png"):
        raise AopiError(f"--plot {args.plot}: the figure is a PNG; give a name ending in .png")
    if args.plot is not None and not os.path.isdir(os.path.dirname(args.plot) or "."):
        raise AopiError(f"--plot {args.plot}: the directory {os.path.dirname(args.plot)} "
                        "does not exist")
    paths: dict[int, list[tuple[float, float, float]]] = {}
    apply_rt_options(args)
    with Dataset.open(args.dataset, mode="w" if args.store else "r") as ds:
        derived = derive_policy(ds, fallback=args.out_of_support)
        ev = evaluate_policy(derived.policy, goals,
                             session_factory(args, test_session_seed(args.seed, 0)),
                             dataset=ds if args.store else None,
                             progress=None if args.json else
                             lambda i, e: print(f"  goal {i + 1}/{len(goals)}: e_xy "
                                                f"{e.position_error_m:.2f} m", file=sys.stderr),
                             on_tick=None if args.plot is None else
                             lambda i, rec: paths.setdefault(i, []).append(rec.pose))
    if args.plot is not None:
        from aopi_hw.advise.runview import PathSeries, plot_paths
        plot_paths([PathSeries(np.array(paths.get(i, []), dtype=float).reshape(-1, 3),
                               cast("tuple[float, float, float]", tuple(e.result.goal)),
                               e.success, str(i))
                    for i, e in enumerate(ev.episodes)], args.plot,
                   title=f"{len(ev.episodes)} test goals: strict success "
                         f"{100 * ev.success_rate:.0f}%")
    if args.json:
        emit_json({"policy": derived.describe(), **ev.to_dict()})
    else:
        d = derived.describe()
        print(f"policy: {d['n_points']} points from {d['n_groups']} executions, "
              f"sigma_inv {[round(s, 4) for s in d['sigma_inv']]}")
        print(ev.table())
    return 0
