"""Pad mappings: which axis and button does what, in a TOML file, with shipped presets.

Conventions follow ``teleop_twist_joy`` (an enable/deadman button, a turbo button with its
own scales, one axis per speed), with a *scaled* deadzone: inside ``deadzone`` the axis is
0, outside it is rescaled so the output rises continuously from 0 at the deadzone edge to
1 at full deflection::

    out = sign(v) * (|v| - deadzone) / (1 - deadzone)     for |v| > deadzone, else 0

then ``linear_mps = out_linear * scale`` (the turbo scale while the turbo button is held),
and likewise for the yaw rate. Axis numbers and values are the kernel's ``joydev`` ones
(:mod:`aopi_hw.teleop.devices`): stick right / down is positive, so the presets invert
both stick axes to get "stick up = forward, stick left = turn left (CCW, positive yaw)".

File format (every key below; unknown keys are refused)::

    preset = "xbox"            # optional: start from a shipped preset, override below
    name = "my pad"            # optional, free text
    description = "..."        # optional, free text

    [axes]
    linear = 1                 # axis number for the translational speed
    angular = 0                # axis number for the rotational speed
    invert_linear = true
    invert_angular = true
    deadzone = 0.1             # 0 <= deadzone <= 0.9, of full deflection

    [scale]
    linear_mps = 0.5           # m/s at full stick, 0 < x <= 3.54 (the RMP 200's full scale)
    angular_radps = 1.0        # rad/s at full stick, 0 < x <= 2.29
    turbo_linear_mps = 1.0     # optional, default = linear_mps
    turbo_angular_radps = 1.5  # optional, default = angular_radps

    [buttons]                  # button numbers; all but deadman optional
    deadman = 4
    turbo = 5
    start = 7
    save = 3
    discard = 2
    abort = 1

Errors in a file are :class:`MappingError` with the file, the key and what is expected.
"""

from __future__ import annotations

import logging
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from aopi_hw.teleop.devices import TeleopError
from rmp_can.units import PROFILES

log = logging.getLogger(__name__)

__all__ = ["MappingError", "PadMapping", "PRESETS", "scaled_deadzone", "load_mapping",
           "load_preset", "mapping_from_dict", "preset_text"]

#: Shipped presets usable with ``--pad-preset`` (``keyboard`` is used by ``--keyboard``).
PRESETS: tuple[str, ...] = ("xbox", "ps4", "f710")
_ALL_PRESETS = PRESETS + ("keyboard",)

MAX_INDEX = 255                 # js_event.number is a __u8
#: A pad is not tied to one model: its scales may reach the largest full-scale command of
#: any model profile (rmp_can.units; 3.54 m/s and 2.29 rad/s, the RMP 200's). The session's
#: MotionLimits, checked against the robot's own profile, clamp every command on top.
MAX_LINEAR_SCALE_MPS = max(p.max_linear_mps for p in PROFILES.values())
MAX_ANGULAR_SCALE_RADPS = max(p.max_yaw_rate_radps for p in PROFILES.values())
MAX_DEADZONE = 0.9

_TOP_KEYS = {"preset", "name", "description", "axes", "scale", "buttons"}
_AXES_KEYS = {"linear", "angular", "invert_linear", "invert_angular", "deadzone"}
_SCALE_KEYS = {"linear_mps", "angular_radps", "turbo_linear_mps", "turbo_angular_radps"}
_BUTTON_KEYS = ("deadman", "turbo", "start", "save", "discard", "abort")


class MappingError(TeleopError, ValueError):
    """A pad mapping (file or dict) is malformed; the message says where and why."""


def scaled_deadzone(value: float, deadzone: float) -> float:
    """Apply a scaled deadzone to an axis value in [-1, 1] (clamped first); see the module
    docstring. ``deadzone`` in [0, 1)."""
    v = max(-1.0, min(1.0, float(value)))
    mag = abs(v)
    if not math.isfinite(v) or mag <= deadzone:
        return 0.0
    out = (mag - deadzone) / (1.0 - deadzone)
    return out if v > 0 else -out


@dataclass(frozen=True, slots=True)
class PadMapping:
    """A validated mapping; build with :func:`load_mapping`, :func:`load_preset` or
    :func:`mapping_from_dict`. Scales in m/s and rad/s at full deflection."""

    linear_axis: int
    angular_axis: int
    linear_scale_mps: float
    angular_scale_radps: float
    deadman_button: int
    invert_linear: bool = False
    invert_angular: bool = False
    deadzone: float = 0.0
    turbo_linear_scale_mps: float | None = None
    turbo_angular_scale_radps: float | None = None
    turbo_button: int | None = None
    start_button: int | None = None
    save_button: int | None = None
    discard_button: int | None = None
    abort_button: int | None = None
    name: str = ""
    description: str = ""

    def shaped(self, axes: Sequence[float] | Mapping[int, float]) -> tuple[float, float]:
        """The two axes after inversion and the deadzone, each in [-1, 1]. A missing axis
        (not reported by the device) reads 0."""
        def get(i: int) -> float:
            if isinstance(axes, Mapping):
                return float(axes.get(i, 0.0))
            return float(axes[i]) if i < len(axes) else 0.0
        lin = scaled_deadzone(get(self.linear_axis), self.deadzone)
        ang = scaled_deadzone(get(self.angular_axis), self.deadzone)
        return (-lin if self.invert_linear else lin) + 0.0, \
               (-ang if self.invert_angular else ang) + 0.0

    def command(self, axes: Sequence[float] | Mapping[int, float],
                turbo: bool = False) -> tuple[float, float]:
        """(linear_mps, yaw_rate_radps) for these axis values; ``turbo`` uses the turbo
        scales. The deadman is *not* checked here (that is the source's job)."""
        lin, ang = self.shaped(axes)
        if turbo:
            ls = self.turbo_linear_scale_mps or self.linear_scale_mps
            as_ = self.turbo_angular_scale_radps or self.angular_scale_radps
        else:
            ls, as_ = self.linear_scale_mps, self.angular_scale_radps
        return lin * ls, ang * as_

    def buttons(self) -> dict[str, int | None]:
        """Role -> button number (``None``: not mapped)."""
        return {r: getattr(self, f"{r}_button") for r in _BUTTON_KEYS}

    def check_device(self, num_axes: int | None, num_buttons: int | None,
                     device_name: str = "the device") -> None:
        """Raise :class:`MappingError` if the mapping uses an axis or button the device
        does not have (counts ``None`` = unknown, not checked)."""
        if num_axes is not None:
            for role, idx in (("linear", self.linear_axis), ("angular", self.angular_axis)):
                if idx >= num_axes:
                    raise MappingError(f"mapping {self.name or '?'}: {role} axis {idx} does "
                                       f"not exist on {device_name} ({num_axes} axes, "
                                       f"0..{num_axes - 1})")
        if num_buttons is not None:
            for role, button in self.buttons().items():
                if button is not None and button >= num_buttons:
                    raise MappingError(f"mapping {self.name or '?'}: {role} button {button} "
                                       f"does not exist on {device_name} ({num_buttons} "
                                       f"buttons, 0..{num_buttons - 1})")


# --- validation ----------------------------------------------------------------------------


def _where(src: str, table: str | None, key: str) -> str:
    return f"{src}: [{table}] {key}" if table else f"{src}: {key}"


def _check_keys(src: str, table: str | None, d: Mapping[str, object],
                allowed: set[str] | tuple[str, ...]) -> None:
    unknown = sorted(set(d) - set(allowed))
    if unknown:
        where = f"[{table}]" if table else "the top level"
        raise MappingError(f"{src}: unknown key(s) {', '.join(map(repr, unknown))} in {where}; "
                           f"allowed: {', '.join(sorted(allowed))}")


def _table(src: str, d: Mapping[str, object], key: str) -> Mapping[str, object]:
    v = d.get(key, {})
    if not isinstance(v, Mapping):
        raise MappingError(f"{src}: {key} must be a table ([{key}]), got {type(v).__name__}")
    return v


def _index(src: str, table: str, key: str, v: object, what: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise MappingError(f"{_where(src, table, key)}: expected an integer {what} number "
                           f"0..{MAX_INDEX}, got {v!r} ({type(v).__name__})")
    if not 0 <= v <= MAX_INDEX:
        raise MappingError(f"{_where(src, table, key)}: {what} number must be in "
                           f"0..{MAX_INDEX}, got {v}")
    return v


def _number(src: str, table: str, key: str, v: object, lo: float, hi: float,
            lo_open: bool) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MappingError(f"{_where(src, table, key)}: expected a number, got {v!r} "
                           f"({type(v).__name__})")
    f = float(v)
    ok = math.isfinite(f) and (f > lo if lo_open else f >= lo) and f <= hi
    if not ok:
        rng = f"{lo} < x <= {hi:.3g}" if lo_open else f"{lo} <= x <= {hi:.3g}"
        raise MappingError(f"{_where(src, table, key)}: must be {rng}, got {v!r}")
    return f


def _bool(src: str, table: str, key: str, v: object) -> bool:
    if not isinstance(v, bool):
        raise MappingError(f"{_where(src, table, key)}: expected true or false, got {v!r} "
                           f"({type(v).__name__})")
    return v


def _text(src: str, key: str, v: object) -> str:
    if not isinstance(v, str):
        raise MappingError(f"{src}: {key} must be a string, got {v!r} ({type(v).__name__})")
    return v


def _merge(base: Mapping[str, Any],  # Any: TOML tables
           over: Mapping[str, Any]) -> dict[str, object]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def mapping_from_dict(d: Mapping[str, object], source: str = "<mapping>") -> PadMapping:
    """Validate a parsed mapping (the TOML file's content) and build a :class:`PadMapping`.
    A ``preset`` key starts from that shipped preset; the other keys override it."""
    src = source
    if not isinstance(d, Mapping):
        raise MappingError(f"{src}: a mapping must be a table, got {type(d).__name__}")
    _check_keys(src, None, d, _TOP_KEYS)
    if "preset" in d:
        name = _text(src, "preset", d["preset"])
        base = _preset_dict(name, src)
        if "preset" in base:
            raise MappingError(f"preset {name!r} must not itself name a preset")
        d = _merge(base, {k: v for k, v in d.items() if k != "preset"})
    axes, scale = _table(src, d, "axes"), _table(src, d, "scale")
    buttons = _table(src, d, "buttons")
    _check_keys(src, "axes", axes, _AXES_KEYS)
    _check_keys(src, "scale", scale, _SCALE_KEYS)
    _check_keys(src, "buttons", buttons, _BUTTON_KEYS)
    for table, t, required in (("axes", axes, ("linear", "angular")),
                               ("scale", scale, ("linear_mps", "angular_radps")),
                               ("buttons", buttons, ("deadman",))):
        for key in required:
            if key not in t:
                raise MappingError(f"{_where(src, table, key)}: missing (required)")
    lin_ax = _index(src, "axes", "linear", axes["linear"], "axis")
    ang_ax = _index(src, "axes", "angular", axes["angular"], "axis")
    if lin_ax == ang_ax:
        raise MappingError(f"{src}: [axes] linear and angular are both axis {lin_ax}")
    kw: dict[str, Any] = dict(  # Any: PadMapping's keyword arguments, each checked above
        linear_axis=lin_ax, angular_axis=ang_ax,
        invert_linear=_bool(src, "axes", "invert_linear", axes.get("invert_linear", False)),
        invert_angular=_bool(src, "axes", "invert_angular", axes.get("invert_angular", False)),
        deadzone=_number(src, "axes", "deadzone", axes.get("deadzone", 0.0), 0.0,
                         MAX_DEADZONE, False),
        linear_scale_mps=_number(src, "scale", "linear_mps", scale["linear_mps"], 0.0,
                                 MAX_LINEAR_SCALE_MPS, True),
        angular_scale_radps=_number(src, "scale", "angular_radps", scale["angular_radps"],
                                    0.0, MAX_ANGULAR_SCALE_RADPS, True),
        name=_text(src, "name", d.get("name", "")),
        description=_text(src, "description", d.get("description", "")),
    )
    if "turbo_linear_mps" in scale:
        kw["turbo_linear_scale_mps"] = _number(src, "scale", "turbo_linear_mps",
                                               scale["turbo_linear_mps"], 0.0,
                                               MAX_LINEAR_SCALE_MPS, True)
    if "turbo_angular_radps" in scale:
        kw["turbo_angular_scale_radps"] = _number(src, "scale", "turbo_angular_radps",
                                                  scale["turbo_angular_radps"], 0.0,
                                                  MAX_ANGULAR_SCALE_RADPS, True)
    seen: dict[int, str] = {}
    for role in _BUTTON_KEYS:
        if role not in buttons:
            continue
        idx = _index(src, "buttons", role, buttons[role], "button")
        if idx in seen:
            raise MappingError(f"{src}: [buttons] {seen[idx]} and {role} are both button "
                               f"{idx}; each role needs its own button")
        seen[idx] = role
        kw[f"{role}_button"] = idx
    m = PadMapping(**kw)
    if m.turbo_button is None and (m.turbo_linear_scale_mps or m.turbo_angular_scale_radps):
        log.info("%s: turbo scales given but no turbo button: they are unused", src)
    return m


def load_mapping(path: str | Path) -> PadMapping:
    """Read and validate a TOML mapping file; :class:`MappingError` on any problem."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise MappingError(f"cannot read pad config {p}: {exc.strerror or exc}") from exc
    try:
        d = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise MappingError(f"{p}: not UTF-8 text ({exc})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise MappingError(f"{p}: invalid TOML: {exc}") from exc
    return mapping_from_dict(d, str(p))


def preset_text(name: str) -> str:
    """The TOML text of a shipped preset (``xbox``, ``ps4``, ``f710``, ``keyboard``)."""
    if name not in _ALL_PRESETS:
        raise MappingError(f"unknown pad preset {name!r}; choose one of "
                           f"{', '.join(_ALL_PRESETS)}")
    return resources.files("aopi_hw.teleop").joinpath(f"presets/{name}.toml").read_text("utf-8")


def _preset_dict(name: str, src: str | None = None) -> dict[str, object]:
    try:
        text = preset_text(name)
    except MappingError as exc:
        raise MappingError(f"{src}: {exc}" if src else str(exc)) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:  # a broken shipped file is a packaging bug
        raise MappingError(f"shipped preset {name!r} is invalid TOML: {exc}") from exc


def load_preset(name: str) -> PadMapping:
    """A shipped preset as a :class:`PadMapping`."""
    return mapping_from_dict(_preset_dict(name), f"preset {name}")
