"""RMP messages as frozen dataclasses with SI field names (docs/protocol.md §4 and §5; source
keys such as ACFR-DEFS in comments are those of its source table).

Status messages carry SI values (m, m/s, rad, rad/s, N*m, V), already in the project's
frames (REP 103, CCW-positive). Bytes whose meaning no source confirms are kept raw
(``*_words``) so that ``encode(decode(frame)) == frame`` for every frame.
The command message carries wire counts, since that is what the RMP acts on; its SI view
needs a model profile (:func:`rmp_can.codec.to_dict`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Union

from rmp_can import ids

# --- tables -------------------------------------------------------------------------------

#: 0x406 slot 0 and config command 16 values.
MODES: dict[int, str] = {0: "disabled", 1: "tractor", 2: "balance", 3: "power_down"}
MODE_VALUES: dict[str, int] = {v: k for k, v in MODES.items()}
#: 0x406 slot 1 and config command 13 values.
GAIN_SCHEDULES: dict[int, str] = {0: "light", 1: "tall", 2: "heavy"}
GAIN_VALUES: dict[str, int] = {v: k for k, v in GAIN_SCHEDULES.items()}

#: 0x680 status word 1 bits (ACFR-DEFS, Interface Guide 2.4.1).
STATUS_WORD_1_BITS: dict[int, str] = {
    0x0001: "safety_shutdown_1",
    0x0004: "safety_shutdown_2",
    0x0008: "disable_response",
    0x0010: "speed_limit_4mph",
    0x0020: "speed_limit_0mph",
    0x0040: "system_integrity_fault",
    0x0080: "motors_enabled",
    0x0100: "balance_mode",
    0x0200: "yaw_transient",
    0x0400: "empty_battery_hazard",
    0x1000: "wheel_slip",
    0x2000: "motor_feedback_fault",
    0x4000: "low_battery_hazard",
}
MOTORS_ENABLED_BIT = 0x0080
#: 0x680 status word 2 bits, side A (side B is the same shifted left by 8).
STATUS_WORD_2_BITS: dict[int, str] = {
    0x01: "pitch_limit_exceeded",
    0x02: "estop_open",
    0x04: "position_error_limit",
    0x08: "max_velocity_exceeded",
    0x10: "battery_empty",
    0x20: "battery_temperature",
    0x40: "roll_limit_exceeded",
    0x80: "low_bus_voltage",
}
#: ACFR-RX classification of status word 1 bits as faults (the rest are warnings).
STATUS_WORD_1_FAULTS = 0x0001 | 0x0004 | 0x0040 | 0x0400
#: Word-2 flags that are faults (all but max velocity and low bus voltage), both sides.
STATUS_WORD_2_FAULTS = (0xFF & ~(0x08 | 0x80)) * 0x0101

#: Configuration command IDs (0x413 bytes 4-5) -> (name, min param, max param).
CONFIG_COMMANDS: dict[int, tuple[str, int, int]] = {
    0: ("none", 0, 0xFFFF),
    10: ("velocity_scale", 0, 16),
    11: ("acceleration_scale", 0, 16),
    12: ("turn_scale", 0, 16),
    13: ("gain_schedule", 0, 2),
    14: ("current_limit_scale", 0, 256),
    15: ("balance_lockout", 0, 1),
    16: ("operational_mode", 1, 3),
    50: ("reset_integrators", 0x01, 0x0F),
}
CONFIG_IDS: dict[str, int] = {name: cid for cid, (name, _, _) in CONFIG_COMMANDS.items()}
#: Reset-integrators bitfield (config 50).
RESET_RIGHT_WHEEL, RESET_LEFT_WHEEL, RESET_YAW, RESET_FORE_AFT = 0x01, 0x02, 0x04, 0x08
RESET_ALL = 0x0F


def _flags(word: int, table: dict[int, str]) -> list[str]:
    return [name for bit, name in table.items() if word & bit]


# --- status messages (RMP -> host) ---------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Header:
    """0x400, status message 1: firmware build id; the other slots are undocumented."""

    CAN_ID: ClassVar[int] = ids.HEADER
    NAME: ClassVar[str] = "header"
    build_id: int
    words: tuple[int, int, int] = (0, 0, 0)


@dataclass(frozen=True, slots=True)
class Attitude:
    """0x401: body pitch and roll (rad) and their rates (rad/s)."""

    CAN_ID: ClassVar[int] = ids.ATTITUDE
    NAME: ClassVar[str] = "attitude"
    pitch_rad: float
    pitch_rate_radps: float
    roll_rad: float
    roll_rate_radps: float


@dataclass(frozen=True, slots=True)
class WheelSpeeds:
    """0x402: wheel speeds (m/s), CCW-positive yaw rate (rad/s; the wire is CW-positive)
    and the uint16 servo-frame counter (+1 per 10 ms)."""

    CAN_ID: ClassVar[int] = ids.WHEEL_SPEEDS
    NAME: ClassVar[str] = "wheel_speeds"
    left_wheel_mps: float
    right_wheel_mps: float
    yaw_rate_radps: float
    servo_frames: int


@dataclass(frozen=True, slots=True)
class WheelDisplacement:
    """0x403: integrated wheel displacements (m) from int32 counters."""

    CAN_ID: ClassVar[int] = ids.WHEEL_DISPLACEMENT
    NAME: ClassVar[str] = "wheel_displacement"
    left_wheel_m: float
    right_wheel_m: float


@dataclass(frozen=True, slots=True)
class BodyDisplacement:
    """0x404: integrated fore/aft displacement (m) and CCW-positive yaw (rad), int32 counters."""

    CAN_ID: ClassVar[int] = ids.BODY_DISPLACEMENT
    NAME: ClassVar[str] = "body_displacement"
    fore_aft_m: float
    yaw_rad: float


@dataclass(frozen=True, slots=True)
class MotorTorque:
    """0x405: motor torques (N*m); slots 2-3 undocumented (captures show 0x0080, 0)."""

    CAN_ID: ClassVar[int] = ids.MOTOR_TORQUE
    NAME: ClassVar[str] = "motor_torque"
    left_torque_nm: float
    right_torque_nm: float
    words: tuple[int, int] = (0x0080, 0)


@dataclass(frozen=True, slots=True)
class Power:
    """0x406: operational mode, gain schedule, UI and powerbase battery voltages (V)."""

    CAN_ID: ClassVar[int] = ids.POWER
    NAME: ClassVar[str] = "power"
    mode: str
    gain_schedule: str
    ui_battery_v: float
    base_battery_v: float


@dataclass(frozen=True, slots=True)
class CommandEcho:
    """0x407: the velocity and turn command as the RMP received it (counts); closes a cycle."""

    CAN_ID: ClassVar[int] = ids.COMMAND_ECHO
    NAME: ClassVar[str] = "command_echo"
    velocity_counts: int
    turn_counts: int
    words: tuple[int, int] = (0, 0)


@dataclass(frozen=True, slots=True)
class CUStatus:
    """0x680 CU status: controller mode word, status words 1 and 2 (bitfields)."""

    CAN_ID: ClassVar[int] = ids.CU_STATUS
    NAME: ClassVar[str] = "cu_status"
    mode_word: int
    status_word_1: int
    status_word_2: int
    word3: int = 0

    @property
    def hardware_mode(self) -> int:
        """Low 2 bits of byte 1: the mode the UI buttons selected (IRI)."""
        return self.mode_word & 0x3

    @property
    def motors_enabled(self) -> bool:
        """Bit 0x0080 of status word 1 (tested as a bit, not LIB's byte equality)."""
        return bool(self.status_word_1 & MOTORS_ENABLED_BIT)

    @property
    def estop_open(self) -> bool:
        return bool(self.status_word_2 & 0x0202)

    @property
    def faults(self) -> list[str]:
        w1 = _flags(self.status_word_1 & STATUS_WORD_1_FAULTS, STATUS_WORD_1_BITS)
        w2 = self.status_word_2 & STATUS_WORD_2_FAULTS
        return w1 + [f"{n}_a" for n in _flags(w2 & 0xFF, STATUS_WORD_2_BITS)] + \
            [f"{n}_b" for n in _flags(w2 >> 8, STATUS_WORD_2_BITS)]

    @property
    def flags(self) -> list[str]:
        w2 = self.status_word_2
        return _flags(self.status_word_1, STATUS_WORD_1_BITS) + \
            [f"{n}_a" for n in _flags(w2 & 0xFF, STATUS_WORD_2_BITS)] + \
            [f"{n}_b" for n in _flags(w2 >> 8, STATUS_WORD_2_BITS)]


@dataclass(frozen=True, slots=True)
class UIHeartbeat:
    """0x688 UI heartbeat (UI -> CU, seen on CAN); layout mostly unconfirmed, kept raw."""

    CAN_ID: ClassVar[int] = ids.UI_HEARTBEAT
    NAME: ClassVar[str] = "ui_heartbeat"
    words: tuple[int, int, int, int]

    @property
    def ui_battery_word(self) -> int:
        return self.words[2]


# --- host -> RMP ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Shutdown:
    """0x412: shuts the RMP down immediately. Drivers send 8 zero bytes; the UI box sends
    it with its battery counts in slot 2 when motor power is off (ACFR-LOG)."""

    CAN_ID: ClassVar[int] = ids.SHUTDOWN
    NAME: ClassVar[str] = "shutdown"
    words: tuple[int, int, int, int] = (0, 0, 0, 0)


@dataclass(frozen=True, slots=True)
class Command:
    """0x413: motion command (counts) with an optional configuration command riding along.

    ``velocity_counts`` in [-1176, 1176] (332 counts per m/s on the RMP 200);
    ``turn_counts`` in [-1024, 1024], positive CCW (7.8 counts per deg/s);
    ``config_id`` one of :data:`CONFIG_COMMANDS` (0 = none) and ``config_param`` in its range.
    """

    CAN_ID: ClassVar[int] = ids.COMMAND
    NAME: ClassVar[str] = "command"
    velocity_counts: int
    turn_counts: int
    config_id: int = 0
    config_param: int = 0

    @property
    def config_name(self) -> str:
        entry = CONFIG_COMMANDS.get(self.config_id)
        return entry[0] if entry else f"unknown_{self.config_id}"


Message = Union[Header, Attitude, WheelSpeeds, WheelDisplacement, BodyDisplacement,
                MotorTorque, Power, CommandEcho, CUStatus, UIHeartbeat, Shutdown, Command]

MESSAGE_TYPES: dict[int, type] = {
    cls.CAN_ID: cls for cls in (Header, Attitude, WheelSpeeds, WheelDisplacement,
                                BodyDisplacement, MotorTorque, Power, CommandEcho, CUStatus,
                                UIHeartbeat, Shutdown, Command)
}
