"""``aopi teach``: record demonstrations (synthetic teacher, or a person with a joystick).

    aopi teach --sim --synthetic --goal 2.0,-1.5,-0.8 --dataset D.db
    aopi teach --sim --synthetic --demos 9 --seed 1 --dataset D.db   # the paper's seeding set
    aopi teach --joystick --goal 2.0,-1.5,-0.8 --dataset D.db -i socketcan -c can0
    aopi teach --keyboard --sim --realtime --goal 1,0,0 --dataset D.db

A person drives with the deadman held; the pad's start button starts recording, save ends
the run and keeps it, discard keeps it out of the dataset, abort ends it as aborted.
"""

from __future__ import annotations

import argparse
import sys
from functools import partial
from typing import TYPE_CHECKING, cast

import numpy as np

from aopi_hw.cli.common import (
    add_robot_arguments,
    apply_rt_options,
    emit_json,
    goal_type,
    seed_type,
    session_factory,
    stop_on_signals,
)
from aopi_hw.control.loop import TerminationRules
from aopi_hw.errors import AopiError
from aopi_hw.experiment.evaluation import TEACH_RULES, demo_session_seed, demonstration_goals
from aopi_hw.store.ending import EndReason, RunStatus
from aopi_hw.store.records import Teacher
from rmp_can.argtypes import int_range

if TYPE_CHECKING:
    from collections.abc import Callable

    from aopi_hw.control.episode import EpisodeResult
    from aopi_hw.control.loop import ActionSource, ControlLoop
    from aopi_hw.control.session import Session
    from aopi_hw.store.dataset import RunRecorder
    from aopi_hw.teleop.source import TeleopSource

#: A person ends a demonstration from the pad (save / discard / abort), or after 10 min.
TELEOP_RULES = TerminationRules(timeout_s=600.0, start_grace_s=float("inf"))


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("teach", help="record demonstrations", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True, help="dataset file (SQLite; created if missing, "
                   "once the robot and the input device are open)")
    p.add_argument("--synthetic", action="store_true",
                   help="the synthetic teacher (a smooth pose controller with human-like lag)")
    p.add_argument("--goal", type=goal_type, help="goal X,Y,THETA (m, m, rad)")
    p.add_argument("--demos", type=int_range(1, 10_000),
                   help="record N demonstrations to goals drawn uniformly within the paper's "
                   "bounds ([-0.33,4.5] m, [-4,0.17] m, [-3.1,1.1] rad)")
    p.add_argument("--seed", type=seed_type, default=0, help="seed for goals, teacher and emulator")
    p.add_argument("--json", action="store_true", help="print results as JSON")
    add_robot_arguments(p)
    from aopi_hw.teleop.cli_support import add_teleop_arguments
    add_teleop_arguments(p)
    p.set_defaults(func=run)


def goals_for(args: argparse.Namespace) -> np.ndarray:
    if args.goal is not None and args.demos is not None:
        raise AopiError("give either --goal or --demos, not both")
    if args.goal is not None:
        return np.asarray([args.goal])
    if args.demos is None:
        raise AopiError("give --goal X,Y,THETA or --demos N")
    return demonstration_goals(args.seed, args.demos)


def make_source(args: argparse.Namespace, session: Session, i: int,
                pad: TeleopSource | None) -> ActionSource | None:
    from aopi_hw.control.sources import SyntheticTeacher
    if args.synthetic:
        return SyntheticTeacher(seed=demo_session_seed(args.seed, i),
                                pose_provider=session.ground_truth)
    return pad


def run(args: argparse.Namespace) -> int:
    from aopi_hw.store.dataset import Dataset
    from aopi_hw.teleop.cli_support import teleop_requested

    person = teleop_requested(args)
    if not person and (args.pad_config or args.pad_preset):
        raise AopiError("--pad-config and --pad-preset are for a person driving: add "
                        "--joystick [PATH|NAME] or --keyboard")
    if person == args.synthetic:
        raise AopiError("choose the teacher: --synthetic, or --joystick [PATH|NAME] / --keyboard")
    if person and args.sim and not args.realtime:
        raise AopiError("a person drives in real time: add --realtime to --sim")
    goals = goals_for(args)
    if person and getattr(args, "arm", None) is None:
        args.arm = "deadman"      # a person's demonstration is armed by the pad's deadman
    # Every precondition before the dataset is created or written: the file is one we may
    # write, the input device opens, the robot connection opens.
    Dataset.check_path(args.dataset, "c")
    sessions = session_factory(args, demo_session_seed(args.seed, 0))
    pad = None
    if person:
        from aopi_hw.teleop.cli_support import open_teleop_source
        from rmp_can.clock import MonotonicClock
        pad = open_teleop_source(args, MonotonicClock())
    try:
        first = sessions(0)
        try:
            apply_rt_options(args)
            return _record(args, goals, sessions, first, pad, person)
        finally:
            first.close()
    finally:
        if pad is not None:
            pad.close()


def _record(args: argparse.Namespace, goals: np.ndarray, sessions: Callable[[int], Session],
            first: Session, pad: TeleopSource | None, person: bool) -> int:
    from aopi_hw.control.episode import run_episode
    from aopi_hw.store.dataset import Dataset

    results: list[EpisodeResult] = []
    current: list[ControlLoop | None] = [None]
    with Dataset.open(args.dataset, mode="c") as ds, stop_on_signals(lambda: current[0]):
        for i, goal in enumerate(goals):
            with (first if i == 0 else sessions(i)) as session:
                # never None: run() refuses both --synthetic and a pad, and neither
                source = cast("ActionSource", make_source(args, session, i, pad))
                teacher: Teacher = "synthetic" if args.synthetic else "human"
                status = None
                # the callbacks bind this demonstration's holder (a default argument, a
                # bound method), not the loop variable
                recorder: list[RunRecorder | None] = [None]

                def points(rec: list[RunRecorder | None] = recorder) -> int:
                    return rec[0].n_points if rec[0] is not None else 0

                if person:
                    from aopi_hw.teleop.status_line import StatusLine
                    status = StatusLine(sys.stderr, points=points,
                                        keys="deadman=drive start=rec")
                try:
                    ep = run_episode(
                        session, source, tuple(goal), dataset=ds, teacher=teacher,
                        rules=TELEOP_RULES if person else TEACH_RULES,
                        meta={"seed": args.seed, "index": i}, on_status=status,
                        on_loop=lambda loop: current.__setitem__(0, loop),
                        on_recorder=partial(recorder.__setitem__, 0),
                        record_if=(lambda rec: bool((rec.extra or {}).get("recording")))
                        if person else None)
                finally:
                    current[0] = None
                    if status is not None:
                        status.finish()
            results.append(ep)
            if not args.json:
                stored = ep.points_stored or 0
                note = "" if ep.status == RunStatus.COMPLETE or not stored else " (not in D)"
                print(f"demo {i + 1}/{len(goals)}: run {ep.run_id} {ep.status} "
                      f"[{ep.result.reason}], {stored} points stored{note}")
                print(f"  goal ({goal[0]:.2f}, {goal[1]:.2f}, {goal[2]:.2f}): "
                      f"e_xy {ep.position_error_m:.3f} m, e_theta {ep.heading_error_rad:.3f} rad")
            if ep.end.reason is EndReason.STOP_REQUESTED:
                break
            if ep.end.reason in (EndReason.TRANSPORT_ERROR, EndReason.SOURCE_ERROR) or \
                    (ep.end.reason is EndReason.SOURCE_DONE and ep.end.detail == "device_lost"):
                break  # the robot or the input device is gone: the next demonstration cannot run
    if args.json:
        emit_json([e.to_dict() for e in results])
    return exit_code(results)


def exit_code(results: list[EpisodeResult]) -> int:
    """130 after a stop request; 1 (with one line on stderr) when the robot connection or
    the input device was lost; else 0."""
    if any(e.end.reason is EndReason.STOP_REQUESTED for e in results):
        return 130
    lost = [e for e in results
            if e.end.reason in (EndReason.TRANSPORT_ERROR, EndReason.SOURCE_ERROR)
            or (e.end.reason is EndReason.SOURCE_DONE and e.end.detail == "device_lost")]
    if lost:
        e = lost[-1]
        print(f"aopi teach: error: run {e.run_id} ended {e.end}: recorded as {e.status}",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    from aopi_hw.cli import main
    sys.exit(main(["teach", *sys.argv[1:]]))
