"""Fault injection for the emulated RMP: a mutable :class:`FaultConfig`, settable at start and
while running (the node reads it every status cycle), and the seeded :class:`FaultInjector`
that applies its frame-level faults to the outgoing status stream.

Frame faults (each a ``*_fraction`` of frames, chosen by a seeded RNG, and/or
``*_bursts``, time windows ``burst(start_s, duration_s)`` on the emulator's time line in
which every frame is affected):

- ``drop``: the frame is not sent;
- ``duplicate``: it is sent twice;
- ``reorder``: it is held back and sent after the next frame;
- ``corrupt``: the transport damages it (USB: a wrong checksum byte; CAN: a truncated
  payload the codec refuses; socketcand: the same truncation);
- ``delay_s``: every frame (or those inside ``delay_bursts``) is sent ``delay_s`` later;
- ``silent`` / ``silent_bursts``: no status frames at all, commands are still obeyed;
- ``bus_off`` / ``bus_off_bursts``: error frames (python-can ``is_error_frame``) instead of
  status, one per cycle.

State faults (each also settable for windows of time through ``<name>_bursts``; a valued
setting with bursts applies only inside them):

- ``stuck_encoder`` (``"left"`` / ``"right"``): that wheel's encoder and speed read zero;
- ``frozen_encoders``: the integrators (0x403, 0x404) and wheel speeds (0x402) keep the
  values they had when the fault began, while the servo-frame counter keeps counting and the
  robot keeps moving (a dead encoder bus or a stuck firmware task);
- ``missing_ids``: those status IDs stop arriving (any of 0x400-0x407, 0x680, 0x688);
- ``undecodable_ids``: those IDs arrive in a form the codec refuses (CAN, socketcand: one
  byte short; USB, whose packets always carry 8 bytes: 0x406 with an undefined mode, other
  IDs with a failing checksum);
- implausible readings: ``report_pitch_rad`` (e.g. 1.5: the base has fallen),
  ``report_battery_v`` (0 or 900 V), ``report_wheel_speed_mps`` (both wheels, e.g. 98) replace
  what 0x401 / 0x406 / 0x402 report, and ``integrator_jump_m`` is added to the reported wheel
  and fore/aft integrators (setting it makes them jump); windows: ``implausible_bursts``;
- ``low_battery``: the powerbase reads below the low threshold and the status words say so;
- ``estop``: the E-stop is open (motors disabled bit cleared, word-2 E-stop bits set, the robot
  brakes to rest and ignores motion until released); ``motors_off``: the motors are disabled
  without the E-stop (bit cleared, no E-stop bits).

Live changes (``VirtualRMP.update_faults``, the CLI's JSON lines) may also say
``"<name>_for_s": d``: a window of ``d`` seconds of that fault starting now on the emulator's
time line, e.g. ``{"estop_for_s": 1.0}`` (E-stop for 1 s, then released).
"""

from __future__ import annotations

import json
import math
import random
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

from rmp_can import ids


class Burst(NamedTuple):
    """A time window ``[start_s, start_s + duration_s)`` on the emulator's time line."""

    start_s: float
    duration_s: float

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.start_s + self.duration_s


def burst(start_s: float, duration_s: float) -> Burst:
    """A fault window starting at ``start_s`` (s) lasting ``duration_s`` (s)."""
    start, duration = float(start_s), float(duration_s)
    if not math.isfinite(start):
        raise ValueError(f"a burst must start at a finite time, got {start_s!r}")
    if not duration >= 0:        # also refuses NaN; inf is "until the end"
        raise ValueError(f"a burst cannot have a negative or NaN duration, got {duration_s!r}")
    return Burst(start, duration)


def _any_active(bursts: Sequence[Burst], t_s: float) -> bool:
    for b in bursts:
        if b.start_s <= t_s < b.start_s + b.duration_s:
            return True
    return False


_FRACTIONS = ("drop_fraction", "duplicate_fraction", "reorder_fraction", "corrupt_fraction")
#: faults that take time windows, by the name ``<kind>_bursts`` and ``<kind>_for_s`` use
BURST_KINDS = ("drop", "duplicate", "reorder", "corrupt", "delay", "silent", "bus_off",
               "frozen_encoders", "missing", "undecodable", "implausible", "estop", "motors_off")
_BURSTS = tuple(f"{k}_bursts" for k in BURST_KINDS)
#: the state faults the node re-judges every cycle while any of their windows exist
STATE_BURSTS = ("frozen_encoders_bursts", "missing_bursts", "undecodable_bursts",
                "implausible_bursts", "estop_bursts", "motors_off_bursts")
_WHEELS = (None, "left", "right")
#: status IDs a fault may withhold or damage (0x400-0x407, 0x680, 0x688)
FAULTABLE_IDS = frozenset(ids.STATUS_CYCLE_ORDER)
#: what the wire can carry for the implausible readings (int16 / uint16 fields, RMP 200)
_REPORT_LIMITS = {"report_pitch_rad": (-73.0, 73.0), "report_battery_v": (0.0, 16383.0),
                  "report_wheel_speed_mps": (-98.0, 98.0),
                  "integrator_jump_m": (-60000.0, 60000.0)}


def _status_id(v: Any) -> int:
    """A status CAN id from an int or a text such as ``"0x401"``; ValueError otherwise."""
    try:
        i = int(v, 0) if isinstance(v, str) else v
    except ValueError:
        raise ValueError(f"{v!r} is not a CAN id") from None
    if isinstance(i, bool) or not isinstance(i, int) or i not in FAULTABLE_IDS:
        known = ", ".join(f"0x{x:03X}" for x in sorted(FAULTABLE_IDS))
        raise ValueError(f"{v!r} is not a status id this fault applies to (one of {known})")
    return i


def parse_ids(text: str) -> list[int]:
    """``"0x401,0x403"`` -> ``[0x401, 0x403]`` (status ids; ValueError for anything else)."""
    return sorted({_status_id(t.strip()) for t in text.split(",") if t.strip()})


@dataclass
class FaultConfig:
    """What goes wrong, and when (fractions in [0, 1], times in s on the emulator's clock).

    Mutate it while the emulator runs (``faults.drop_fraction = 0.5``, or
    :meth:`update` with a dict, e.g. one JSON line from the CLI's stdin). Assign a new list
    rather than editing one in place: the node re-reads the settings when an attribute is
    assigned (:attr:`version` counts assignments).
    """

    drop_fraction: float = 0.0
    drop_bursts: list[Burst] = field(default_factory=list)
    duplicate_fraction: float = 0.0
    duplicate_bursts: list[Burst] = field(default_factory=list)
    reorder_fraction: float = 0.0
    reorder_bursts: list[Burst] = field(default_factory=list)
    corrupt_fraction: float = 0.0
    corrupt_bursts: list[Burst] = field(default_factory=list)
    delay_s: float = 0.0
    delay_bursts: list[Burst] = field(default_factory=list)
    silent: bool = False
    silent_bursts: list[Burst] = field(default_factory=list)
    bus_off: bool = False
    bus_off_bursts: list[Burst] = field(default_factory=list)
    stuck_encoder: str | None = None
    frozen_encoders: bool = False
    frozen_encoders_bursts: list[Burst] = field(default_factory=list)
    missing_ids: list[int] = field(default_factory=list)
    missing_bursts: list[Burst] = field(default_factory=list)
    undecodable_ids: list[int] = field(default_factory=list)
    undecodable_bursts: list[Burst] = field(default_factory=list)
    report_pitch_rad: float | None = None
    report_battery_v: float | None = None
    report_wheel_speed_mps: float | None = None
    integrator_jump_m: float = 0.0
    implausible_bursts: list[Burst] = field(default_factory=list)
    low_battery: bool = False
    estop: bool = False
    estop_bursts: list[Burst] = field(default_factory=list)
    motors_off: bool = False
    motors_off_bursts: list[Burst] = field(default_factory=list)
    if TYPE_CHECKING:
        #: set per instance by __setattr__, not a dataclass field (so declared for mypy only)
        version: ClassVar[int]

    def __post_init__(self) -> None:
        self.validate()

    def __setattr__(self, name: str, value: Any) -> None:
        # every change bumps a version, so the node re-reads the faults only when they change
        object.__setattr__(self, name, value)
        object.__setattr__(self, "version", getattr(self, "version", 0) + 1)

    def validate(self) -> None:
        """Raise ``ValueError`` for an out-of-range or malformed setting."""
        for name in _FRACTIONS:
            v = getattr(self, name)
            if not 0.0 <= float(v) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v!r}")
            setattr(self, name, float(v))
        for name in _BURSTS:
            setattr(self, name, [b if isinstance(b, Burst) else burst(*b)
                                 for b in getattr(self, name)])
        if not (math.isfinite(float(self.delay_s)) and self.delay_s >= 0):
            # NaN or inf would hold every frame for ever: refuse rather than go silent
            raise ValueError(f"delay_s must be a finite number >= 0, got {self.delay_s!r}")
        if self.stuck_encoder not in _WHEELS:
            raise ValueError(f"stuck_encoder must be 'left', 'right' or None, "
                             f"got {self.stuck_encoder!r}")
        for name in ("missing_ids", "undecodable_ids"):
            v = getattr(self, name)
            if isinstance(v, (str, int)):
                v = [v]
            setattr(self, name, sorted({_status_id(i) for i in v}))
        for name, (lo, hi) in _REPORT_LIMITS.items():
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) \
                    or not (math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{name} must be a number in [{lo:g}, {hi:g}] (what the "
                                 f"wire can carry), got {v!r}")
            setattr(self, name, float(v))
        for name in ("silent", "bus_off", "frozen_encoders", "low_battery", "estop",
                     "motors_off"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")

    def update(self, changes: dict[str, Any]) -> None:
        """Apply a dict of changes (unknown keys raise ``KeyError``; bursts as ``[[s, d]]``)."""
        known = {f.name for f in fields(self)}
        bad = set(changes) - known
        if "version" in changes:
            bad.add("version")
        if bad:
            raise KeyError(f"unknown fault option(s) {sorted(bad)}; known: {sorted(known)}")
        old = {k: getattr(self, k) for k in changes}
        for k, v in changes.items():
            setattr(self, k, v)
        try:
            self.validate()
        except Exception:
            for k, v in old.items():
                setattr(self, k, v)
            raise

    def update_json(self, line: str) -> None:
        """Apply one JSON object, e.g. ``{"drop_fraction": 0.5}``."""
        obj = json.loads(line)
        if not isinstance(obj, dict):
            raise ValueError("a fault update must be a JSON object")
        self.update(obj)

    def active(self, kind: str, t_s: float) -> bool:
        """Whether the fault ``kind`` (one of :data:`BURST_KINDS` or a boolean state fault)
        applies at ``t_s``: a boolean setting, or (for a valued setting) the setting with no
        windows given, or inside one of its windows."""
        bursts = getattr(self, f"{kind}_bursts", ())
        in_burst = bool(bursts) and _any_active(bursts, t_s)
        if kind in ("silent", "bus_off", "frozen_encoders", "estop", "motors_off"):
            return bool(getattr(self, kind)) or in_burst
        setting = {"missing": self.missing_ids, "undecodable": self.undecodable_ids,
                   "implausible": self.has_implausible(), "delay": self.delay_s}.get(kind)
        if setting is None:                            # drop, duplicate, reorder, corrupt
            return in_burst
        return bool(setting) and (not bursts or in_burst)

    def has_implausible(self) -> bool:
        return (self.report_pitch_rad is not None or self.report_battery_v is not None
                or self.report_wheel_speed_mps is not None or bool(self.integrator_jump_m))

    def is_silent(self, t_s: float) -> bool:
        return self.silent or _any_active(self.silent_bursts, t_s)

    def is_bus_off(self, t_s: float) -> bool:
        return self.bus_off or _any_active(self.bus_off_bursts, t_s)

    def frame_faults_active(self) -> bool:
        """Whether any per-frame fault could apply (a fast path for the clean case)."""
        return bool(self.drop_fraction or self.duplicate_fraction or self.reorder_fraction
                    or self.corrupt_fraction or self.delay_s or self.drop_bursts
                    or self.duplicate_bursts or self.reorder_bursts or self.corrupt_bursts)


class Outgoing(NamedTuple):
    """One status frame on its way out: payload, send time, and whether to damage it."""

    can_id: int
    data: bytes
    t_s: float
    corrupt: bool = False


class FaultInjector:
    """Applies a :class:`FaultConfig`'s frame faults to one cycle of status frames.

    :meth:`process` takes the cycle's ``(can_id, data)`` frames at time ``t_s`` and returns
    the frames to send now (in order) including delayed ones that have come due; held
    (delayed or reordered) frames are kept until then. Deterministic from ``seed``.
    """

    def __init__(self, config: FaultConfig, seed: int = 0) -> None:
        self.config = config
        self._rng = random.Random(seed ^ 0x5A17)
        self._delayed: list[Outgoing] = []
        self._held: Outgoing | None = None
        self.counts = {"dropped": 0, "duplicated": 0, "reordered": 0, "corrupted": 0,
                       "delayed": 0}

    def _hit(self, fraction: float, bursts: list[Burst], t_s: float) -> bool:
        if bursts and _any_active(bursts, t_s):
            return True
        return bool(fraction) and self._rng.random() < fraction

    def process(self, frames: list[tuple[int, bytes]], t_s: float) -> list[Outgoing]:
        c = self.config
        out: list[Outgoing] = []
        delay = c.delay_s if (c.delay_s and (not c.delay_bursts
                                             or _any_active(c.delay_bursts, t_s))) else 0.0
        counts = self.counts
        for can_id, data in frames:
            if self._hit(c.drop_fraction, c.drop_bursts, t_s):
                counts["dropped"] += 1
                continue
            corrupt = self._hit(c.corrupt_fraction, c.corrupt_bursts, t_s)
            counts["corrupted"] += corrupt
            f = Outgoing(can_id, data, t_s + delay, corrupt)
            copies = 2 if self._hit(c.duplicate_fraction, c.duplicate_bursts, t_s) else 1
            counts["duplicated"] += copies - 1
            for _ in range(copies):
                if delay:
                    counts["delayed"] += 1
                    self._delayed.append(f)
                    continue
                if self._held is None and self._hit(c.reorder_fraction, c.reorder_bursts, t_s):
                    self._held = f
                    counts["reordered"] += 1
                    continue
                out.append(f)
                if self._held is not None:
                    out.append(self._held._replace(t_s=t_s))
                    self._held = None
        return self.due(t_s, out)

    def due(self, t_s: float, out: list[Outgoing] | None = None) -> list[Outgoing]:
        """Delayed frames whose time has come (appended to ``out``)."""
        out = [] if out is None else out
        if self._delayed:
            keep: list[Outgoing] = []
            for f in self._delayed:
                (out if f.t_s <= t_s + 1e-12 else keep).append(f)
            self._delayed = keep
        return out
