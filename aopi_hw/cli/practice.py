"""``aopi practice``: the practice loop of the paper's section IV-B, with the advising app.

    aopi practice --sim --dataset D.db --runs 10 [--seed S]
    aopi practice -i rmp_usb -c /dev/segway_rmp --dataset D.db --runs 10

A practice set of goals is drawn uniformly within the paper's bounds ([-0.33, 4.5] m,
[-4.0, 0.17] m, [-3.1, 1.1] rad; --practice-set goals, default --runs). Each cycle draws the
next goal without replacement, re-derives the policy from the dataset (demonstrations plus
advice so far), executes it, and shows the execution in the advising app: advise it (or
leave it as is) and press n for the next cycle. On a real robot, put it back at the start
pose before pressing n.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from aopi_hw.cli.common import add_robot_arguments, seed_type, session_factory
from aopi_hw.errors import AopiError
from rmp_can.argtypes import int_range

if TYPE_CHECKING:
    from aopi_hw.advise.practice import ExecutionRequest, Executor, PracticeLoop
    from aopi_hw.control.session import Session


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("practice", help="practice loop: execute, advise, re-derive, repeat",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True, help="dataset file with demonstrations")
    p.add_argument("--runs", type=int_range(1, 10_000), required=True,
                   help="practice cycles (executions)")
    p.add_argument("--practice-set", type=int_range(1, 100_000), default=None,
                   help="goals in the practice set (>= --runs; default --runs)")
    p.add_argument("--seed", type=seed_type, default=0,
                   help="seed for the practice set, its order and the emulator")
    p.add_argument("--advisor", default=None,
                   help="who advises (default $AOPI_ADVISOR or login name)")
    add_robot_arguments(p)
    p.set_defaults(func=run)


def make_executor(args: argparse.Namespace) -> Executor:
    """``execute(request) -> run id``: run the policy on the emulator (--sim) or the robot."""
    from aopi_hw.control.episode import run_episode
    from aopi_hw.control.session import open_robot
    from aopi_hw.control.sources import PolicySource
    from aopi_hw.experiment.evaluation import EXECUTION_RULES

    if args.sim:
        factory = session_factory(args, args.seed)
    else:
        session_factory(args, args.seed)  # checks that a bus is configured

        def factory(i: int) -> Session:
            # no input() prompt here: the app owns the terminal, and pressing n is the
            # advisor's confirmation that the robot is back at the start pose
            s = open_robot(args, model=args.model)
            s.driver.reset_integrators()
            return s

    def execute(req: ExecutionRequest) -> int:
        with factory(req.index) as session:
            ep = run_episode(session, PolicySource(req.policy), req.goal, dataset=req.dataset,
                             teacher="policy", rules=EXECUTION_RULES, on_loop=req.on_loop,
                             on_tick=getattr(req, "on_tick", None),
                             meta={"purpose": "practice", "practice_index": req.index,
                                   "seed": args.seed, "policy": req.policy_info})
        if ep.run_id is None:
            raise AopiError("the execution was not recorded")
        return ep.run_id
    return execute


def build_loop(args: argparse.Namespace, execute: Executor | None = None) -> PracticeLoop:
    """The :class:`~aopi_hw.advise.practice.PracticeLoop` these options describe."""
    from aopi_hw.advise.practice import PracticeLoop, practice_goals

    if args.runs < 1:
        raise AopiError(f"--runs must be >= 1, got {args.runs}")
    size = args.practice_set if args.practice_set is not None else args.runs
    if size < args.runs:
        raise AopiError(f"--practice-set ({size}) must hold at least --runs ({args.runs}) goals")
    goals = practice_goals(args.seed, size)
    return PracticeLoop(args.dataset, goals, execute or make_executor(args), runs=args.runs,
                        seed=args.seed)


def run(args: argparse.Namespace) -> int:
    from aopi_hw.advise.app import AdviseApp
    from aopi_hw.cli.common import default_advisor, limits_from_args
    from aopi_hw.store.dataset import Dataset

    with Dataset.open(args.dataset, mode="r") as ds:
        if len(ds.training_set()[0]) == 0:
            raise AopiError(f"{args.dataset} holds no demonstrations yet: record some first "
                            "(aopi teach)")
    loop = build_loop(args)
    AdviseApp(args.dataset, None, loop, advisor=args.advisor or default_advisor(),
              execute_on_start=True, limits=limits_from_args(args)).run()
    print(f"practice: {len(loop.steps)} of {loop.runs} goals executed: runs "
          + ", ".join(str(s.run_id) for s in loop.steps))
    return 0
