"""``rmp-can monitor``: the robot state live, one line per status cycle (or every Nth).

Each line shows the receive time, servo frame, speeds, attitude, pose, battery, mode and the
driver's counters, with the measured cycle rate. Ctrl-C exits cleanly (status 0).
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from rmp_can.argtypes import positive_seconds
from rmp_can.bus import add_bus_arguments
from rmp_can.cli.status import add_model_argument
from rmp_can.clock import MonotonicClock
from rmp_can.driver import RMPDriver, RMPState

DEG_PER_RAD = 180.0 / math.pi


def add_parser(sub: Any) -> None:
    p = sub.add_parser("monitor", help="show the robot state live, a line per cycle",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
    add_model_argument(p)
    p.add_argument("--every", type=int, default=1, metavar="N",
                   help="print every Nth cycle (default 1: all 100 per second)")
    p.add_argument("--count", type=int, default=0, metavar="N",
                   help="stop after N printed lines (default 0: until Ctrl-C)")
    p.add_argument("--timeout", type=positive_seconds, default=2.0, metavar="S",
                   help="fail if the first cycle takes longer than S seconds (default 2)")
    p.set_defaults(func=run)


def format_line(s: RMPState, rate_hz: float) -> str:
    faults = ",".join(s.faults) if s.faults else "-"
    line = (f"t={s.t_s:10.3f} fr={s.servo_frames:5d} v={s.linear_mps:+.3f} "
            f"w={s.yaw_rate_radps:+.3f} pitch={s.pitch_rad * DEG_PER_RAD:+6.2f}deg "
            f"x={s.x_m:+.3f} y={s.y_m:+.3f} th={s.theta_rad:+.3f} "
            f"bat={s.base_battery_v:.1f}V {s.mode}/{s.gain_schedule} "
            f"motors={'on' if s.motors_enabled else 'off'} faults={faults} | "
            f"{rate_hz:5.1f}Hz cyc={s.cycles} drop={s.dropped_cycles} bad={s.bad_frames} "
            f"unk={s.unknown_frames} err={s.error_frames} dup={s.duplicates}")
    return line + (f" bus_error={s.bus_error}" if s.bus_error else "")


def run(args: argparse.Namespace) -> int:
    clock = MonotonicClock()
    every = max(1, args.every)
    printed = 0
    with RMPDriver.open(args, profile=args.model, clock=clock) as driver:
        state = driver.wait_for_cycle(args.timeout)
        last_cycles = state.cycles - 1
        window: list[tuple[float, int]] = []
        try:
            while not args.count or printed < args.count:
                state = driver.poll()
                if state.cycles != last_cycles and state.t_s is not None and \
                        state.cycles // every != last_cycles // every:
                    window.append((state.t_s, state.cycles))
                    del window[:-50]
                    (t0, c0), (t1, c1) = window[0], window[-1]
                    rate = (c1 - c0) / (t1 - t0) if t1 > t0 else 0.0
                    print(format_line(state, rate), flush=True)
                    printed += 1
                last_cycles = state.cycles
                clock.sleep_until(clock.now() + 0.002)
        except KeyboardInterrupt:
            print(f"\nmonitor: stopped after {state.cycles} cycles", file=sys.stderr)
    return 0
