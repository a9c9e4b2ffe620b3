"""``rmp-can send --velocity V --yaw-rate W --for S``: stream a motion command, then stop.

Commands go out at ``--rate`` Hz (default 30) on absolute deadlines, to every configured bus,
for ``--for`` seconds; then a zero command is sent (a few times) to stop the robot, also
after Ctrl-C or an error. Speeds are clamped to ``--max-linear`` / ``--max-yaw-rate`` and to
the protocol's ranges; a clamp is reported.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from typing import Any

from rmp_can import codec
from rmp_can.argtypes import finite_float, float_range, non_negative_seconds
from rmp_can.bus import add_bus_arguments
from rmp_can.cli.status import add_model_argument
from rmp_can.clock import Clock, MonotonicClock
from rmp_can.driver import RMPDriver
from rmp_can.errors import ConfigurationError, RMPError
from rmp_can.limits import MotionLimits

log = logging.getLogger(__name__)
STOP_REPEATS = 3


def add_parser(sub: Any) -> None:
    p = sub.add_parser("send", help="stream a velocity command for S seconds, then stop",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
    add_model_argument(p)
    p.add_argument("--velocity", type=finite_float, default=0.0, metavar="MPS",
                   help="forward speed in m/s (default 0)")
    p.add_argument("--yaw-rate", type=finite_float, default=0.0, metavar="RADPS",
                   help="turn rate in rad/s, counter-clockwise (left) positive (default 0)")
    p.add_argument("--for", dest="duration", type=non_negative_seconds, required=True,
                   metavar="S", help="how long to stream the command (s, >= 0)")
    p.add_argument("--rate", type=float_range(0.0, 1000.0), default=30.0, metavar="HZ",
                   help="command rate, at most 1000 Hz (default 30 Hz; the RMP needs one every "
                        "<300 ms)")
    p.add_argument("--max-linear", type=float_range(0.0, 10.0),
                   default=MotionLimits().max_linear_mps, metavar="MPS",
                   help="host-side speed limit, at most 10 (default %(default)s m/s)")
    p.add_argument("--max-yaw-rate", type=float_range(0.0, 10.0),
                   default=MotionLimits().max_yaw_rate_radps, metavar="RADPS",
                   help="host-side turn-rate limit, at most 10 (default %(default)s rad/s)")
    p.set_defaults(func=run)


def stream(driver: RMPDriver, clock: Clock, linear_mps: float, yaw_rate_radps: float,
           duration_s: float, rate_hz: float) -> int:
    """Send the command every 1/rate_hz s on absolute deadlines for ``duration_s``, then stop
    (always, also on Ctrl-C or errors). Returns the number of motion commands sent."""
    period_s = 1.0 / rate_hz
    sent = 0
    try:
        t0 = clock.now()
        while clock.now() - t0 < duration_s:
            driver.poll()
            driver.send_velocity(linear_mps, yaw_rate_radps)
            sent += 1
            clock.sleep_until(t0 + sent * period_s)
    finally:
        stop_robot(driver, clock, period_s)
    return sent


def stop_robot(driver: RMPDriver, clock: Clock, period_s: float) -> None:
    """Send zero commands; keeps trying through Ctrl-C and bus errors."""
    for i in range(STOP_REPEATS):
        try:
            driver.stop()
            if i + 1 < STOP_REPEATS:
                clock.sleep_until(clock.now() + period_s)
        except KeyboardInterrupt:
            continue
        except RMPError as exc:
            log.error("sending the stop command failed: %s", exc)


def run(args: argparse.Namespace) -> int:
    # the argparse types check these; a caller building the Namespace itself is checked here
    for name, opt in (("velocity", "--velocity"), ("yaw_rate", "--yaw-rate"),
                      ("duration", "--for"), ("rate", "--rate")):
        if not math.isfinite(getattr(args, name)):
            raise ConfigurationError(f"{opt} must be a finite number")
    if args.duration < 0:
        raise ConfigurationError("--for must be >= 0")
    if args.rate <= 0:
        raise ConfigurationError("--rate must be > 0")
    limits = MotionLimits(args.max_linear, args.max_yaw_rate)
    clock = MonotonicClock()
    with RMPDriver.open(args, profile=args.model, clock=clock, limits=limits) as driver:
        probe = driver.make_velocity_command(args.velocity, args.yaw_rate)
        v = codec.command_linear_mps(probe, driver.profile)
        w = codec.command_yaw_rate_radps(probe, driver.profile)
        if abs(v - args.velocity) > 0.01 or abs(w - args.yaw_rate) > 0.01:
            print(f"send: clamped to {v:+.3f} m/s, {w:+.3f} rad/s (limits "
                  f"{driver.max_linear_mps:.3f} m/s, {driver.max_yaw_rate_radps:.3f} rad/s)",
                  file=sys.stderr)
        try:
            sent = stream(driver, clock, args.velocity, args.yaw_rate, args.duration, args.rate)
        except KeyboardInterrupt:
            print("send: interrupted; the robot was sent a stop command", file=sys.stderr)
            return 130
    print(f"send: {sent} commands ({probe.velocity_counts} velocity counts, "
          f"{probe.turn_counts} turn counts), then stop", file=sys.stderr)
    return 0
