"""Teleoperation: a person drives the robot to record demonstrations (issue 7).

- :mod:`.devices` — the seam: the :class:`InputDevice` protocol, :class:`InputEvent`, errors;
- backends: :mod:`.js` (``/dev/input/js*``), :mod:`.evdev_dev` (optional python-evdev),
  :mod:`.keyboard` (the terminal); :mod:`.discovery` finds one by path or name;
- :mod:`.mapping` — axes, deadzone, scales, deadman and episode buttons, in TOML, presets;
- :mod:`.source` — :class:`TeleopSource`, the control loop's action source, with the
  safety rules (deadman, stale input, lost device);
- :mod:`.cli_support` — ``--joystick``/``--keyboard``/... and :func:`open_teleop_source`;
- :mod:`.status_line` — the live status line.

See ``docs/teleop.md``.
"""

from aopi_hw.teleop.devices import (
    BackendUnavailable,
    DeviceError,
    DeviceLost,
    InputDevice,
    InputEvent,
    NoDeviceError,
    TeleopError,
)
from aopi_hw.teleop.mapping import (
    PRESETS,
    MappingError,
    PadMapping,
    load_mapping,
    load_preset,
    scaled_deadzone,
)
from aopi_hw.teleop.source import DEFAULT_INPUT_TIMEOUT_S, TeleopSource

__all__ = [
    "BackendUnavailable", "DeviceError", "DeviceLost", "InputDevice", "InputEvent",
    "NoDeviceError", "TeleopError", "PRESETS", "MappingError", "PadMapping", "load_mapping",
    "load_preset", "scaled_deadzone", "DEFAULT_INPUT_TIMEOUT_S", "TeleopSource",
]
