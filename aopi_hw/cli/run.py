"""``aopi run``: execute the dataset's policy to a goal and store the execution for advice.

    aopi run --sim --goal 2.0,-1.5,-0.8 --dataset D.db [--json]
    aopi run --goal 2.0,-1.5,-0.8 --dataset D.db -i rmp_usb -c /dev/segway_rmp --max-linear 0.3

On a robot nothing moves until the operator arms it (Enter; space stops at any time;
``--arm deadman`` drives only while the pad's deadman is held; ``--arm now`` for scripts).
A live status line shows time, pose, speeds, distance and heading error, safety state and
loop health. A safety stop (E-stop, motors off, stale, stalled or implausible data) ends
the execution, is stored as ended by safety, and is printed loudly; the robot then stays
stopped until the operator re-arms (a new execution to the same goal) or quits.

Exit status: 0 the execution ended normally; 3 it ended in a safety stop; 130 stopped by
the operator (Ctrl-C, SIGTERM, the stop key); 1 an error (e.g. the link to the robot lost).
"""

from __future__ import annotations

import argparse
import sys
from functools import partial
from typing import TYPE_CHECKING

from aopi_hw.cli.common import (
    RUN_KEYS_HELP,
    OperatorQuit,
    add_policy_arguments,
    add_robot_arguments,
    apply_rt_options,
    arm_session,
    emit_json,
    goal_type,
    seed_type,
    session_factory,
    stop_on_signals,
)
from aopi_hw.errors import AopiError
from aopi_hw.store.ending import EndReason
from rmp_can.angles import wrap

if TYPE_CHECKING:
    from aopi_hw.control.episode import EpisodeResult
    from aopi_hw.control.loop import ActionSource, ControlLoop
    from aopi_hw.store.dataset import RunRecorder

EXIT_SAFETY_STOP = 3


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("run", help="execute the policy to a goal", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--goal", type=goal_type, required=True, help="goal X,Y,THETA (m, m, rad)")
    p.add_argument("--dataset", required=True, help="dataset file with demonstrations")
    p.add_argument("--seed", type=seed_type, default=0, help="emulator seed (with --sim)")
    p.add_argument("--no-store", action="store_true", help="do not store the execution")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    add_robot_arguments(p)
    add_policy_arguments(p)
    from aopi_hw.teleop.cli_support import add_teleop_arguments
    add_teleop_arguments(p)
    p.set_defaults(func=run)


def _print_result(ep: EpisodeResult, goal: tuple[float, float, float]) -> None:
    fp = ep.final_pose
    print(f"run {ep.run_id}: {ep.status} [{ep.result.reason}] after {ep.result.ticks} ticks "
          f"({ep.result.duration_s:.1f} s)")
    print(f"final pose ({fp[0]:.3f}, {fp[1]:.3f}, {wrap(fp[2]):.3f}); goal "
          f"({goal[0]:.3f}, {goal[1]:.3f}, {wrap(goal[2]):.3f})")
    rule = ("success" if ep.success else "failure") + (
        "" if ep.end.at_rest else f" (did not end at rest: {ep.end.reason.value})")
    print(f"position error {ep.position_error_m:.3f} m, heading error "
          f"{ep.heading_error_rad:.3f} rad: {rule}")


def run(args: argparse.Namespace) -> int:
    from aopi_hw.control.arming import ArmMode
    from aopi_hw.control.episode import run_episode
    from aopi_hw.control.sources import PolicySource
    from aopi_hw.experiment.evaluation import EXECUTION_RULES
    from aopi_hw.learning.derive import derive_policy
    from aopi_hw.store.dataset import Dataset
    from aopi_hw.teleop.cli_support import teleop_requested
    from aopi_hw.teleop.status_line import StatusLine
    if getattr(args, "arm", None) != ArmMode.DEADMAN and (
            teleop_requested(args) or args.pad_config or args.pad_preset):
        raise AopiError("--joystick, --keyboard, --pad-config and --pad-preset arm the run by "
                        "the pad's deadman: add --arm deadman")
    current: list[ControlLoop | None] = [None]
    sessions = session_factory(args, args.seed)     # checks the robot options first
    pad = None
    if getattr(args, "arm", None) == "deadman":
        from aopi_hw.teleop.cli_support import open_teleop_source
        from rmp_can.clock import MonotonicClock
        pad = open_teleop_source(args, MonotonicClock())
    apply_rt_options(args)
    episodes = []
    try:
        # read-only with --no-store; else the execution is written once the robot is open
        with Dataset.open(args.dataset, mode="r" if args.no_store else "w") as ds:
            derived = derive_policy(ds, fallback=args.out_of_support)
            try:
                session = sessions(0)
            except OperatorQuit as exc:
                print(f"aopi run: {exc}", file=sys.stderr)
                return 130
            with session, stop_on_signals(lambda: current[0]):
                while True:
                    source: ActionSource = PolicySource(derived.policy)
                    if pad is not None:
                        from aopi_hw.control.arming import DeadmanGate
                        source = DeadmanGate(source, pad)
                    live = not args.quiet and not args.json and not session.lockstep
                    status = StatusLine(sys.stderr, keys=RUN_KEYS_HELP if session.keys else
                                        None, banner="ARMED" if not session.simulated else None
                                        ) if live else None
                    # the callbacks bind this run's holder (a default argument, a bound
                    # method), not the loop variable: kept past the iteration, they never
                    # read the next run's recorder
                    recorder: list[RunRecorder | None] = [None]

                    def points(rec: list[RunRecorder | None] = recorder) -> int | None:
                        return rec[0].n_points if rec[0] else None

                    if status is not None:
                        status.points = points
                    try:
                        ep = run_episode(
                            session, source, args.goal, dataset=None if args.no_store else ds,
                            teacher="policy", rules=EXECUTION_RULES, on_status=status,
                            meta={"purpose": "practice", "seed": args.seed,
                                  "policy": derived.describe(),
                                  "limits": session.limits.to_dict()},
                            on_loop=lambda loop: current.__setitem__(0, loop),
                            on_recorder=partial(recorder.__setitem__, 0))
                    finally:
                        current[0] = None
                        if status is not None:
                            status.finish()
                    episodes.append(ep)
                    if ep.end.reason is EndReason.SAFETY_STOP:
                        print(f"\n*** SAFETY STOP: {ep.end.detail} ***\nthe robot was commanded "
                              f"zero and stays stopped; run {ep.run_id} is stored as ended by "
                              "safety (not a normal execution)", file=sys.stderr)
                        if session.keys is not None and arm_session(session, goal=args.goal,
                                                                    rearm=True):
                            continue
                    break
    finally:
        if pad is not None:
            pad.close()
    ep = episodes[-1]
    if args.json:
        out = ep.to_dict()
        out["policy"] = derived.describe()
        if len(episodes) > 1:
            out["earlier_runs"] = [e.to_dict() for e in episodes[:-1]]
        emit_json(out)
    else:
        for e in episodes:
            _print_result(e, args.goal)
    if ep.end.reason is EndReason.STOP_REQUESTED:
        return 130
    if ep.end.reason is EndReason.SAFETY_STOP:
        return EXIT_SAFETY_STOP
    if ep.end.reason is EndReason.TRANSPORT_ERROR:
        raise AopiError(f"the link to the robot failed: {ep.end.detail}")
    return 0
