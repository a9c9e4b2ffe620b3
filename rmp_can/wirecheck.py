"""The checked (slow, precise-error) side of the codec: how a value that does not fit its
wire field is refused, and the command range check.

The generated fast packers (:mod:`rmp_can._codec_gen`) try one unchecked ``struct`` call and,
only when it fails, run :func:`checked_pack`, which raises the :class:`CodecError` that says
what is wrong; so the accepted values and the bytes are exactly those of this path.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from typing import Any

from rmp_can.errors import CodecError, CommandRangeError
from rmp_can.messages import CONFIG_COMMANDS, Command, Field, Layout
from rmp_can.units import DEFAULT_PROFILE, ModelProfile

#: What an unchecked fast packer can raise on a bad value: struct refuses out-of-field
#: integers; round() NaN/inf; an unknown enum name is a KeyError; a non-float a TypeError.
PACK_ERRORS = (struct.error, ValueError, OverflowError, TypeError, KeyError)


def _q(value: float, scale: float, lo: int, hi: int, what: str) -> int:
    """Quantise an SI value to counts, refusing non-finite or out-of-field values."""
    if not math.isfinite(value):
        raise CodecError(f"{what}: {value!r} is not a finite number")
    counts = round(value * scale)
    if not lo <= counts <= hi:
        raise CodecError(f"{what}: {value!r} is {counts} counts, outside [{lo}, {hi}]")
    return counts


def _int(v: Any, lo: int, hi: int, what: str) -> int:
    if not isinstance(v, int) or not lo <= v <= hi:
        kind = "unsigned 16-bit" if lo == 0 else "signed 16-bit"
        raise CodecError(f"{what}: {v!r} is not an {kind} integer")
    return v


def _u16(v: int, what: str) -> int:
    return _int(v, 0, 0xFFFF, what)


def _words(ws: tuple[int, ...], n: int, what: str) -> tuple[int, ...]:
    if not isinstance(ws, (tuple, list)) or len(ws) != n:
        raise CodecError(f"{what}: expected {n} words, got {ws!r}")
    return tuple(_u16(w, what) for w in ws)


def _checked_slots(f: Field, v: Any, p: ModelProfile, what: str) -> tuple[int, ...]:
    """The wire slots of one field's value, or the CodecError that says why not."""
    if f.kind == "words":
        return _words(v, f.n, what)
    if f.kind == "enum":
        assert f.values is not None
        for code, name in f.values.items():
            if name == v:
                return (code,)
        raise CodecError(f"{what}: unknown {f.what} {v!r}; known: {', '.join(f.values.values())}")
    if f.kind == "i32":
        c = _q(v, getattr(p, f.scale), -(1 << 31), (1 << 31) - 1, what)   # type: ignore[arg-type]
        u = c & 0xFFFFFFFF
        return (u & 0xFFFF, u >> 16)
    lo, hi = (-0x8000, 0x7FFF) if f.kind == "s16" else (0, 0xFFFF)
    if f.scale is not None:
        return (_q(v if f.sign == 1 else -v, getattr(p, f.scale), lo, hi, what),)
    if f.per_count is not None:
        off = getattr(p, f.offset) if f.offset else 0.0
        return (_q(v - off if f.offset else v, 1.0 / getattr(p, f.per_count), lo, hi, what),)
    return (_int(v, lo, hi, what),)


def checked_pack(lay: Layout, p: ModelProfile, values: Sequence[Any]) -> bytes:
    """The payload of ``values`` (one per field of ``lay``), or the precise CodecError."""
    slots: list[int] = []
    for f, v in zip(lay.fields, values, strict=True):
        slots += _checked_slots(f, v, p, f"{lay.name}.{f.name}" if f.kind == "words"
                                else f.name)
    return struct.pack(lay.struct_format, *slots)


def check_command(cmd: Command, profile: ModelProfile = DEFAULT_PROFILE) -> None:
    """Raise :class:`CommandRangeError` unless every field of ``cmd`` is in range."""
    mv, mt = profile.max_velocity_counts, profile.max_turn_counts
    for name, value, lim in (("velocity_counts", cmd.velocity_counts, mv),
                             ("turn_counts", cmd.turn_counts, mt)):
        if not isinstance(value, int) or not -lim <= value <= lim:
            raise CommandRangeError(f"command {name} {value!r} outside [-{lim}, {lim}]")
    entry = CONFIG_COMMANDS.get(cmd.config_id)
    if entry is None:
        raise CommandRangeError(
            f"unknown configuration command id {cmd.config_id!r}; known: "
            + ", ".join(f"{k} ({v[0]})" for k, v in CONFIG_COMMANDS.items()))
    name, lo, hi = entry
    if not isinstance(cmd.config_param, int) or not lo <= cmd.config_param <= hi:
        raise CommandRangeError(
            f"configuration {name} (id {cmd.config_id}) parameter {cmd.config_param!r} "
            f"outside [{lo}, {hi}]")
