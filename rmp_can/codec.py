"""Pure encode/decode between RMP messages and 8-byte CAN payloads.

``decode(can_id, data, profile)`` turns a payload into a frozen message with SI fields;
``encode(message, profile)`` is its exact inverse on the wire:
``encode(decode(i, d, p), p) == d`` for every payload ``decode`` accepts.

Strict by design: a payload that is not 8 bytes raises :class:`FrameLengthError`, an ID the
protocol does not define raises :class:`UnknownMessageError`, a command field outside its
range raises :class:`CommandRangeError`, and an SI value that does not fit its wire field
raises :class:`CodecError`. The hot path is one precompiled ``struct`` call per frame.

Every decoder, packer and encoder here is generated from the layout table
(:data:`rmp_can.messages.LAYOUTS`) when the module loads, as :mod:`dataclasses` generates
``__init__``: straight-line code with one ``struct`` call, no per-field dispatch at run time
(:func:`generated_source` shows it). :func:`cycle_packer` builds a whole status cycle in one
``struct`` call, for emulators.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from typing import Any, Callable

from rmp_can.errors import CodecError, CommandRangeError, FrameLengthError, UnknownMessageError
from rmp_can.messages import (
    CONFIG_COMMANDS, CONFIG_IDS, LAYOUT_BY_ID, LAYOUTS, BodyDisplacement, Command, CommandEcho,
    CUStatus, Field, Layout, Message, UIHeartbeat, WheelDisplacement,
)
from rmp_can.units import DEFAULT_PROFILE, ModelProfile

FRAME_LEN = 8

# Fast packers: SI fields in message-field order -> payload, without building a message.
# Each tries one unchecked struct call (struct itself refuses out-of-field integers; round()
# refuses NaN/inf; an unknown enum name is a KeyError) and only on failure runs the checked
# path, which raises the precise CodecError. So the accepted set and the bytes are exactly
# those of the checked path.
_PACK_ERRORS = (struct.error, ValueError, OverflowError, TypeError, KeyError)


# --- the checked path (slow, precise errors) -------------------------------------------------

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


def _checked_pack(lay: Layout, p: ModelProfile, values: Sequence[Any]) -> bytes:
    slots: list[int] = []
    for f, v in zip(lay.fields, values):
        slots += _checked_slots(f, v, p, f"{lay.name}.{f.name}" if f.kind == "words"
                                else f.name)
    return struct.pack(lay.struct_format, *slots)


# --- code generation from the layout table ---------------------------------------------------

def _decode_exprs(lay: Layout) -> tuple[list[str], list[str], list[str]]:
    """(slot variable names, checks to run, one expression per field) of a decoder."""
    slots: list[str] = []
    checks: list[str] = []
    exprs: list[str] = []
    for j, f in enumerate(lay.fields):
        base = len(slots)
        names = [f"s{base + i}" for i in range(f.slots)]
        slots += names
        s0 = names[0]
        if f.kind == "words":
            exprs.append("(" + ", ".join(names) + ",)")
        elif f.kind == "enum":
            checks.append(
                f"try:\n        v{j} = _V{j}[{s0}]\n    except KeyError:\n"
                f"        raise CodecError(f\"0x{lay.can_id:03X}: unknown {f.what} {{{s0}}}\") "
                f"from None")
            exprs.append(f"v{j}")
        elif f.kind == "i32":
            exprs.append(f"(({names[1]} << 16) | {s0}) / p.{f.scale}")
        elif f.scale is not None:
            exprs.append(f"{'-' if f.sign < 0 else ''}{s0} / p.{f.scale}")
        elif f.per_count is not None:
            exprs.append(f"p.{f.offset} + p.{f.per_count} * {s0}" if f.offset
                         else f"{s0} * p.{f.per_count}")
        else:
            exprs.append(s0)
    return slots, checks, exprs


def _encode_exprs(lay: Layout, args: Sequence[str | list[str]],
                  kp: Callable[[str, bool], str]) -> tuple[list[str], list[str]]:
    """(statements, slot expressions) packing ``args`` (one per field) for ``lay``. A words
    field's argument is a tuple variable, or a list of one variable per word;
    ``kp(attr, inverse)`` is how a profile constant (or its inverse) is written."""
    stmts: list[str] = []
    out: list[str] = []
    for j, (f, a) in enumerate(zip(lay.fields, args)):
        if f.kind == "words":
            if isinstance(a, list):
                out += a
            else:
                ws = [f"{a}_{i}" for i in range(f.n)]
                stmts.append(", ".join(ws) + f", = {a}")
                out += ws
            continue
        assert isinstance(a, str)
        if f.kind == "enum":
            out.append(f"_E{lay.can_id}_{j}[{a}]")
        elif f.kind == "i32":
            c = f"{a}_c"
            stmts.append(f"{c} = _round({a} * {kp(f.scale, False)})")   # type: ignore[arg-type]
            # the signed high word's struct range check is exactly the int32 range check
            out += [f"{c} & 0xFFFF", f"{c} >> 16"]
        elif f.scale is not None:
            out.append(f"_round({'-' if f.sign < 0 else ''}{a} * {kp(f.scale, False)})")
        elif f.per_count is not None:
            inv = kp(f.per_count, True)
            out.append(f"_round(({a} - {kp(f.offset, False)}) * {inv})" if f.offset
                       else f"_round({a} * {inv})")
        else:
            out.append(a)
    return stmts, out


def _layout_source(lay: Layout) -> str:
    """Decoder ``_d<id>(data, p, strict)``, packer ``_p<id>(p, *fields)`` and encoder
    ``_e<id>(msg, p)`` of one message."""
    i = lay.can_id
    names = [f.name for f in lay.fields]
    slots, checks, exprs = _decode_exprs(lay)
    post = "    if strict:\n        check_command(m, p)\n" if lay.cls is Command else ""
    body = "".join(f"    {c}\n" for c in checks)
    # The message is built with its slots' descriptors, not the frozen dataclass __init__
    # (one object.__setattr__ per field): the same object, ~40 % cheaper (the driver
    # decodes ~600 frames per simulated second).
    sets = "".join(f"    _F{i}_{j}(m, {e})\n" for j, e in enumerate(exprs))
    dec = (f"def _d{i}(data, p, strict):\n"
           f"    {', '.join(slots)} = _S{i}.unpack(data)\n{body}"
           f"    m = _new(_C{i})\n{sets}{post}    return m\n")
    stmts, out = _encode_exprs(
        lay, names, lambda attr, inv: f"(1.0 / p.{attr})" if inv else f"p.{attr}")
    inner = "".join(f"        {s}\n" for s in stmts)
    pack = (f"def _p{i}(p, {', '.join(names)}):\n    try:\n{inner}"
            f"        return _S{i}.pack({', '.join(out)})\n"
            f"    except _PACK_ERRORS:\n"
            f"        return _checked_pack(_L{i}, p, ({', '.join(names)},))\n")
    check = "    check_command(m, p)\n" if lay.cls is Command else ""
    enc = (f"def _e{i}(m, p):\n{check}"
           f"    return _p{i}(p, {', '.join('m.' + n for n in names)})\n")
    return dec + "\n" + pack + "\n" + enc


def _namespace() -> dict[str, Any]:
    # _round: float.__round__, what round() calls for a float, without round()'s method
    # lookup (2.4x fewer instructions); anything not a float (an int, a str) raises
    # TypeError and takes the checked path, which rounds with round() itself.
    ns: dict[str, Any] = {"CodecError": CodecError, "_PACK_ERRORS": _PACK_ERRORS,
                          "_checked_pack": _checked_pack, "_new": object.__new__,
                          "_round": float.__round__}
    for lay in LAYOUTS:
        i = lay.can_id
        ns[f"_S{i}"] = struct.Struct(lay.struct_format)
        ns[f"_C{i}"] = lay.cls
        ns[f"_L{i}"] = lay
        for j, f in enumerate(lay.fields):
            ns[f"_F{i}_{j}"] = lay.cls.__dict__[f.name].__set__   # the slot's descriptor
        for j, f in enumerate(lay.fields):
            if f.kind == "enum":
                assert f.values is not None
                ns[f"_E{i}_{j}"] = {name: code for code, name in f.values.items()}
    return ns


def _compile() -> tuple[dict[int, Any], dict[int, Any], dict[type, Any], str]:
    decoders: dict[int, Any] = {}
    packers: dict[int, Any] = {}
    encoders: dict[type, Any] = {}
    sources = []
    for lay in LAYOUTS:
        # decoders build messages without __init__ (see _layout_source): nothing may hide there
        assert not hasattr(lay.cls, "__post_init__"), f"{lay.name}: decoders skip __post_init__"
        src = _layout_source(lay)
        ns = _namespace()
        for j, f in enumerate(lay.fields):
            if f.kind == "enum":
                ns[f"_V{j}"] = f.values      # the decoder's value table of field j
        ns["check_command"] = lambda m, p: check_command(m, p)   # defined further down
        exec(compile(src, f"<rmp_can.codec layout 0x{lay.can_id:03X}>", "exec"), ns)
        i = lay.can_id
        decoders[i], packers[i], encoders[lay.cls] = ns[f"_d{i}"], ns[f"_p{i}"], ns[f"_e{i}"]
        sources.append(src)
    return decoders, packers, encoders, "\n\n".join(sources)


_DECODERS, _ALL_PACKERS, _ENCODERS, _SOURCE = _compile()
#: Status packers by CAN id, each ``(profile, *fields in message order) -> payload``.
_PACKERS: dict[int, Callable[..., bytes]] = {
    i: fn for i, fn in _ALL_PACKERS.items() if LAYOUT_BY_ID[i].sender == "RMP"}

KNOWN_IDS: frozenset[int] = frozenset(_DECODERS)


def generated_source() -> str:
    """The Python source of every generated decoder (``_d``), packer (``_p``) and encoder
    (``_e``), for reading and debugging."""
    return _SOURCE


# --- decoding --------------------------------------------------------------------------------

def decode(can_id: int, data: bytes | bytearray | memoryview,
           profile: ModelProfile = DEFAULT_PROFILE, *, strict: bool = True) -> Message:
    """Decode one 8-byte payload of the given 11-bit ID into a message.

    ``strict=False`` only relaxes the command range check (an emulator that saturates
    out-of-range commands, as firmware does, decodes with it); lengths and IDs are always
    checked.
    """
    try:
        decoder = _DECODERS[can_id]
    except (KeyError, TypeError):
        raise UnknownMessageError(can_id if isinstance(can_id, int) else -1) from None
    if len(data) != FRAME_LEN:
        raise FrameLengthError(
            f"0x{can_id:03X}: payload is {len(data)} bytes, the RMP always sends {FRAME_LEN}")
    return decoder(bytes(data), profile, strict)  # type: ignore[no-any-return]


def decode_message(msg: Any, profile: ModelProfile = DEFAULT_PROFILE, *,
                   strict: bool = True) -> Message:
    """Decode anything with ``arbitration_id``, ``data`` (and optionally ``is_extended_id``),
    such as a ``can.Message``. 29-bit frames are never RMP frames."""
    if getattr(msg, "is_extended_id", False):
        raise UnknownMessageError(msg.arbitration_id,
                                  f"extended (29-bit) id 0x{msg.arbitration_id:08X} is not an "
                                  "RMP message")
    return decode(msg.arbitration_id, msg.data, profile, strict=strict)


# --- encoding --------------------------------------------------------------------------------

def packer(can_id: int) -> Callable[..., bytes]:
    """The fast encoder of one status message: ``packer(0x401)(profile, pitch_rad, ...)``
    takes the message's fields, in dataclass order, as positional SI values and returns the
    payload that ``encode`` would give for the equivalent message (same checks, same errors).
    For emulators that send hundreds of frames per simulated second."""
    try:
        return _PACKERS[can_id]
    except (KeyError, TypeError):
        raise UnknownMessageError(can_id if isinstance(can_id, int) else -1,
                                  f"no status packer for id {can_id!r}") from None


def encode_fields(can_id: int, fields: tuple[Any, ...],
                  profile: ModelProfile = DEFAULT_PROFILE) -> bytes:
    """Encode a status message given as ``(can_id, fields in message order)``."""
    return packer(can_id)(profile, *fields)


def encode(msg: Message, profile: ModelProfile = DEFAULT_PROFILE) -> bytes:
    """Encode a message to its 8-byte payload (its ID is ``type(msg).CAN_ID``)."""
    enc = _ENCODERS.get(type(msg))
    if enc is None:
        raise CodecError(f"cannot encode {msg!r}: not an RMP message")
    return enc(msg, profile)  # type: ignore[no-any-return]


def encode_frame(msg: Message, profile: ModelProfile = DEFAULT_PROFILE) -> tuple[int, bytes]:
    """``(can_id, payload)`` of a message."""
    return type(msg).CAN_ID, encode(msg, profile)


_CYCLE_PACKERS: dict[tuple[tuple[int, ...], int], tuple[ModelProfile, Any]] = {}


def cycle_packer(can_ids: Sequence[int], profile: ModelProfile = DEFAULT_PROFILE
                 ) -> Callable[..., list[tuple[int, bytes]]]:
    """A packer of several status messages at once, e.g. one status cycle:
    ``cycle_packer(ids, profile)(*values)`` takes every message's fields in order (as
    :func:`packer` does, but with each ``words`` tuple given as its separate words) and
    returns ``[(can_id, payload), ...]`` in ``can_ids`` order, the payloads exactly those of
    :func:`packer` (same checks, same errors). One ``struct`` call for the lot, with the
    profile's constants bound in; cached per (ids, profile)."""
    key = (tuple(can_ids), id(profile))
    hit = _CYCLE_PACKERS.get(key)
    if hit is not None and hit[0] is profile:
        return hit[1]  # type: ignore[no-any-return]
    lays = []
    for i in key[0]:
        if i not in _PACKERS:
            raise UnknownMessageError(i if isinstance(i, int) else -1,
                                      f"no status packer for id {i!r}")
        lays.append(LAYOUT_BY_ID[i])
    consts: dict[str, float] = {}

    def kp(attr: str, inverse: bool) -> str:
        name = f"{'kinv' if inverse else 'k'}_{attr}"
        consts[name] = 1.0 / getattr(profile, attr) if inverse else getattr(profile, attr)
        return name

    args: list[str] = []
    stmts: list[str] = []
    slots: list[str] = []
    calls: list[str] = []          # the per-message packer calls of the checked fallback
    for m, lay in enumerate(lays):
        fargs: list[str | list[str]] = []
        call_args = []
        for j, f in enumerate(lay.fields):
            if f.kind == "words":
                ws = [f"m{m}_{j}_{w}" for w in range(f.n)]
                args += ws
                fargs.append(ws)
                call_args.append("(" + ", ".join(ws) + ",)")
            else:
                args.append(f"m{m}_{j}")
                fargs.append(f"m{m}_{j}")
                call_args.append(f"m{m}_{j}")
        st, out = _encode_exprs(lay, fargs, kp)
        stmts += st
        slots += out
        calls.append(f"(0x{lay.can_id:03X}, _p{lay.can_id}(_prof, {', '.join(call_args)}))")
    fmt = ">" + "".join(lay.struct_format[1:] for lay in lays)
    pieces = ", ".join(f"(0x{lay.can_id:03X}, b[{8 * m}:{8 * m + 8}])"
                       for m, lay in enumerate(lays))
    inner = "".join(f"        {s}\n" for s in stmts)
    src = (f"def pack_cycle({', '.join(args)}):\n    try:\n{inner}"
           f"        b = _S.pack({', '.join(slots)})\n"
           f"    except _PACK_ERRORS:\n        return [{', '.join(calls)}]\n"
           f"    return [{pieces}]\n")
    ns: dict[str, Any] = {**_namespace(), **consts, "_S": struct.Struct(fmt), "_prof": profile}
    for i, fn in _PACKERS.items():
        ns[f"_p{i}"] = fn
    exec(compile(src, "<rmp_can.codec cycle packer>", "exec"), ns)
    fn = ns["pack_cycle"]
    fn.source = src
    _CYCLE_PACKERS[key] = (profile, fn)
    return fn  # type: ignore[no-any-return]


# --- commands ------------------------------------------------------------------------------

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


def velocity_counts(linear_mps: float, profile: ModelProfile = DEFAULT_PROFILE) -> int:
    """Velocity command counts for ``linear_mps`` (strict: raises outside +-1176 counts)."""
    return _q(linear_mps, profile.velocity_cmd_counts_per_mps, -profile.max_velocity_counts,
              profile.max_velocity_counts, "linear_mps")


def turn_counts(yaw_rate_radps: float, profile: ModelProfile = DEFAULT_PROFILE) -> int:
    """Turn command counts for a CCW-positive ``yaw_rate_radps`` (strict: +-1024 counts)."""
    return _q(yaw_rate_radps, profile.turn_cmd_counts_per_radps, -profile.max_turn_counts,
              profile.max_turn_counts, "yaw_rate_radps")


def make_velocity_command(linear_mps: float, yaw_rate_radps: float,
                          profile: ModelProfile = DEFAULT_PROFILE) -> Command:
    """Pure builder of a motion-only 0x413. Raises :class:`CommandRangeError` (a
    :class:`CodecError`) for non-finite or out-of-range values; clamping is the driver's job."""
    try:
        return Command(velocity_counts(linear_mps, profile), turn_counts(yaw_rate_radps, profile))
    except CommandRangeError:
        raise
    except CodecError as exc:
        raise CommandRangeError(str(exc)) from None


def make_config_command(config: int | str, param: int, *, velocity_counts: int = 0,
                        turn_counts: int = 0,
                        profile: ModelProfile = DEFAULT_PROFILE) -> Command:
    """Pure builder of a 0x413 carrying a configuration command (by id or name, e.g.
    ``"velocity_scale"``) and, by default, zero motion."""
    cid = CONFIG_IDS.get(config) if isinstance(config, str) else config
    if cid is None:
        raise CommandRangeError(f"unknown configuration command {config!r}; known: "
                                + ", ".join(CONFIG_IDS))
    cmd = Command(velocity_counts, turn_counts, cid, param)
    check_command(cmd, profile)
    return cmd


def command_linear_mps(cmd: Command | CommandEcho, profile: ModelProfile = DEFAULT_PROFILE) -> float:
    return cmd.velocity_counts / profile.velocity_cmd_counts_per_mps


def command_yaw_rate_radps(cmd: Command | CommandEcho,
                           profile: ModelProfile = DEFAULT_PROFILE) -> float:
    return cmd.turn_counts / profile.turn_cmd_counts_per_radps


def integrator_counts(msg: WheelDisplacement | BodyDisplacement,
                      profile: ModelProfile = DEFAULT_PROFILE) -> tuple[int, int]:
    """The exact int32 counter values behind an integrator message (left/right, or
    fore-aft/yaw); exact because every int32 survives ``counts / k * k`` in float64."""
    if isinstance(msg, WheelDisplacement):
        k = profile.displacement_counts_per_m
        return round(msg.left_wheel_m * k), round(msg.right_wheel_m * k)
    return (round(msg.fore_aft_m * profile.displacement_counts_per_m),
            round(msg.yaw_rad * profile.yaw_counts_per_rad))


# --- plain records -------------------------------------------------------------------------

def to_dict(msg: Message, profile: ModelProfile = DEFAULT_PROFILE) -> dict[str, Any]:
    """A JSON-ready dict of the message's fields plus useful derived values."""
    out: dict[str, Any] = {}
    for f in msg.__slots__:  # type: ignore[union-attr]
        v = getattr(msg, f)
        out[f] = list(v) if isinstance(v, tuple) else v
    if isinstance(msg, CUStatus):
        out["hardware_mode"] = msg.hardware_mode
        out["motors_enabled"] = msg.motors_enabled
        out["flags"] = msg.flags
    elif isinstance(msg, (Command, CommandEcho)):
        out["linear_mps"] = command_linear_mps(msg, profile)
        out["yaw_rate_radps"] = command_yaw_rate_radps(msg, profile)
        if isinstance(msg, Command):
            out["config_name"] = msg.config_name
    elif isinstance(msg, UIHeartbeat):
        out["ui_battery_word"] = msg.ui_battery_word
    return out
