"""Pure encode/decode between RMP messages and 8-byte CAN payloads.

``decode(can_id, data, profile)`` turns a payload into a frozen message with SI fields;
``encode(message, profile)`` is its exact inverse on the wire:
``encode(decode(i, d, p), p) == d`` for every payload ``decode`` accepts.

Strict by design: a payload that is not 8 bytes raises :class:`FrameLengthError`, an ID the
protocol does not define raises :class:`UnknownMessageError`, a command field outside its
range raises :class:`CommandRangeError`, and an SI value that does not fit its wire field
raises :class:`CodecError`. The hot path is one precompiled ``struct`` call per frame.

Every decoder, packer and encoder is generated from the layout table
(:data:`rmp_can.messages.LAYOUTS`) by :mod:`rmp_can.codegen` into ``rmp_can/_codec_gen.py``
(checked in; a test proves it current): straight-line code with one ``struct`` call and no
per-field dispatch at run time (:func:`generated_source` shows it). :func:`cycle_packer`
builds a whole status cycle in one call, for emulators. The checked path and the
command range check are :mod:`rmp_can.wirecheck`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, cast

from rmp_can import _codec_gen
from rmp_can.errors import CodecError, CommandRangeError, FrameLengthError, UnknownMessageError
from rmp_can.messages import (
    CONFIG_IDS,
    LAYOUT_BY_ID,
    BodyDisplacement,
    Command,
    CommandEcho,
    CUStatus,
    Message,
    UIHeartbeat,
    WheelDisplacement,
)
from rmp_can.units import DEFAULT_PROFILE, ModelProfile
from rmp_can.wirecheck import _q, check_command

__all__ = ["DECODERS", "FRAME_LEN", "KNOWN_IDS", "check_command", "command_linear_mps",
           "command_yaw_rate_radps", "cycle_packer", "decode", "decode_message", "encode",
           "encode_fields", "encode_frame", "generated_source", "integrator_counts",
           "make_config_command", "make_velocity_command", "packer", "to_dict", "turn_counts",
           "velocity_counts"]

FRAME_LEN = 8

_DECODERS: dict[int, Any] = _codec_gen.DECODERS
_ENCODERS: dict[type, Any] = _codec_gen.ENCODERS
#: Status packers by CAN id, each ``(profile, *fields in message order) -> payload``.
_PACKERS: dict[int, Callable[..., bytes]] = {
    i: fn for i, fn in cast("dict[int, Callable[..., bytes]]", _codec_gen.PACKERS).items()
    if LAYOUT_BY_ID[i].sender == "RMP"}
#: What a cycle packer is: ``(*values) -> [(can_id, payload), ...]``.
_CyclePacker = Callable[..., list[tuple[int, bytes]]]
#: The generated cycle-packer factories by id order, ``(profile) -> cycle packer``
#: (``_codec_gen`` is untyped generated code: typed here).
_CYCLE_FACTORIES = cast("dict[tuple[int, ...], Callable[[ModelProfile], _CyclePacker]]",
                        _codec_gen.CYCLE_PACKER_FACTORIES)

KNOWN_IDS: frozenset[int] = frozenset(_DECODERS)
#: The generated decoders by id, ``(payload: 8 bytes, profile, strict) -> message``: what
#: :func:`decode` calls after its id and length checks (for a caller that has made them,
#: such as the status assembler's per-poll path).
DECODERS: Mapping[int, Callable[[bytes, ModelProfile, bool], Message]] = _DECODERS


def generated_source() -> str:
    """The Python source of every generated decoder (``_d``), packer (``_p``), encoder
    (``_e``) and cycle packer, for reading and debugging (``rmp_can/_codec_gen.py``)."""
    return Path(_codec_gen.__file__).read_text(encoding="utf-8")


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


_CYCLE_PACKERS: dict[tuple[tuple[int, ...], int], tuple[ModelProfile, _CyclePacker]] = {}


def cycle_packer(can_ids: Sequence[int], profile: ModelProfile = DEFAULT_PROFILE
                 ) -> Callable[..., list[tuple[int, bytes]]]:
    """A packer of several status messages at once, e.g. one status cycle:
    ``cycle_packer(ids, profile)(*values)`` takes every message's fields in order (as
    :func:`packer` does, but with each ``words`` tuple given as its separate words) and
    returns ``[(can_id, payload), ...]`` in ``can_ids`` order, the payloads exactly those of
    :func:`packer` (same checks, same errors). For the two status-cycle orders (CAN and USB,
    :data:`rmp_can.codegen.CYCLE_ORDERS`) one generated function with the profile's
    constants bound; any other order composes the per-message packers. Cached per
    (ids, profile)."""
    key = (tuple(can_ids), id(profile))
    hit = _CYCLE_PACKERS.get(key)
    if hit is not None and hit[0] is profile:
        return hit[1]
    for i in key[0]:
        if i not in _PACKERS:
            raise UnknownMessageError(i if isinstance(i, int) else -1,
                                      f"no status packer for id {i!r}")
    factory = _CYCLE_FACTORIES.get(key[0])
    fn = factory(profile) if factory is not None else _composed_packer(key[0], profile)
    _CYCLE_PACKERS[key] = (profile, fn)
    return fn


def _composed_packer(can_ids: tuple[int, ...], profile: ModelProfile
                     ) -> Callable[..., list[tuple[int, bytes]]]:
    plan = [(i, _PACKERS[i], tuple((f.kind == "words", f.n) for f in LAYOUT_BY_ID[i].fields))
            for i in can_ids]

    def pack_cycle(*values: Any) -> list[tuple[int, bytes]]:
        out = []
        k = 0
        for can_id, pack, fields in plan:
            args: list[Any] = []
            for is_words, n in fields:
                if is_words:
                    args.append(tuple(values[k:k + n]))
                    k += n
                else:
                    args.append(values[k])
                    k += 1
            out.append((can_id, pack(profile, *args)))
        return out

    return pack_cycle


# --- commands ------------------------------------------------------------------------------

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


def command_linear_mps(cmd: Command | CommandEcho,
                       profile: ModelProfile = DEFAULT_PROFILE) -> float:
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
    for f in msg.__slots__:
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
