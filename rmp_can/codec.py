"""Pure encode/decode between RMP messages and 8-byte CAN payloads.

``decode(can_id, data, profile)`` turns a payload into a frozen message with SI fields;
``encode(message, profile)`` is its exact inverse on the wire:
``encode(decode(i, d, p), p) == d`` for every payload ``decode`` accepts.

Strict by design: a payload that is not 8 bytes raises :class:`FrameLengthError`, an ID the
protocol does not define raises :class:`UnknownMessageError`, a command field outside its
range raises :class:`CommandRangeError`, and an SI value that does not fit its wire field
raises :class:`CodecError`. The hot path is one precompiled ``struct`` call per frame.
"""

from __future__ import annotations

import math
import struct
from typing import Any, Callable

from rmp_can import ids
from rmp_can.errors import CodecError, CommandRangeError, FrameLengthError, UnknownMessageError
from rmp_can.messages import (
    CONFIG_COMMANDS, CONFIG_IDS, GAIN_SCHEDULES, GAIN_VALUES, MODE_VALUES, MODES, Attitude,
    BodyDisplacement, Command, CommandEcho, CUStatus, Header, Message, MotorTorque, Power,
    Shutdown, UIHeartbeat, WheelDisplacement, WheelSpeeds,
)
from rmp_can.units import DEFAULT_PROFILE, ModelProfile

FRAME_LEN = 8

_U4 = struct.Struct(">HHHH")
_S4 = struct.Struct(">hhhh")
_SSSU = struct.Struct(">hhhH")
_I32X2 = struct.Struct(">HhHh")   # low word (unsigned), high word (signed), twice
_SSUU = struct.Struct(">hhHH")


# --- decoders ------------------------------------------------------------------------------

def _d_header(data: bytes, p: ModelProfile, strict: bool) -> Header:
    b, w1, w2, w3 = _U4.unpack(data)
    return Header(b, (w1, w2, w3))


def _d_attitude(data: bytes, p: ModelProfile, strict: bool) -> Attitude:
    a, ar, r, rr = _S4.unpack(data)
    k = p.angle_counts_per_rad
    return Attitude(a / k, ar / k, r / k, rr / k)


def _d_wheel_speeds(data: bytes, p: ModelProfile, strict: bool) -> WheelSpeeds:
    lw, rw, yaw_cw, frames = _SSSU.unpack(data)
    k = p.wheel_speed_counts_per_mps
    return WheelSpeeds(lw / k, rw / k, -yaw_cw / p.angle_counts_per_rad, frames)


def _d_wheel_disp(data: bytes, p: ModelProfile, strict: bool) -> WheelDisplacement:
    ll, lh, rl, rh = _I32X2.unpack(data)
    k = p.displacement_counts_per_m
    return WheelDisplacement(((lh << 16) | ll) / k, ((rh << 16) | rl) / k)


def _d_body_disp(data: bytes, p: ModelProfile, strict: bool) -> BodyDisplacement:
    fl, fh, yl, yh = _I32X2.unpack(data)
    return BodyDisplacement(((fh << 16) | fl) / p.displacement_counts_per_m,
                            ((yh << 16) | yl) / p.yaw_counts_per_rad)


def _d_torque(data: bytes, p: ModelProfile, strict: bool) -> MotorTorque:
    lt, rt, w2, w3 = _SSUU.unpack(data)
    k = p.torque_counts_per_nm
    return MotorTorque(lt / k, rt / k, (w2, w3))


def _d_power(data: bytes, p: ModelProfile, strict: bool) -> Power:
    mode, gain, ui, base = _U4.unpack(data)
    try:
        mode_name = MODES[mode]
    except KeyError:
        raise CodecError(f"0x406: unknown operational mode {mode}") from None
    try:
        gain_name = GAIN_SCHEDULES[gain]
    except KeyError:
        raise CodecError(f"0x406: unknown gain schedule {gain}") from None
    return Power(mode_name, gain_name, p.ui_battery_offset_v + p.ui_battery_v_per_count * ui,
                 base * p.base_battery_v_per_count)


def _d_echo(data: bytes, p: ModelProfile, strict: bool) -> CommandEcho:
    v, t, w2, w3 = _SSUU.unpack(data)
    return CommandEcho(v, t, (w2, w3))


def _d_cu(data: bytes, p: ModelProfile, strict: bool) -> CUStatus:
    return CUStatus(*_U4.unpack(data))


def _d_ui(data: bytes, p: ModelProfile, strict: bool) -> UIHeartbeat:
    return UIHeartbeat(_U4.unpack(data))


def _d_shutdown(data: bytes, p: ModelProfile, strict: bool) -> Shutdown:
    return Shutdown(_U4.unpack(data))


def _d_command(data: bytes, p: ModelProfile, strict: bool) -> Command:
    v, t, cid, param = _SSUU.unpack(data)
    cmd = Command(v, t, cid, param)
    if strict:
        check_command(cmd, p)
    return cmd


_DECODERS: dict[int, Callable[[bytes, ModelProfile, bool], Message]] = {
    ids.HEADER: _d_header,
    ids.ATTITUDE: _d_attitude,
    ids.WHEEL_SPEEDS: _d_wheel_speeds,
    ids.WHEEL_DISPLACEMENT: _d_wheel_disp,
    ids.BODY_DISPLACEMENT: _d_body_disp,
    ids.MOTOR_TORQUE: _d_torque,
    ids.POWER: _d_power,
    ids.COMMAND_ECHO: _d_echo,
    ids.CU_STATUS: _d_cu,
    ids.UI_HEARTBEAT: _d_ui,
    ids.SHUTDOWN: _d_shutdown,
    ids.COMMAND: _d_command,
}

KNOWN_IDS: frozenset[int] = frozenset(_DECODERS)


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
    return decoder(bytes(data), profile, strict)


def decode_message(msg: Any, profile: ModelProfile = DEFAULT_PROFILE, *,
                   strict: bool = True) -> Message:
    """Decode anything with ``arbitration_id``, ``data`` (and optionally ``is_extended_id``),
    such as a ``can.Message``. 29-bit frames are never RMP frames."""
    if getattr(msg, "is_extended_id", False):
        raise UnknownMessageError(msg.arbitration_id,
                                  f"extended (29-bit) id 0x{msg.arbitration_id:08X} is not an "
                                  "RMP message")
    return decode(msg.arbitration_id, msg.data, profile, strict=strict)


# --- encoders ------------------------------------------------------------------------------

def _q(value: float, scale: float, lo: int, hi: int, what: str) -> int:
    """Quantise an SI value to counts, refusing non-finite or out-of-field values."""
    if not math.isfinite(value):
        raise CodecError(f"{what}: {value!r} is not a finite number")
    counts = round(value * scale)
    if not lo <= counts <= hi:
        raise CodecError(f"{what}: {value!r} is {counts} counts, outside [{lo}, {hi}]")
    return counts


def _s16(v: float, k: float, what: str) -> int:
    return _q(v, k, -0x8000, 0x7FFF, what)


def _i32_words(v: float, k: float, what: str) -> tuple[int, int]:
    c = _q(v, k, -(1 << 31), (1 << 31) - 1, what)
    u = c & 0xFFFFFFFF
    return u & 0xFFFF, u >> 16


def _u16(v: int, what: str) -> int:
    if not isinstance(v, int) or not 0 <= v <= 0xFFFF:
        raise CodecError(f"{what}: {v!r} is not an unsigned 16-bit integer")
    return v


def _words(ws: tuple[int, ...], n: int, what: str) -> tuple[int, ...]:
    if len(ws) != n:
        raise CodecError(f"{what}: expected {n} words, got {len(ws)}")
    return tuple(_u16(w, what) for w in ws)


# Fast status packers: SI fields in message-field order -> payload, without building a message.
# Each tries one unchecked struct call (struct itself refuses out-of-field integers; round()
# refuses NaN/inf) and only on failure re-runs the checked path, which raises the precise
# CodecError. So the accepted set and the bytes are exactly those of the checked encoders.

_PACK_ERRORS = (struct.error, ValueError, OverflowError, TypeError)


def _pack_attitude(p: ModelProfile, pitch_rad: float, pitch_rate_radps: float,
                   roll_rad: float, roll_rate_radps: float) -> bytes:
    k = p.angle_counts_per_rad
    try:
        return _S4.pack(round(pitch_rad * k), round(pitch_rate_radps * k), round(roll_rad * k),
                        round(roll_rate_radps * k))
    except _PACK_ERRORS:
        return _S4.pack(_s16(pitch_rad, k, "pitch_rad"),
                        _s16(pitch_rate_radps, k, "pitch_rate_radps"),
                        _s16(roll_rad, k, "roll_rad"),
                        _s16(roll_rate_radps, k, "roll_rate_radps"))


def _pack_wheel_speeds(p: ModelProfile, left_wheel_mps: float, right_wheel_mps: float,
                       yaw_rate_radps: float, servo_frames: int) -> bytes:
    k = p.wheel_speed_counts_per_mps
    try:
        return _SSSU.pack(round(left_wheel_mps * k), round(right_wheel_mps * k),
                          round(-yaw_rate_radps * p.angle_counts_per_rad), servo_frames)
    except _PACK_ERRORS:
        return _SSSU.pack(_s16(left_wheel_mps, k, "left_wheel_mps"),
                          _s16(right_wheel_mps, k, "right_wheel_mps"),
                          _s16(-yaw_rate_radps, p.angle_counts_per_rad, "yaw_rate_radps"),
                          _u16(servo_frames, "servo_frames"))


def _pack_wheel_disp(p: ModelProfile, left_wheel_m: float, right_wheel_m: float) -> bytes:
    k = p.displacement_counts_per_m
    try:
        lc, rc = round(left_wheel_m * k), round(right_wheel_m * k)
        # the signed high word's struct range check is exactly the int32 range check
        return _I32X2.pack(lc & 0xFFFF, lc >> 16, rc & 0xFFFF, rc >> 16)
    except _PACK_ERRORS:
        return _U4.pack(*_i32_words(left_wheel_m, k, "left_wheel_m"),
                        *_i32_words(right_wheel_m, k, "right_wheel_m"))


def _pack_body_disp(p: ModelProfile, fore_aft_m: float, yaw_rad: float) -> bytes:
    try:
        fc = round(fore_aft_m * p.displacement_counts_per_m)
        yc = round(yaw_rad * p.yaw_counts_per_rad)
        return _I32X2.pack(fc & 0xFFFF, fc >> 16, yc & 0xFFFF, yc >> 16)
    except _PACK_ERRORS:
        return _U4.pack(*_i32_words(fore_aft_m, p.displacement_counts_per_m, "fore_aft_m"),
                        *_i32_words(yaw_rad, p.yaw_counts_per_rad, "yaw_rad"))


def _pack_torque(p: ModelProfile, left_torque_nm: float, right_torque_nm: float,
                 words: tuple[int, int] = (0x0080, 0)) -> bytes:
    k = p.torque_counts_per_nm
    try:
        w2, w3 = words
        return _SSUU.pack(round(left_torque_nm * k), round(right_torque_nm * k), w2, w3)
    except _PACK_ERRORS:
        return _SSUU.pack(_s16(left_torque_nm, k, "left_torque_nm"),
                          _s16(right_torque_nm, k, "right_torque_nm"),
                          *_words(words, 2, "motor_torque.words"))


def _pack_power(p: ModelProfile, mode: str, gain_schedule: str, ui_battery_v: float,
                base_battery_v: float) -> bytes:
    try:
        m = MODE_VALUES[mode]
        g = GAIN_VALUES[gain_schedule]
    except KeyError as exc:
        raise CodecError(f"power: unknown mode or gain schedule {exc.args[0]!r}") from None
    ui_k, base_k = 1.0 / p.ui_battery_v_per_count, 1.0 / p.base_battery_v_per_count
    try:
        return _U4.pack(m, g, round((ui_battery_v - p.ui_battery_offset_v) * ui_k),
                        round(base_battery_v * base_k))
    except _PACK_ERRORS:
        return _U4.pack(m, g, _q(ui_battery_v - p.ui_battery_offset_v, ui_k, 0, 0xFFFF,
                                 "ui_battery_v"),
                        _q(base_battery_v, base_k, 0, 0xFFFF, "base_battery_v"))


def _pack_echo(p: ModelProfile, velocity_counts: int, turn_counts: int,
               words: tuple[int, int] = (0, 0)) -> bytes:
    _s16(velocity_counts, 1, "velocity_counts")
    _s16(turn_counts, 1, "turn_counts")
    return _SSUU.pack(velocity_counts, turn_counts, *_words(words, 2, "command_echo.words"))


def _pack_header(p: ModelProfile, build_id: int, words: tuple[int, int, int] = (0, 0, 0)) -> bytes:
    try:
        w1, w2, w3 = words
        return _U4.pack(build_id, w1, w2, w3)
    except _PACK_ERRORS:
        return _U4.pack(_u16(build_id, "build_id"), *_words(words, 3, "header.words"))


def _pack_cu(p: ModelProfile, mode_word: int, status_word_1: int, status_word_2: int,
             word3: int = 0) -> bytes:
    try:
        return _U4.pack(mode_word, status_word_1, status_word_2, word3)
    except _PACK_ERRORS:
        return _U4.pack(_u16(mode_word, "mode_word"), _u16(status_word_1, "status_word_1"),
                        _u16(status_word_2, "status_word_2"), _u16(word3, "word3"))


def _pack_ui(p: ModelProfile, words: tuple[int, int, int, int]) -> bytes:
    return _U4.pack(*_words(words, 4, "ui_heartbeat.words"))


#: Status packers by CAN id, each ``(profile, *fields in message order) -> payload``.
_PACKERS: dict[int, Callable[..., bytes]] = {
    ids.HEADER: _pack_header,
    ids.ATTITUDE: _pack_attitude,
    ids.WHEEL_SPEEDS: _pack_wheel_speeds,
    ids.WHEEL_DISPLACEMENT: _pack_wheel_disp,
    ids.BODY_DISPLACEMENT: _pack_body_disp,
    ids.MOTOR_TORQUE: _pack_torque,
    ids.POWER: _pack_power,
    ids.COMMAND_ECHO: _pack_echo,
    ids.CU_STATUS: _pack_cu,
    ids.UI_HEARTBEAT: _pack_ui,
}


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
    p = profile
    t = type(msg)
    if t is Attitude:
        return _pack_attitude(p, msg.pitch_rad, msg.pitch_rate_radps, msg.roll_rad,
                              msg.roll_rate_radps)
    if t is WheelSpeeds:
        return _pack_wheel_speeds(p, msg.left_wheel_mps, msg.right_wheel_mps,
                                  msg.yaw_rate_radps, msg.servo_frames)
    if t is WheelDisplacement:
        return _pack_wheel_disp(p, msg.left_wheel_m, msg.right_wheel_m)
    if t is BodyDisplacement:
        return _pack_body_disp(p, msg.fore_aft_m, msg.yaw_rad)
    if t is MotorTorque:
        return _pack_torque(p, msg.left_torque_nm, msg.right_torque_nm, msg.words)
    if t is Power:
        return _pack_power(p, msg.mode, msg.gain_schedule, msg.ui_battery_v, msg.base_battery_v)
    if t is CommandEcho:
        return _pack_echo(p, msg.velocity_counts, msg.turn_counts, msg.words)
    if t is Command:
        check_command(msg, p)
        return _SSUU.pack(msg.velocity_counts, msg.turn_counts, msg.config_id, msg.config_param)
    if t is Header:
        return _pack_header(p, msg.build_id, msg.words)
    if t is CUStatus:
        return _pack_cu(p, msg.mode_word, msg.status_word_1, msg.status_word_2, msg.word3)
    if t in (UIHeartbeat, Shutdown):
        return _U4.pack(*_words(msg.words, 4, f"{msg.NAME}.words"))
    raise CodecError(f"cannot encode {msg!r}: not an RMP message")


def encode_frame(msg: Message, profile: ModelProfile = DEFAULT_PROFILE) -> tuple[int, bytes]:
    """``(can_id, payload)`` of a message."""
    return type(msg).CAN_ID, encode(msg, profile)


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
