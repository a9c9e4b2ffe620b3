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

State faults: ``stuck_encoder`` (``"left"`` / ``"right"``: that wheel's encoder and speed read
zero), ``low_battery`` (the powerbase reads below the low threshold and the status words say
so), ``estop`` (the E-stop is open: motors disabled bit cleared, word-2 E-stop bits set, the
robot brakes to rest and ignores motion until released).
"""

from __future__ import annotations

import json
import math
import random
from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple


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


def _any_active(bursts: list[Burst], t_s: float) -> bool:
    for b in bursts:
        if b.start_s <= t_s < b.start_s + b.duration_s:
            return True
    return False


_FRACTIONS = ("drop_fraction", "duplicate_fraction", "reorder_fraction", "corrupt_fraction")
_BURSTS = ("drop_bursts", "duplicate_bursts", "reorder_bursts", "corrupt_bursts",
           "delay_bursts", "silent_bursts", "bus_off_bursts")
_WHEELS = (None, "left", "right")


@dataclass
class FaultConfig:
    """What goes wrong, and when (fractions in [0, 1], times in s on the emulator's clock).

    Mutate it while the emulator runs (``faults.drop_fraction = 0.5``, or
    :meth:`update` with a dict, e.g. one JSON line from the CLI's stdin).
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
    low_battery: bool = False
    estop: bool = False

    def __post_init__(self) -> None:
        self.validate()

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

    def update(self, changes: dict[str, Any]) -> None:
        """Apply a dict of changes (unknown keys raise ``KeyError``; bursts as ``[[s, d]]``)."""
        known = {f.name for f in fields(self)}
        bad = set(changes) - known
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
            keep = []
            for f in self._delayed:
                (out if f.t_s <= t_s + 1e-12 else keep).append(f)
            self._delayed = keep
        return out
