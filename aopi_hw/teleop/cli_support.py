"""Command-line glue for teleoperation: the options, and building the source from them.

The lead's ``aopi teach`` calls :func:`add_teleop_arguments` on its parser and
:func:`open_teleop_source` with the parsed arguments and the loop's clock.
"""

from __future__ import annotations

import argparse
import logging
from typing import TYPE_CHECKING

from aopi_hw.teleop.devices import DeviceError, InputDevice, TeleopError
from aopi_hw.teleop.discovery import DEFAULT_JS_GLOB, open_device
from aopi_hw.teleop.keyboard import KeyboardDevice
from aopi_hw.teleop.mapping import PRESETS, PadMapping, load_mapping, load_preset
from aopi_hw.teleop.source import DEFAULT_INPUT_TIMEOUT_S, TeleopSource
from rmp_can.argtypes import positive_seconds
from rmp_can.clock import Clock

if TYPE_CHECKING:
    from aopi_hw.teleop.evdev_dev import EvdevModule

log = logging.getLogger(__name__)

__all__ = ["add_teleop_arguments", "open_teleop_source", "teleop_requested", "guess_preset",
           "mapping_for"]

#: (substring of the device name, lower case) -> preset, first match wins
_NAME_HINTS: tuple[tuple[str, str], ...] = (
    ("f710", "f710"), ("f310", "f710"), ("logitech gamepad", "f710"),
    ("sony", "ps4"), ("dualshock", "ps4"), ("wireless controller", "ps4"),
    ("xbox", "xbox"), ("x-box", "xbox"), ("microsoft", "xbox"), ("xinput", "xbox"),
)




def add_teleop_arguments(parser: argparse.ArgumentParser) -> argparse._ArgumentGroup:
    """Add the teleop options (in their own help group) and return the group:

    ``--joystick [PATH|NAME]`` (alone: the first pad found), ``--keyboard``,
    ``--pad-config FILE.toml``, ``--pad-preset xbox|ps4|f710``, ``--input-timeout S``,
    ``--event-timeout S``.
    """
    g = parser.add_argument_group("teleoperation (a person drives; see docs/teleop.md)")
    g.add_argument("--joystick", nargs="?", const="auto", default=None, metavar="PATH|NAME",
                   help="drive with a pad: a device path (/dev/input/js0, /dev/input/event5), "
                        "part of its name ('xbox'), or nothing for the first one found")
    g.add_argument("--keyboard", action="store_true",
                   help="drive with the terminal keys (w/a/s/d or arrows; space deadman; "
                        "r start, Enter save, x discard, q abort)")
    g.add_argument("--pad-config", metavar="FILE.toml", default=None,
                   help="pad mapping file (axes, deadzone, scales, buttons); may start from "
                        "a preset with preset = \"xbox\"")
    g.add_argument("--pad-preset", choices=PRESETS, default=None,
                   help="shipped mapping (default: guessed from the pad's name, else xbox)")
    g.add_argument("--input-timeout", type=positive_seconds, default=DEFAULT_INPUT_TIMEOUT_S,
                   metavar="S", help="command zero when the newest input is older than this "
                                     f"(default {DEFAULT_INPUT_TIMEOUT_S} s)")
    g.add_argument("--event-timeout", type=positive_seconds, default=None, metavar="S",
                   help="also zero when no pad event at all for this long (only for pads "
                        "that stream events; off by default)")
    return g


def _stdin_is_terminal() -> bool:
    import os
    import sys
    try:
        return os.isatty(sys.stdin.fileno())
    except (ValueError, OSError):  # closed or replaced stdin
        return False


def _check_is_a_pad(device: InputDevice) -> None:
    """Refuse a character device that answers none of the joystick ioctls (``/dev/null``,
    a tty): it would read as a pad lost at once. Regular files (recorded events) pass."""
    import os
    import stat
    path = getattr(device, "path", None)
    if not path or getattr(device, "name", None) == "keyboard":
        return
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return
    if stat.S_ISCHR(mode) and getattr(device, "num_axes", 0) is None \
            and getattr(device, "num_buttons", 0) is None:
        raise DeviceError(f"{path} is not a joystick (it answers no joystick ioctl): give a "
                          "pad's device, e.g. /dev/input/js0 or /dev/input/event5, or --keyboard")


def teleop_requested(args: argparse.Namespace) -> bool:
    """Whether the arguments ask for a person to drive (``--joystick`` or ``--keyboard``)."""
    return getattr(args, "joystick", None) is not None or bool(getattr(args, "keyboard", False))


def guess_preset(device_name: str) -> str | None:
    """A preset for a device name (``"Microsoft X-Box 360 pad"`` -> ``"xbox"``), or None."""
    low = device_name.lower()
    return next((p for hint, p in _NAME_HINTS if hint in low), None)


def mapping_for(args: argparse.Namespace, device_name: str | None = None, *,
                keyboard: bool = False) -> PadMapping:
    """The mapping the arguments ask for: ``--pad-config``, else ``--pad-preset``, else
    the keyboard preset (for ``--keyboard``) or a guess from the device's name, else xbox."""
    config, preset = getattr(args, "pad_config", None), getattr(args, "pad_preset", None)
    if config and preset:
        raise TeleopError("give --pad-config or --pad-preset, not both (a config file can "
                          "start from a preset: preset = \"xbox\")")
    if config:
        return load_mapping(config)
    if preset:
        return load_preset(preset)
    if keyboard:
        return load_preset("keyboard")
    guessed = guess_preset(device_name or "")
    if guessed is None:
        log.warning("no preset known for pad %r: using the xbox mapping (choose with "
                    "--pad-preset or --pad-config)", device_name)
        guessed = "xbox"
    else:
        log.info("pad %r: using the %s preset", device_name, guessed)
    return load_preset(guessed)


def open_teleop_source(args: argparse.Namespace, clock: Clock, *, js_glob: str = DEFAULT_JS_GLOB,
                       evdev_module: EvdevModule | None = None,
                       keyboard_fd: int | None = None) -> TeleopSource:
    """Open the device the arguments name and build the :class:`TeleopSource`.

    Raises :class:`~aopi_hw.teleop.devices.TeleopError` subclasses with messages meant for
    the user: ``NoDeviceError`` (lists the devices found), ``BackendUnavailable`` (``pip
    install evdev``), ``MappingError``, ``DeviceError``. ``js_glob``, ``evdev_module`` and
    ``keyboard_fd`` are for other machines' layouts and for tests.
    """
    joystick, keyboard = getattr(args, "joystick", None), bool(getattr(args, "keyboard", False))
    if joystick is not None and keyboard:
        raise TeleopError("give --joystick or --keyboard, not both")
    if joystick is None and not keyboard:
        raise TeleopError("no teleop input chosen: give --joystick [PATH|NAME] or --keyboard")
    timeout_s = float(getattr(args, "input_timeout", DEFAULT_INPUT_TIMEOUT_S))
    event_timeout_s = getattr(args, "event_timeout", None)
    device: InputDevice
    if keyboard:
        if keyboard_fd is None and not _stdin_is_terminal():
            raise DeviceError("--keyboard needs a terminal: stdin is not one (run aopi teach "
                              "in a terminal, not from a pipe, a script or a service)")
        device = KeyboardDevice(clock=clock, fd=keyboard_fd, hold_s=timeout_s,
                                first_hold_s=max(0.5, timeout_s))
    else:
        device = open_device(joystick, clock=clock, js_glob=js_glob, evdev_module=evdev_module)
    try:
        _check_is_a_pad(device)
        mapping = mapping_for(args, device.name, keyboard=keyboard)
        return TeleopSource(device, mapping, clock=clock, input_timeout_s=timeout_s,
                            event_timeout_s=event_timeout_s)
    except BaseException:
        device.close()
        raise
