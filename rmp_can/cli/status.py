"""``rmp-can status``: wait for one complete status cycle and print the robot state.

Exit status 0 with the state on stdout; 1 with a clear message on stderr when no complete
cycle arrives within ``--timeout`` seconds.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

from rmp_can.argtypes import positive_seconds
from rmp_can.bus import add_bus_arguments
from rmp_can.driver import RMPDriver, RMPState
from rmp_can.units import PROFILES

DEG_PER_RAD = 180.0 / math.pi


def add_model_argument(parser: argparse.ArgumentParser) -> None:
    """``--model`` (shared by the driver subcommands)."""
    parser.add_argument("--model", default="rmp200", choices=sorted(PROFILES),
                        help="RMP model profile for the scale factors (default rmp200)")


def add_parser(sub: Any) -> None:
    p = sub.add_parser("status", help="print the robot state from one status cycle",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
    add_model_argument(p)
    p.add_argument("--json", action="store_true", help="print the state as one JSON object")
    p.add_argument("--timeout", type=positive_seconds, default=2.0, metavar="S",
                   help="seconds to wait for a complete status cycle (default 2)")
    p.set_defaults(func=run)


def format_state(s: RMPState) -> str:
    """A human-readable, multi-line view of a state."""
    faults = ", ".join(s.faults) if s.faults else "none"
    sw1 = "-" if s.status_word_1 is None else f"0x{s.status_word_1:04X}"
    sw2 = "-" if s.status_word_2 is None else f"0x{s.status_word_2:04X}"
    motors = "enabled" if s.motors_enabled else "off"
    rows = [
        ("mode", f"{s.mode} (gain {s.gain_schedule}), motors {motors}"),
        ("battery", f"powerbase {s.base_battery_v:.2f} V, UI {s.ui_battery_v:.3f} V"),
        ("attitude", f"pitch {s.pitch_rad * DEG_PER_RAD:+.2f} deg "
                     f"({s.pitch_rate_radps * DEG_PER_RAD:+.2f} deg/s), "
                     f"roll {s.roll_rad * DEG_PER_RAD:+.2f} deg "
                     f"({s.roll_rate_radps * DEG_PER_RAD:+.2f} deg/s)"),
        ("wheels", f"left {s.left_wheel_mps:+.3f} m/s, right {s.right_wheel_mps:+.3f} m/s, "
                   f"linear {s.linear_mps:+.3f} m/s"),
        ("yaw rate", f"{s.yaw_rate_radps:+.4f} rad/s (CCW+)"),
        ("integrators", f"fore/aft {s.fore_aft_m:+.4f} m, yaw {s.yaw_rad:+.4f} rad, "
                        f"left {s.left_wheel_m:+.4f} m, right {s.right_wheel_m:+.4f} m"),
        ("odometry", f"x {s.x_m:+.4f} m, y {s.y_m:+.4f} m, theta {s.theta_rad:+.4f} rad"),
        ("command echo", f"velocity {s.echo_velocity_counts} counts, "
                         f"turn {s.echo_turn_counts} counts"),
        ("status words", f"{sw1} {sw2}; faults: {faults}"),
        ("servo frames", f"{s.servo_frames} (build {s.build_id})"),
        ("counters", f"cycles {s.cycles}, dropped {s.dropped_cycles}, bad {s.bad_frames}, "
                     f"unknown {s.unknown_frames}, error frames {s.error_frames}, "
                     f"duplicates {s.duplicates}"),
    ]
    if s.bus_error:
        rows.append(("bus error", s.bus_error))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def run(args: argparse.Namespace) -> int:
    with RMPDriver.open(args, profile=args.model) as driver:
        state = driver.wait_for_cycle(args.timeout)
    print(json.dumps(state.to_dict()) if args.json else format_state(state))
    return 0
