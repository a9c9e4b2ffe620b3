"""``aopi demo``: the main job on the embedded default, the emulated RMP 200.

Seeds a dataset with 9 synthetic demonstrations to goals drawn within the paper's bounds,
derives the baseline LWL policy (Sigma^-1 by leave-one-demonstration-out CV on the
demonstrations, bounded widths), and evaluates it on 25 separate test goals, printing the
per-goal table. Success is strict (the policy brought the robot to rest with e_xy < 1 m and
e_theta < pi/2); the end-pose rule is printed beside it. The emulator is the experiment's:
wheel slip and yaw drift make the odometry drift from the ground truth (``--ideal``: exact
odometry), so this is the experiment's baseline (``aopi experiment --seeds S``). Everything
runs lockstep with the emulator, so the same seed gives the same numbers.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from typing import TYPE_CHECKING

from aopi_hw.cli.common import emit_json, seed_type
from aopi_hw.errors import AopiError
from rmp_can.argtypes import int_range

if TYPE_CHECKING:
    from aopi_hw.control.episode import EpisodeResult


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("demo", help="the main job on the emulated robot", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", help="keep the dataset here (must not exist yet); default: a "
                   "temporary file")
    p.add_argument("--seed", type=seed_type, default=1,
                   help="one seed for the demonstration goals, the test goals and every emulated "
                        "run: the same seed prints the same numbers (default 1)")
    p.add_argument("--demos", type=int_range(1, 10_000), default=9,
                   help="synthetic demonstrations of the baseline (default 9, as the paper)")
    p.add_argument("--test-goals", type=int_range(1, 10_000), default=25,
                   help="test goals drawn within the paper's bounds (default 25, as the paper)")
    p.add_argument("--model", default="rmp200", help="emulated RMP model profile (default rmp200)")
    p.add_argument("--ideal", action="store_true",
                   help="an emulator without wheel slip and yaw drift (exact odometry)")
    p.add_argument("--json", action="store_true",
                   help="print every number as JSON instead of the tables")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from aopi_hw.experiment.evaluation import (
        EXPERIMENT_REALISM,
        IDEAL_REALISM,
        demonstration_goals,
        evaluate_policy,
        open_experiment_sim,
        record_synthetic_demonstrations,
        test_goals,
        test_session_seed,
    )
    from aopi_hw.learning.derive import derive_policy
    from aopi_hw.store.dataset import Dataset

    if args.demos < 1 or args.test_goals < 1:
        raise AopiError("--demos and --test-goals must be >= 1")
    tmp = None
    if args.dataset:
        if os.path.exists(args.dataset):
            raise AopiError(f"{args.dataset} exists; the demo writes a fresh dataset (remove it, "
                            "or use `aopi evaluate` on it)")
        path = args.dataset
    else:
        tmp = tempfile.TemporaryDirectory(prefix="aopi-demo-")
        path = os.path.join(tmp.name, "demo.db")
    say = (lambda *a: None) if args.json else print
    t_wall = time.perf_counter()
    try:
        with Dataset.open(path) as ds:
            say(f"1. recording {args.demos} synthetic demonstrations on the emulated "
                f"{args.model.upper()} (seed {args.seed})")
            def show(i: int, ep: EpisodeResult) -> None:
                g = ep.result.goal
                say(f"   demo {i + 1}: goal ({g[0]:5.2f}, {g[1]:5.2f}, {g[2]:5.2f})  "
                    f"{ep.result.ticks:4d} points  teacher e_xy {ep.position_error_m:.2f} m  "
                    f"e_theta {ep.heading_error_rad:.2f} rad")
            realism = IDEAL_REALISM if args.ideal else EXPERIMENT_REALISM
            demos = record_synthetic_demonstrations(
                ds, demonstration_goals(args.seed, args.demos), args.seed, model=args.model,
                progress=show, realism=realism)
            derived = derive_policy(ds)
            d = derived.describe()
            say(f"2. baseline policy: {d['n_points']} points, kernel widths "
                f"{[round(x, 3) for x in d['widths']]} (m^2, rad, rad; LOEO CV error "
                f"{d.get('cv_error', 0):.3f})")
            test = test_goals(args.seed, args.test_goals)
            say(f"3. evaluating on {args.test_goals} test goals (success: came to rest with "
                "e_xy < 1 m, e_theta < pi/2)")
            ev = evaluate_policy(derived.policy, test,
                                 lambda i: open_experiment_sim(test_session_seed(args.seed, i),
                                                               args.model, realism))
    finally:
        if tmp is not None:
            tmp.cleanup()
    wall = time.perf_counter() - t_wall
    teacher_ok = sum(e.success for e in demos)
    if args.json:
        emit_json({"seed": args.seed, "model": args.model, "wall_s": wall,
                   "ideal": bool(args.ideal),
                   "success_rate": ev.success_rate,
                   "end_pose_success_rate": ev.end_pose_success_rate,
                   "demonstrations": [e.to_dict() for e in demos], "policy": derived.describe(),
                   "evaluation": ev.to_dict()})
    else:
        print(ev.table())
        sim_s = sum(e.result.duration_s for e in demos + ev.episodes)
        print(f"teacher reached {teacher_ok}/{len(demos)} demonstration goals; "
              f"{sim_s:.0f} simulated s in {wall:.1f} wall s ({sim_s / wall:.0f}x real time)")
        if args.dataset:
            print(f"dataset kept in {args.dataset}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    from aopi_hw.cli import main
    sys.exit(main(["demo", *sys.argv[1:]]))
