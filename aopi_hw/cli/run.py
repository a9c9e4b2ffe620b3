"""``aopi run``: execute the dataset's policy to a goal and store the execution for advice.

    aopi run --sim --goal 2.0,-1.5,-0.8 --dataset D.db [--json]
"""

from __future__ import annotations

import argparse
from typing import Any

from aopi_hw.ending import EndReason
from aopi_hw.cli.common import add_policy_arguments, add_robot_arguments, apply_rt_options, emit_json, goal_type, session_factory, stop_on_signals


def add_parser(sub: Any) -> None:
    p = sub.add_parser("run", help="execute the policy to a goal", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--goal", type=goal_type, required=True, help="goal X,Y,THETA (m, m, rad)")
    p.add_argument("--dataset", required=True, help="dataset file with demonstrations")
    p.add_argument("--seed", type=int, default=0, help="emulator seed (with --sim)")
    p.add_argument("--no-store", action="store_true", help="do not store the execution")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_robot_arguments(p)
    add_policy_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from aopi_hw.dataset import Dataset
    from aopi_hw.episode import run_episode
    from aopi_hw.evaluation import EXECUTION_RULES, derive_policy
    from aopi_hw.sources import PolicySource

    current: list[Any] = [None]
    apply_rt_options(args)
    with Dataset.open(args.dataset, create=False) as ds:
        derived = derive_policy(ds, fallback=args.out_of_support)
        with session_factory(args, args.seed)(0) as session, stop_on_signals(lambda: current[0]):
            ep = run_episode(session, PolicySource(derived.policy), args.goal,
                             dataset=None if args.no_store else ds, teacher="policy",
                             rules=EXECUTION_RULES, meta={"purpose": "practice", "seed": args.seed,
                                                          "policy": derived.describe()},
                             on_loop=lambda loop: current.__setitem__(0, loop))
    out = ep.to_dict()
    out["policy"] = derived.describe()
    if args.json:
        emit_json(out)
    else:
        fp = ep.final_pose
        print(f"run {ep.run_id}: {ep.status} [{ep.result.reason}] after {ep.result.ticks} ticks "
              f"({ep.result.duration_s:.1f} s)")
        print(f"final pose ({fp[0]:.3f}, {fp[1]:.3f}, {fp[2]:.3f}); goal "
              f"({args.goal[0]:.3f}, {args.goal[1]:.3f}, {args.goal[2]:.3f})")
        print(f"position error {ep.position_error_m:.3f} m, heading error "
              f"{ep.heading_error_rad:.3f} rad: {'success' if ep.success else 'failure'}")
    return 130 if ep.end.reason is EndReason.STOP_REQUESTED else 0
