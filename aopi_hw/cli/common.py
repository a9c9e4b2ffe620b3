"""Options and helpers shared by the aopi subcommands."""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
from collections.abc import Iterator
from typing import Any

from aopi_hw.errors import AopiError, InvalidGoalError
from aopi_hw.observation import check_workspace, parse_goal
from rmp_can.cli.framework import int_range

#: argparse type of ``--seed``: a whole number >= 0 (numpy's generators refuse negatives).
seed_type = int_range(0, 2**63 - 1)


def goal_type(text: str) -> tuple[float, float, float]:
    """argparse type for ``X,Y,THETA`` (m, m, rad): finite and within the workspace
    (:func:`aopi_hw.observation.check_workspace`). A leading minus works in every form
    (``--goal -1,0,0``; the CLI framework joins such values to their option)."""
    try:
        g = check_workspace(parse_goal(text))
    except InvalidGoalError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return (g.x_m, g.y_m, g.theta_rad)


def add_robot_arguments(p: argparse.ArgumentParser) -> None:
    """``--sim`` (the emulated robot, lockstep unless ``--realtime``) or bus options."""
    from rmp_can.bus import add_bus_arguments

    g = p.add_argument_group("robot", "the emulated robot (--sim) or a real one (bus options)")
    g.add_argument("--sim", action="store_true",
                   help="use the emulated RMP in this process (no hardware)")
    g.add_argument("--realtime", action="store_true",
                   help="with --sim: run on the real clock instead of lockstep")
    g.add_argument("--model", default="rmp200", help="RMP model profile (default rmp200)")
    g.add_argument("--mode", default="balance", choices=("balance", "tractor"),
                   help="with --sim: the emulated robot's operational mode")
    g.add_argument("--can-log", metavar="FILE", default=None,
                   help="log the raw CAN traffic with python-can (.log candump, .blf, .asc)")
    g.add_argument("--rt", action="store_true",
                   help="real-time setup where permitted: SCHED_FIFO, mlockall, gc.freeze "
                        "(each logged as applied or refused, never fatal)")
    g.add_argument("--rt-priority", type=int_range(1, 99), default=50, metavar="P",
                   help="SCHED_FIFO priority with --rt (1-99, default 50)")
    g.add_argument("--cpu", type=int_range(0, 4095), action="append", metavar="N",
                   help="with --rt: pin the control process to CPU N (repeatable)")
    add_bus_arguments(p)


def add_policy_arguments(p: argparse.ArgumentParser) -> None:
    """How the derived policy answers far from its data (see aopi_hw.evaluation)."""
    p.add_argument("--out-of-support", choices=("kernel", "zero", "nearest"), default="kernel",
                   help="far from the data: the kernel average as the paper's LWL (default), "
                        "zero (stop), or the nearest point's action; flagged per tick either way")


def apply_rt_options(args: argparse.Namespace) -> list[Any]:
    """Apply ``--rt`` (when given) and print what was applied or refused to stderr."""
    if not getattr(args, "rt", False):
        return []
    from aopi_hw.rt import apply_realtime
    steps = apply_realtime(priority=args.rt_priority, cpus=set(args.cpu) if args.cpu else None)
    for st in steps:
        print(f"real-time {st.name}: {'applied' if st.applied else 'refused'}: {st.detail}",
              file=sys.stderr)
    return steps


def session_factory(args: argparse.Namespace, base_seed: int) -> Any:
    """A function i -> a fresh Session (sim: a new emulated robot per episode at the
    origin, seeded base_seed + i; robot: the one robot, odometry reset per episode)."""
    from aopi_hw.session import open_robot, open_sim

    if args.sim:
        def make(i: int) -> Any:
            return open_sim(seed=base_seed + i, model=args.model, mode=args.mode,
                            realtime=args.realtime, can_log=_log_name(args, i))
        return make
    if not (getattr(args, "interface", None) or getattr(args, "channel", None)):
        import os
        if not os.environ.get("CAN_INTERFACE") and not os.path.exists(os.path.expanduser("~/.canrc")):
            raise AopiError("no robot given: pass --sim for the emulated robot, or bus options "
                            "(-i/--interface, -c/--channel) for a real one")

    def make_robot(i: int) -> Any:
        s = open_robot(args, model=args.model, can_log=_log_name(args, i))
        if i > 0:
            input(f"place the robot at the start pose for episode {i + 1} and press Enter ")
        s.driver.reset_integrators()
        return s
    return make_robot


def _log_name(args: argparse.Namespace, i: int) -> str | None:
    """``--can-log run.blf`` for episode 0; ``run-1.blf``, ``run-2.blf``... after it."""
    path = getattr(args, "can_log", None)
    if not path or i == 0:
        return path
    import os
    stem, ext = os.path.splitext(path)
    return f"{stem}-{i}{ext}"


@contextlib.contextmanager
def stop_on_signals(get_loop: Any) -> Iterator[None]:
    """SIGINT/SIGTERM ask the running loop for a zero command and a clean exit."""
    def handler(signum: int, _frame: Any) -> None:
        loop = get_loop()
        if loop is not None:
            loop.request_stop(signal.Signals(signum).name)
        else:
            raise KeyboardInterrupt
    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def emit_json(obj: Any) -> None:
    json.dump(obj, sys.stdout, indent=2)
    sys.stdout.write("\n")


def dataset_argument(p: argparse.ArgumentParser) -> None:
    """``--dataset FILE`` (default ``$AOPI_DATASET``)."""
    import os
    p.add_argument("--dataset", default=os.environ.get("AOPI_DATASET"),
                   help="dataset file (default $AOPI_DATASET)")


def dataset_path(args: argparse.Namespace) -> str:
    if not args.dataset:
        raise AopiError("no dataset: pass --dataset D.db or set AOPI_DATASET")
    return str(args.dataset)


def who_argument(p: argparse.ArgumentParser) -> None:
    """``--by NAME``: who makes a change (default $AOPI_ADVISOR or the login name)."""
    p.add_argument("--by", default=None, metavar="NAME",
                   help="who makes the change (default $AOPI_ADVISOR or the login name)")


def who(args: argparse.Namespace) -> str:
    from aopi_hw.cli.advise import default_advisor
    name = args.by if args.by is not None else default_advisor()
    if not name.strip():
        raise AopiError("--by needs a name")
    return name
