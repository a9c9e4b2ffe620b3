"""``rmp-can config SETTING [VALUE]``: send one configuration command to the RMP.

Settings::

    velocity-scale F         max velocity scale factor, F in [0, 1] (sent as 0..16)
    acceleration-scale F     max acceleration scale factor, F in [0, 1]
    turn-scale F             max turn-rate scale factor, F in [0, 1]
    current-limit-scale F    current limit scale factor, F in [0, 1] (sent as 0..256)
    gain-schedule NAME       light | tall | heavy (balance mode only)
    mode NAME                tractor | balance | power_down
    balance-lockout on|off   on = balancing not allowed
    reset-integrators        [--mask 0x0F]; reports whether the reset took effect
    shutdown --yes           send 0x412: the RMP shuts down immediately

The command waits for a status cycle first (so a missing robot is an error, exit 1), sends
the configuration with zero motion ``--repeat`` times, and prints what it sent.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

from rmp_can.argtypes import positive_seconds
from rmp_can.bus import add_bus_arguments
from rmp_can.cli.status import add_model_argument
from rmp_can.clock import MonotonicClock
from rmp_can.driver import RESET_SETTLE_S, RMPDriver
from rmp_can.errors import ConfigurationError
from rmp_can.messages import GAIN_VALUES, RESET_ALL


def _fraction(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ConfigurationError(f"expected a number in [0, 1], got {text!r}") from None


def _on_off(text: str) -> bool:
    value = {"on": True, "true": True, "1": True, "off": False, "false": False, "0": False}.get(
        text.lower())
    if value is None:
        raise ConfigurationError(f"expected on or off, got {text!r}")
    return value


def _choice(*choices: str) -> Callable[[str], str]:
    def parse(text: str) -> str:
        if text not in choices:
            raise ConfigurationError(f"expected one of {', '.join(choices)}, got {text!r}")
        return text
    return parse


#: setting -> (driver method, value parser or None when the setting takes no value)
SETTINGS: dict[str, tuple[str, Callable[[str], Any] | None]] = {
    "velocity-scale": ("set_velocity_scale", _fraction),
    "acceleration-scale": ("set_acceleration_scale", _fraction),
    "turn-scale": ("set_turn_scale", _fraction),
    "current-limit-scale": ("set_current_limit_scale", _fraction),
    "gain-schedule": ("set_gain_schedule", _choice(*GAIN_VALUES)),
    "mode": ("set_operational_mode", _choice("tractor", "balance", "power_down")),
    "balance-lockout": ("set_balance_lockout", _on_off),
    "reset-integrators": ("reset_integrators", None),
    "shutdown": ("shutdown", None),
}


def add_parser(sub: Any) -> None:
    p = sub.add_parser("config", help="send a configuration command (scales, mode, gain, ...)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
    add_model_argument(p)
    p.add_argument("setting", choices=list(SETTINGS), metavar="SETTING",
                   help="one of: " + ", ".join(SETTINGS))
    p.add_argument("value", nargs="?", help="the setting's value (see above)")
    p.add_argument("--mask", type=lambda s: int(s, 0), default=RESET_ALL,
                   help="reset-integrators bitfield: 0x01 right, 0x02 left, 0x04 yaw, "
                        "0x08 fore/aft (default 0x0F)")
    p.add_argument("--repeat", type=int, default=1, help="send the command N times (default 1)")
    p.add_argument("--timeout", type=positive_seconds, default=2.0, metavar="S",
                   help="seconds to wait for the RMP's status (default 2)")
    p.add_argument("--yes", action="store_true", help="confirm `shutdown`")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    method, parse = SETTINGS[args.setting]
    if parse is not None and args.value is None:
        raise ConfigurationError(f"config {args.setting} needs a value")
    if parse is None and args.value is not None:
        raise ConfigurationError(f"config {args.setting} takes no value")
    if args.setting == "shutdown" and not args.yes:
        raise ConfigurationError("config shutdown turns the RMP off at once; add --yes")
    value = parse(args.value) if parse is not None else None
    clock = MonotonicClock()
    with RMPDriver.open(args, profile=args.model, clock=clock) as driver:
        before = driver.wait_for_cycle(args.timeout)
        print(f"config: RMP is in {before.mode} mode, gain {before.gain_schedule}",
              file=sys.stderr)
        send = getattr(driver, method)
        for _ in range(max(1, args.repeat)):
            if args.setting == "reset-integrators":
                cmd = send(args.mask)
            else:
                cmd = send() if value is None else send(value)
            clock.sleep_until(clock.now() + 0.02)
        if cmd is None:
            print("config: sent shutdown (0x412)")
            return 0
        print(f"config: sent {cmd.config_name} = {cmd.config_param}")
        if args.setting == "reset-integrators":
            deadline = clock.now() + RESET_SETTLE_S + args.timeout
            while driver.integrator_reset_pending and clock.now() < deadline:
                driver.poll()
                clock.sleep_until(clock.now() + 0.005)
            result = driver.integrator_reset_result
            if result == "hardware":
                print("config: the integrators reset")
            else:
                print(f"config: the RMP did not reset its integrators (result: {result}; raw "
                      f"counts right/left/yaw/fore-aft {driver.offsets.counts}); a driver "
                      "falls back to software offsets", file=sys.stderr)
                return 1
    return 0
