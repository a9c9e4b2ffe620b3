"""Finding the pad: by path, by name, or the first one.

:func:`list_devices` lists the ``/dev/input/js*`` devices (name from ``JSIOCGNAME``) and,
when python-evdev is installed, the evdev devices that look like gamepads or joysticks
(absolute axes and joystick/gamepad buttons). :func:`find_device` resolves a request:

- ``"auto"`` (or ``None``): the first js device, else the first evdev gamepad;
- a path (contains ``/``): that device; ``/dev/input/event*`` opens with evdev, anything
  else (``js*``, a FIFO, a file of ``js_event`` records) with the js backend;
- anything else: a case-insensitive substring of the device name (or path).

When nothing matches, :class:`~aopi_hw.teleop.devices.NoDeviceError` lists what was found.
"""

from __future__ import annotations

import glob
import logging
import os
import re
from dataclasses import dataclass
from typing import Literal

from aopi_hw.teleop.devices import BackendUnavailable, InputDevice, NoDeviceError
from aopi_hw.teleop.evdev_dev import (
    BTN_JOYSTICK,
    EV_ABS,
    EV_KEY,
    Capabilities,
    EvdevDevice,
    EvdevModule,
    load_evdev,
)
from aopi_hw.teleop.js import JoystickDevice, read_js_name
from rmp_can.clock import Clock

log = logging.getLogger(__name__)

__all__ = ["DeviceInfo", "list_devices", "find_device", "open_device", "DEFAULT_JS_GLOB"]

DEFAULT_JS_GLOB = "/dev/input/js*"
Backend = Literal["js", "evdev"]


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """A device that could be opened: its path, its name and which backend reads it."""

    path: str
    name: str
    backend: Backend

    def __str__(self) -> str:
        return f"{self.path} ({self.backend}): {self.name}"


def _natural(path: str) -> tuple[int | str, ...]:
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path))


def _js_name(path: str) -> str:
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as exc:
        return f"<cannot open: {exc.strerror or exc}>"
    try:
        return read_js_name(fd) or path
    finally:
        os.close(fd)


def _is_gamepad(caps: Capabilities) -> bool:
    keys = [int(k) for k in caps.get(EV_KEY, [])]
    return bool(caps.get(EV_ABS)) and any(BTN_JOYSTICK <= k < 0x140 for k in keys)


def list_devices(*, js_glob: str = DEFAULT_JS_GLOB, evdev_module: EvdevModule | None = None,
                 include_evdev: bool = True) -> list[DeviceInfo]:
    """The js devices matching ``js_glob`` (natural order: js2 before js10), then the evdev
    gamepads if python-evdev (or the injected ``evdev_module``) is available."""
    found = [DeviceInfo(p, _js_name(p), "js") for p in sorted(glob.glob(js_glob), key=_natural)]
    if include_evdev:
        try:
            mod: EvdevModule | None = evdev_module if evdev_module is not None else load_evdev()
        except BackendUnavailable:
            mod = None
        if mod is not None:
            for path in sorted(mod.list_devices(), key=_natural):
                try:
                    dev = mod.InputDevice(path)
                except OSError as exc:
                    log.debug("skipping %s: %s", path, exc)
                    continue
                try:
                    if _is_gamepad(dev.capabilities()):
                        found.append(DeviceInfo(path, str(dev.name), "evdev"))
                finally:
                    dev.close()
    return found


def _listing(found: list[DeviceInfo]) -> str:
    if not found:
        return ("no joystick found (looked at /dev/input/js*" + (
            "" if _evdev_available() else "; evdev devices not searched: pip install evdev")
            + "); is the pad plugged in and switched on? Or use --keyboard")
    return "found:\n" + "\n".join(f"  {d}" for d in found)


def _evdev_available() -> bool:
    try:
        load_evdev()
    except BackendUnavailable:
        return False
    return True


def find_device(spec: str | None = "auto", *, js_glob: str = DEFAULT_JS_GLOB,
                evdev_module: EvdevModule | None = None,
                include_evdev: bool = True) -> DeviceInfo:
    """Resolve ``spec`` (see the module docstring) to one :class:`DeviceInfo`."""
    if spec is not None and "/" in spec:
        backend: Backend = "evdev" if os.path.basename(spec).startswith("event") else "js"
        if not os.path.exists(spec):
            found = list_devices(js_glob=js_glob, evdev_module=evdev_module,
                                 include_evdev=include_evdev)
            raise NoDeviceError(f"no input device at {spec}; {_listing(found)}")
        return DeviceInfo(spec, spec, backend)
    found = list_devices(js_glob=js_glob, evdev_module=evdev_module,
                         include_evdev=include_evdev)
    if spec in (None, "", "auto"):
        if found:
            return found[0]
        raise NoDeviceError(_listing(found))
    needle = spec.lower()
    matches = [d for d in found if needle in d.name.lower() or needle in d.path.lower()]
    if not matches:
        raise NoDeviceError(f"no input device named like {spec!r}; {_listing(found)}")
    if len(matches) > 1:
        log.info("%d devices match %r, using the first: %s", len(matches), spec, matches[0])
    return matches[0]


def open_device(spec: str | None = "auto", *, clock: Clock, js_glob: str = DEFAULT_JS_GLOB,
                evdev_module: EvdevModule | None = None) -> InputDevice:
    """Find (:func:`find_device`) and open the device with its backend."""
    info = find_device(spec, js_glob=js_glob, evdev_module=evdev_module)
    log.info("using input device %s", info)
    if info.backend == "evdev":
        return EvdevDevice.open(info.path, clock=clock, evdev_module=evdev_module)
    return JoystickDevice(info.path, clock=clock)
