"""Options and helpers shared by the aopi subcommands."""

from __future__ import annotations

import argparse
import contextlib
import getpass
import json
import os
import signal
import sys
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, cast

from aopi_hw.control.arming import ArmMode
from aopi_hw.errors import AopiError, InvalidGoalError
from aopi_hw.learning.observation import check_workspace, parse_goal
from aopi_hw.store.records import JSONDict
from rmp_can.argtypes import int_range
from rmp_can.limits import MotionLimits

if TYPE_CHECKING:
    from types import FrameType

    from aopi_hw.control.arming import Keys
    from aopi_hw.control.loop import ControlLoop
    from aopi_hw.control.rt import RTStep
    from aopi_hw.control.session import Session
    from aopi_hw.store.dataset import Dataset
    from aopi_hw.teleop.keyboard import TerminalKeys

#: argparse type of ``--seed``: a whole number >= 0 (numpy's generators refuse negatives).
seed_type = int_range(0, 2**63 - 1)


def goal_type(text: str) -> tuple[float, float, float]:
    """argparse type for ``X,Y,THETA`` (m, m, rad): finite and within the workspace
    (:func:`aopi_hw.learning.observation.check_workspace`). A leading minus works in every form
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
    g.add_argument("--stale-after", type=_stale_window, default=None, metavar="S",
                   help="on a robot: a required status message older than this stops it "
                        "(default 0.1 s = 10 status cycles; at most 1 s)")
    g.add_argument("--rt-priority", type=int_range(1, 99), default=50, metavar="P",
                   help="SCHED_FIFO priority with --rt (1-99, default 50)")
    g.add_argument("--cpu", type=int_range(0, 4095), action="append", metavar="N",
                   help="with --rt: pin the control process to CPU N (repeatable)")
    g.add_argument("--arm", choices=[m.value for m in ArmMode], default=None,
                   help="on a robot nothing moves until armed: key = press Enter in this "
                        "terminal (the default; space stops), deadman = while the pad's "
                        "deadman is held (aopi run), now = armed by this option (scripts, CI). "
                        "--sim is armed (now) by default")
    add_bus_arguments(p)
    add_limit_arguments(p)


def _stale_window(text: str) -> float:
    from rmp_can.argtypes import positive_seconds
    v = positive_seconds(text)
    if v > 1.0:
        raise argparse.ArgumentTypeError(f"{text!r}: a staleness window over 1 s is not safe "
                                         "(the RMP's own watchdog is 0.4 s)")
    return v


def add_policy_arguments(p: argparse.ArgumentParser) -> None:
    """How the derived policy answers far from its data (see aopi_hw.experiment.evaluation)."""
    p.add_argument("--out-of-support", choices=("kernel", "zero", "nearest"), default="kernel",
                   help="far from the data: the kernel average as the paper's LWL (default), "
                        "zero (stop), or the nearest point's action; flagged per tick either way")


def apply_rt_options(args: argparse.Namespace) -> list[RTStep]:
    """Apply ``--rt`` (when given) and print what was applied or refused to stderr."""
    if not getattr(args, "rt", False):
        return []
    from aopi_hw.control.rt import apply_realtime
    steps = apply_realtime(priority=args.rt_priority, cpus=set(args.cpu) if args.cpu else None)
    for st in steps:
        print(f"real-time {st.name}: {'applied' if st.applied else 'refused'}: {st.detail}",
              file=sys.stderr)
    return steps


def add_limit_arguments(p: argparse.ArgumentParser) -> None:
    """``--max-linear``, ``--max-yaw-rate`` and ``--limits FILE``: the session's one set of
    motion limits (the driver clamps the wire to them, the safety layer, the operators and
    the teacher respect them)."""
    g = p.add_argument_group("limits", "motion limits for the driver, the safety layer, the "
                                       "operators and the teacher (default 1.0 m/s, 1.0 rad/s)")
    g.add_argument("--max-linear", type=float, default=None, metavar="M/S",
                   help="largest forward/backward speed, e.g. 0.3 for a first run on hardware")
    g.add_argument("--max-yaw-rate", type=float, default=None, metavar="RAD/S",
                   help="largest turn rate")
    g.add_argument("--limits", default=None, metavar="FILE.toml",
                   help="a TOML file with a [limits] table (max_linear_mps, max_yaw_rate_radps, "
                        "max_linear_accel_mps2, max_yaw_accel_radps2); options above win")


def limits_from_args(args: argparse.Namespace) -> MotionLimits:
    """The session's :class:`~rmp_can.limits.MotionLimits` from the options (and file)."""
    settings: JSONDict = {}
    path = getattr(args, "limits", None)
    if path:
        import tomllib
        try:
            with open(path, "rb") as fh:
                table = tomllib.load(fh)
        except OSError as exc:
            raise AopiError(f"cannot read the limits file {path}: {exc.strerror}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise AopiError(f"{path}: not valid TOML: {exc}") from exc
        limits = table.get("limits", table)
        if not isinstance(limits, dict):
            raise AopiError(f"{path}: want a [limits] table")
        settings.update(limits)
    if getattr(args, "max_linear", None) is not None:
        settings["max_linear_mps"] = args.max_linear
    if getattr(args, "max_yaw_rate", None) is not None:
        settings["max_yaw_rate_radps"] = args.max_yaw_rate
    for k, v in settings.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise AopiError(f"limit {k} must be a number, got {v!r}")
    from rmp_can.errors import ConfigurationError
    try:
        return MotionLimits.for_profile(getattr(args, "model", "rmp200"), **settings)
    except ConfigurationError as exc:
        raise AopiError(str(exc)) from None


def session_factory(args: argparse.Namespace, base_seed: int) -> Callable[[int], Session]:
    """A function i -> a fresh Session (sim: a new emulated robot per episode at the
    origin, seeded base_seed + i; robot: the one robot, odometry reset per episode). The
    robot's bus configuration is checked here, before anything is opened or created."""
    from aopi_hw.control.session import open_robot, open_sim

    limits = limits_from_args(args)
    if args.sim:
        def make(i: int) -> Session:
            return open_sim(seed=base_seed + i, model=args.model, mode=args.mode,
                            realtime=args.realtime, can_log=_log_name(args, i), limits=limits)
        return make
    from rmp_can.bus import resolve_bus_configs
    from rmp_can.errors import ConfigurationError
    try:
        resolve_bus_configs(args)
    except ConfigurationError as exc:
        if getattr(args, "interface", None) or getattr(args, "channel", None):
            raise AopiError(str(exc)) from None
        raise AopiError("no robot given: pass --sim for the emulated robot, or bus options "
                        "(-i/--interface, -c/--channel; or CAN_INTERFACE, ~/.canrc) for a "
                        "real one") from None

    mode = arm_mode(args)
    keys = open_console(mode)

    def make_robot(i: int) -> Session:
        s = open_robot(args, model=args.model, can_log=_log_name(args, i), limits=limits,
                       stale_after_s=getattr(args, "stale_after", None) or 0.1)
        try:
            s.keys = keys
            if i > 0 and mode is not ArmMode.KEY:
                input(f"place the robot at the start pose for episode {i + 1} and press Enter ")
            s.driver.reset_integrators()
            if mode is ArmMode.KEY and not arm_session(s, i):
                s.close()
                raise OperatorQuit("the operator quit before arming; nothing moved")
            if mode is ArmMode.NOW:
                print("robot ARMED by --arm now: it moves as soon as the run starts "
                      "(Ctrl-C stops it)", file=sys.stderr)
        except BaseException:
            s.close()
            raise
        return s
    return make_robot


class OperatorQuit(AopiError):
    """The operator quit at the arming prompt (exit status 130)."""


def arm_mode(args: argparse.Namespace) -> ArmMode:
    """``--arm``, defaulting to ``now`` for --sim and ``key`` for a robot; ``key`` needs a
    terminal (checked before anything is opened)."""
    given = getattr(args, "arm", None)
    mode = (ArmMode(given) if given else
            ArmMode.NOW if getattr(args, "sim", False) else ArmMode.KEY)
    if mode is ArmMode.KEY and not getattr(args, "sim", False):
        from aopi_hw.teleop.keyboard import TerminalKeys
        if not TerminalKeys.available():
            raise AopiError("nothing moves on a robot until the operator arms it, and stdin is "
                            "not a terminal to press Enter in: run this in a terminal, or pass "
                            "--arm now to arm it from the command line")
    if mode is ArmMode.DEADMAN and not (getattr(args, "joystick", None)
                                  or getattr(args, "keyboard", False)):
        raise AopiError("--arm deadman needs the pad: add --joystick [PATH|NAME] (or --keyboard)")
    return mode


def open_console(mode: ArmMode) -> TerminalKeys | None:
    """The operator's keys (Enter arms, space stops) for ``--arm key``, else None."""
    if mode is not ArmMode.KEY:
        return None
    from aopi_hw.teleop.keyboard import TerminalKeys
    return TerminalKeys(name="console")


RUN_KEYS_HELP = "space=STOP"


def arm_session(session: Session, i: int = 0, *,
                goal: tuple[float, float, float] = (0.0, 0.0, 0.0), rearm: bool = False) -> bool:
    """Hold the robot at zero until the operator presses Enter (True) or quits (False)."""
    from aopi_hw.control.arming import hold_until_armed
    from aopi_hw.teleop.status_line import StatusLine
    what = "re-arm (a new execution)" if rearm else (
        "arm" if i == 0 else f"arm episode {i + 1} (robot at its start pose?)")
    status = StatusLine(sys.stderr, banner="NOT ARMED", keys=f"[Enter] {what} [q] quit")
    try:
        # called only on a session with the console's keys (--arm key)
        keys = cast("Keys", session.keys)
        return hold_until_armed(session.driver, session.clock, keys, goal,
                                on_status=status, on_refused=status.message,
                                clear_faults=rearm)
    finally:
        status.finish()


def _log_name(args: argparse.Namespace, i: int) -> str | None:
    """``--can-log run.blf`` for episode 0; ``run-1.blf``, ``run-2.blf``... after it."""
    path = getattr(args, "can_log", None)
    if not path or i == 0:
        return path
    import os
    stem, ext = os.path.splitext(path)
    return f"{stem}-{i}{ext}"


@contextlib.contextmanager
def stop_on_signals(get_loop: Callable[[], ControlLoop | None]) -> Iterator[None]:
    """SIGINT, SIGTERM, SIGHUP (the terminal or ssh session lost) and SIGQUIT ask the running
    loop for a zero command and a clean exit: the run is closed with the signal as its end."""
    def handler(signum: int, _frame: FrameType | None) -> None:
        loop = get_loop()
        if loop is not None:
            loop.request_stop(signal.Signals(signum).name)
        else:
            raise KeyboardInterrupt
    old = {s: signal.signal(s, handler)
           for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def open_dataset_read_only(path: str) -> Dataset:
    """Open an existing dataset for reading only (``aopi show``, ``aopi export``).

    Uses the dataset's read-only mode where it has one (``Dataset.open_readonly``); never
    creates a file."""
    from aopi_hw.store.dataset import Dataset

    open_readonly = getattr(Dataset, "open_readonly", None)
    if open_readonly is not None:
        return cast("Dataset", open_readonly(path))  # Dataset.open_readonly returns one
    return Dataset.open(path, create=False)


def emit_json(obj: object) -> None:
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


def default_advisor() -> str:
    """The advisor recorded with advice: $AOPI_ADVISOR, else the login name."""
    try:
        return os.environ.get("AOPI_ADVISOR") or getpass.getuser() or "advisor"
    except Exception:  # no login name in some containers
        return "advisor"


def who(args: argparse.Namespace) -> str:
    name = args.by if args.by is not None else default_advisor()
    if not name.strip():
        raise AopiError("--by needs a name")
    return name
