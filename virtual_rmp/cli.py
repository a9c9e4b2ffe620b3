"""``virtual-rmp``: run the emulated Segway RMP in real time on a bus, a pty or socketcand.

Examples::

    virtual-rmp --pty-link /tmp/rmp                     # RMP USB protocol on a pty
    virtual-rmp --socketcand 127.0.0.1:29536             # python-can socketcand clients
    virtual-rmp --interface socketcan --channel vcan0    # any python-can bus
    virtual-rmp --pty-link /tmp/rmp --drop-fraction 0.2 --duration 30

    virtual-rmp --pty-link /tmp/rmp --only-ids 0x402,0x407 --burst missing 5 10
    virtual-rmp --pty-link /tmp/rmp --burst frozen_encoders 3 15 --burst estop 20 1

Prints one line ``ready <what> <where>`` on stdout once serving. Fault changes while
running: one JSON object per line on stdin, e.g. ``{"drop_fraction": 0.5}``,
``{"estop": true}``, ``{"estop_for_s": 1.0}`` (E-stop now, released after 1 s),
``{"report_pitch_rad": 1.5}`` or ``{"missing_ids": ["0x401"], "missing_for_s": 3}``.
Stops on SIGINT/SIGTERM, at ``--duration``, or on ``{"quit": true}``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import selectors
import signal
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

from rmp_can.argtypes import int_range, non_negative_seconds, positive_seconds
from rmp_can.cli import framework
from rmp_can.cli.framework import plain_help
from rmp_can.errors import ConfigurationError, RMPError
from rmp_can.units import PROFILES
from virtual_rmp.faults import BURST_KINDS, FAULTABLE_IDS, FaultConfig, burst, parse_ids
from virtual_rmp.node import CanPort, RealTimeRunner, VirtualRMP

log = logging.getLogger("virtual_rmp.cli")




def _ids_arg(text: str) -> list[int]:
    try:
        return parse_ids(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser() -> argparse.ArgumentParser:
    ap = framework.Parser(prog="virtual-rmp", description=__doc__.splitlines()[0],
                          formatter_class=argparse.RawDescriptionHelpFormatter,
                          epilog="\n".join(__doc__.splitlines()[2:]))
    where = ap.add_argument_group("where to attach (one of)")
    where.add_argument("--pty-link", metavar="PATH",
                       help="serve the RMP USB protocol on a pty; PATH becomes a symlink to it")
    where.add_argument("--socketcand", metavar="HOST:PORT",
                       help="serve a socketcand endpoint (loopback only; port 0 = any)")
    where.add_argument("--interface", "-i", help="python-can interface (e.g. socketcan, virtual)")
    where.add_argument("--channel", "-c", help="python-can channel (e.g. vcan0)")
    where.add_argument("--bitrate", "-b", type=int_range(1, 10_000_000),
                       help="python-can bitrate (the RMP: 500000)")
    ap.add_argument("--socketcand-channel", default="can0", help="channel name socketcand serves")
    ap.add_argument("--model", default="rmp200", choices=sorted(PROFILES),
                    help="RMP model profile: its scale factors, track and limits (default rmp200)")
    ap.add_argument("--seed", type=int_range(0, 2**63 - 1), default=0,
                    help="seed of the emulator's noise and of random faults; the same seed "
                         "replays the same run (default 0)")
    ap.add_argument("--mode", default="balance",
                    choices=("disabled", "tractor", "balance", "power_down"),
                    help="operational mode at power-up, as 0x406 reports it (default balance; "
                         "changeable with rmp-can config mode)")
    ap.add_argument("--duration", type=positive_seconds, help="stop after this many seconds")
    ap.add_argument("--log-level", default="WARNING", type=str.upper,
                    choices=("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"),
                    help="Python logging level: DEBUG, INFO, WARNING (default), ERROR")
    framework.add_debug_argument(ap)
    f = ap.add_argument_group("faults (also settable while running via JSON lines on stdin)")
    f.add_argument("--drop-fraction", type=float, default=0.0, metavar="F",
                   help="drop this fraction (0-1) of the frames it sends")
    f.add_argument("--duplicate-fraction", type=float, default=0.0, metavar="F",
                   help="send this fraction (0-1) of its frames twice")
    f.add_argument("--reorder-fraction", type=float, default=0.0, metavar="F",
                   help="hold back this fraction (0-1) of its frames and send each after the next")
    f.add_argument("--corrupt-fraction", type=float, default=0.0, metavar="F",
                   help="damage this fraction (0-1) of its frames (USB: a wrong checksum byte; "
                        "CAN: a truncated payload)")
    f.add_argument("--delay", type=non_negative_seconds, default=0.0, metavar="SECONDS",
                   dest="delay_s", help="hold every frame this long before sending it (default 0)")
    f.add_argument("--drop-burst", nargs=2, type=non_negative_seconds, action="append",
                   default=[], metavar=("START_S", "DURATION_S"),
                   help="send nothing from START_S for DURATION_S seconds (repeatable)")
    f.add_argument("--silent", action="store_true", help="send no status, obey commands")
    f.add_argument("--bus-off", action="store_true", help="send error frames instead of status")
    f.add_argument("--stuck-encoder", choices=("left", "right"),
                   help="this wheel's encoder stops counting (its speed reads 0, its integrator "
                        "stops)")
    f.add_argument("--low-battery", action="store_true",
                   help="report the powerbase battery below its minimum voltage")
    f.add_argument("--estop", action="store_true",
                   help="start with the E-stop open: motors disabled, the E-stop flag set in 0x680")
    f.add_argument("--motors-off", action="store_true",
                   help="motors disabled without the E-stop")
    f.add_argument("--frozen-encoders", action="store_true",
                   help="integrators and wheel speeds frozen, servo-frame counter counting")
    f.add_argument("--missing-ids", type=_ids_arg, metavar="IDS", default=None,
                   help="status ids that stop arriving, e.g. 0x401,0x680")
    f.add_argument("--only-ids", type=_ids_arg, metavar="IDS", default=None,
                   help="the status ids that keep arriving (all others go missing)")
    f.add_argument("--undecodable-ids", type=_ids_arg, metavar="IDS", default=[],
                   help="status ids sent in a form the codec refuses, e.g. 0x406")
    f.add_argument("--report-pitch-rad", type=float, metavar="RAD",
                   help="0x401 reports this pitch (e.g. 1.5: the base has fallen)")
    f.add_argument("--report-battery-v", type=float, metavar="V",
                   help="0x406 reports this powerbase voltage (e.g. 0 or 900)")
    f.add_argument("--report-wheel-speed-mps", type=float, metavar="MPS",
                   help="0x402 reports this speed for both wheels (e.g. 98)")
    f.add_argument("--integrator-jump-m", type=float, default=0.0, metavar="M",
                   help="added to the reported wheel and fore/aft integrators")
    f.add_argument("--burst", nargs=3, action="append", default=[],
                   metavar=("KIND", "START_S", "DURATION_S"),
                   help="a time window of a fault (" + ", ".join(BURST_KINDS) + "); a "
                        "valued fault given with windows applies only inside them")
    return plain_help(ap)


def _bursts(args: argparse.Namespace) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    for kind, start, duration in args.burst:
        if kind not in BURST_KINDS:
            raise ValueError(f"--burst: unknown fault {kind!r}; choose one of "
                             + ", ".join(BURST_KINDS))
        try:
            window = burst(float(start), float(duration))
        except ValueError as exc:
            raise ValueError(f"--burst {kind}: {exc}") from None
        out.setdefault(f"{kind}_bursts", []).append(window)
    return out


def faults_from_args(args: argparse.Namespace) -> FaultConfig:
    if args.missing_ids is not None and args.only_ids is not None:
        raise ValueError("give --missing-ids or --only-ids, not both")
    missing = args.missing_ids or []
    if args.only_ids is not None:
        missing = sorted(FAULTABLE_IDS - set(args.only_ids))
    bursts = _bursts(args)
    bursts["drop_bursts"] = [burst(s, d) for s, d in args.drop_burst] + \
        bursts.get("drop_bursts", [])
    return FaultConfig(drop_fraction=args.drop_fraction,
                       duplicate_fraction=args.duplicate_fraction,
                       reorder_fraction=args.reorder_fraction,
                       corrupt_fraction=args.corrupt_fraction, delay_s=args.delay_s,
                       silent=args.silent, bus_off=args.bus_off,
                       stuck_encoder=args.stuck_encoder, low_battery=args.low_battery,
                       estop=args.estop, motors_off=args.motors_off,
                       frozen_encoders=args.frozen_encoders, missing_ids=missing,
                       undecodable_ids=args.undecodable_ids,
                       report_pitch_rad=args.report_pitch_rad,
                       report_battery_v=args.report_battery_v,
                       report_wheel_speed_mps=args.report_wheel_speed_mps,
                       integrator_jump_m=args.integrator_jump_m, **bursts)


def open_port(args: argparse.Namespace) -> tuple[Any, str]:
    """The transport and the ready-line description of where it is."""
    chosen = [x for x in (args.pty_link, args.socketcand) if x] + \
        (["bus"] if args.interface or args.channel else [])
    if len(chosen) > 1:
        raise ConfigurationError("choose one of --pty-link, --socketcand, --interface")
    if args.pty_link:
        from virtual_rmp.serve import PtyPort
        port = PtyPort(os.path.abspath(args.pty_link))
        return port, f"pty {port.path} {port.slave_name}"
    if args.socketcand:
        from virtual_rmp.serve import SocketcandPort, parse_hostport
        host, p = parse_hostport(args.socketcand)
        sport = SocketcandPort(host, p, channel=args.socketcand_channel)
        return sport, (f"socketcand {sport.address[0]}:{sport.address[1]} "
                       f"{args.socketcand_channel}")
    import can
    kwargs: dict[str, Any] = {}
    if args.interface:
        kwargs["interface"] = args.interface
    if args.channel:
        kwargs["channel"] = args.channel
    if args.bitrate:
        kwargs["bitrate"] = args.bitrate
    bus = can.Bus(**kwargs)     # python-can's own config lookup fills in what is missing
    return CanPort(bus, own=True), f"bus {bus.channel_info}"


def _stdin_faults(runner: RealTimeRunner, node: VirtualRMP, stop: threading.Event) -> None:
    """Apply JSON-line fault changes from stdin until EOF or stop."""
    try:
        sel = selectors.DefaultSelector()
        sel.register(sys.stdin, selectors.EVENT_READ)
    except (ValueError, OSError, PermissionError):
        return
    while not stop.is_set():
        if not sel.select(timeout=0.2):
            continue
        line = sys.stdin.readline()
        if not line:
            return
        line = line.strip()
        if not line:
            continue
        try:
            obj = json.loads(line)
            if not isinstance(obj, dict):
                raise ValueError("expected a JSON object")
            if obj.pop("quit", False):
                stop.set()
                return
            with runner.lock:
                node.update_faults(obj)
            print(f"faults {json.dumps(obj)}", flush=True)
        except (ValueError, KeyError, TypeError) as exc:
            print(f"error {exc}", file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    """The ``virtual-rmp`` command: one line on stderr and a non-zero exit for every error
    (usage errors 2, the rest 1); the traceback only with ``--debug``."""
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(framework.join_negative_values(parser, argv))
    framework.configure_logging(args.log_level, args.debug,
                                "%(asctime)s %(name)s %(levelname)s %(message)s")
    return framework.guard("virtual-rmp", lambda: _serve(args), (RMPError, ValueError),
                           debug=args.debug)


def _serve(args: argparse.Namespace) -> int:
    try:
        faults = faults_from_args(args)
        port, where = open_port(args)
    except (ValueError, RMPError) as exc:
        print(f"virtual-rmp: error: {framework.one_line(exc)}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    node = VirtualRMP(port, profile=args.model, seed=args.seed, mode=args.mode, faults=faults,
                      close_port=True)
    runner = RealTimeRunner(node)
    try:
        runner.start()
        print(f"ready {where}", flush=True)
        reader = threading.Thread(target=_stdin_faults, args=(runner, node, stop), daemon=True)
        reader.start()
        t_end = None if args.duration is None else time.monotonic() + args.duration
        while not stop.is_set():
            if t_end is not None and time.monotonic() >= t_end:
                break
            if runner.error is not None:
                print(f"virtual-rmp: emulator stopped: {runner.error}", file=sys.stderr)
                return 1
            stop.wait(0.05)
    finally:
        stop.set()
        runner.stop()
        node.close()
        for s, h in old.items():
            signal.signal(s, h)
    return 0


if __name__ == "__main__":
    sys.exit(main())
