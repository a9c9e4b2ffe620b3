"""RMP messages as frozen dataclasses with SI field names, and their wire layout
(docs/protocol.md §4 and §5; source keys such as ACFR-DEFS in comments are those of its
source table).

Status messages carry SI values (m, m/s, rad, rad/s, N*m, V), already in the project's
frames (REP 103, CCW-positive). Bytes whose meaning no source confirms are kept raw
(``*_words``) so that ``encode(decode(frame)) == frame`` for every frame.
The command message carries wire counts, since that is what the RMP acts on; its SI view
needs a model profile (:func:`rmp_can.codec.to_dict`).

:data:`LAYOUTS` is the one table of what each message is on the wire: its ID and name, and
for each dataclass field its 16-bit slot(s), type, scale (a model-profile constant), sign and
DBC signal name. Everything else is derived from it: each class's ``CAN_ID`` and ``NAME``,
:data:`NAMES`, the codec's decoders and packers (:mod:`rmp_can.codec`), the vectorised
decoder (:mod:`rmp_can.columnar`) and the DBC file (:mod:`rmp_can.dbcgen`). Every RMP
payload is four big-endian 16-bit slots; a 32-bit integrator takes two, low word first.

The 0x680 status-word bits are defined once, as :class:`StatusWord1` and
:class:`StatusWord2` (``STATUS_WORD_*_BITS`` are name tables derived from them).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from enum import IntFlag
from typing import ClassVar

from rmp_can import ids

# --- value tables ----------------------------------------------------------------------------

#: 0x406 slot 0 and config command 16 values.
MODES: dict[int, str] = {0: "disabled", 1: "tractor", 2: "balance", 3: "power_down"}
MODE_VALUES: dict[str, int] = {v: k for k, v in MODES.items()}
#: 0x406 slot 1 and config command 13 values.
GAIN_SCHEDULES: dict[int, str] = {0: "light", 1: "tall", 2: "heavy"}
GAIN_VALUES: dict[str, int] = {v: k for k, v in GAIN_SCHEDULES.items()}


class StatusWord1(IntFlag):
    """0x680 status word 1 bits (ACFR-DEFS, Interface Guide 2.4.1)."""

    SAFETY_SHUTDOWN_1 = 0x0001
    SAFETY_SHUTDOWN_2 = 0x0004
    DISABLE_RESPONSE = 0x0008
    SPEED_LIMIT_4MPH = 0x0010
    SPEED_LIMIT_0MPH = 0x0020
    SYSTEM_INTEGRITY_FAULT = 0x0040
    MOTORS_ENABLED = 0x0080
    BALANCE_MODE = 0x0100
    YAW_TRANSIENT = 0x0200
    EMPTY_BATTERY_HAZARD = 0x0400
    WHEEL_SLIP = 0x1000
    MOTOR_FEEDBACK_FAULT = 0x2000
    LOW_BATTERY_HAZARD = 0x4000


class StatusWord2(IntFlag):
    """0x680 status word 2 bits of side A (the low byte); side B is the same bits shifted
    left by 8 (:func:`both_sides`)."""

    PITCH_LIMIT_EXCEEDED = 0x01
    ESTOP_OPEN = 0x02
    POSITION_ERROR_LIMIT = 0x04
    MAX_VELOCITY_EXCEEDED = 0x08
    BATTERY_EMPTY = 0x10
    BATTERY_TEMPERATURE = 0x20
    ROLL_LIMIT_EXCEEDED = 0x40
    LOW_BUS_VOLTAGE = 0x80


def both_sides(side_a_bits: int) -> int:
    """A word-2 mask with the given side-A bits set on both sides (A low byte, B high)."""
    return (int(side_a_bits) & 0xFF) * 0x0101


#: name tables (bit -> name) of the two status words, derived from the flags above
STATUS_WORD_1_BITS: dict[int, str] = {int(b): b.name.lower() for b in StatusWord1}  # type: ignore[union-attr]
STATUS_WORD_2_BITS: dict[int, str] = {int(b): b.name.lower() for b in StatusWord2}  # type: ignore[union-attr]
MOTORS_ENABLED_BIT = int(StatusWord1.MOTORS_ENABLED)
#: word 2: the E-stop switch is open (either side)
ESTOP_OPEN_BITS = both_sides(StatusWord2.ESTOP_OPEN)
#: ACFR-RX classification of status word 1 bits as faults (the rest are warnings).
STATUS_WORD_1_FAULTS = int(StatusWord1.SAFETY_SHUTDOWN_1 | StatusWord1.SAFETY_SHUTDOWN_2
                           | StatusWord1.SYSTEM_INTEGRITY_FAULT
                           | StatusWord1.EMPTY_BATTERY_HAZARD)
#: Word-2 flags that are faults (all but max velocity and low bus voltage), both sides.
STATUS_WORD_2_FAULTS = both_sides(0xFF & ~(StatusWord2.MAX_VELOCITY_EXCEEDED
                                           | StatusWord2.LOW_BUS_VOLTAGE))

#: 0x405 slots 2-3: undocumented; every capture shows these values.
MOTOR_TORQUE_WORDS = (0x0080, 0)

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
# CAN_ID and NAME are set from LAYOUTS below (the one home of both).


@dataclass(frozen=True, slots=True)
class Header:
    """0x400, status message 1: firmware build id; the other slots are undocumented."""

    CAN_ID: ClassVar[int]
    NAME: ClassVar[str]
    build_id: int
    words: tuple[int, int, int] = (0, 0, 0)


@dataclass(frozen=True, slots=True)
class Attitude:
    """0x401: body pitch and roll (rad) and their rates (rad/s)."""

    CAN_ID: ClassVar[int]
    NAME: ClassVar[str]
    pitch_rad: float
    pitch_rate_radps: float
    roll_rad: float
    roll_rate_radps: float


@dataclass(frozen=True, slots=True)
class WheelSpeeds:
    """0x402: wheel speeds (m/s), CCW-positive yaw rate (rad/s; the wire is CW-positive)
    and the uint16 servo-frame counter (+1 per 10 ms)."""

    CAN_ID: ClassVar[int]
    NAME: ClassVar[str]
    left_wheel_mps: float
    right_wheel_mps: float
    yaw_rate_radps: float
    servo_frames: int


@dataclass(frozen=True, slots=True)
class WheelDisplacement:
    """0x403: integrated wheel displacements (m) from int32 counters."""

    CAN_ID: ClassVar[int]
    NAME: ClassVar[str]
    left_wheel_m: float
    right_wheel_m: float


@dataclass(frozen=True, slots=True)
class BodyDisplacement:
    """0x404: integrated fore/aft displacement (m) and CCW-positive yaw (rad), int32 counters."""

    CAN_ID: ClassVar[int]
    NAME: ClassVar[str]
    fore_aft_m: float
    yaw_rad: float


@dataclass(frozen=True, slots=True)
class MotorTorque:
    """0x405: motor torques (N*m); slots 2-3 undocumented (captures show 0x0080, 0)."""

    CAN_ID: ClassVar[int]
    NAME: ClassVar[str]
    left_torque_nm: float
    right_torque_nm: float
    words: tuple[int, int] = MOTOR_TORQUE_WORDS


@dataclass(frozen=True, slots=True)
class Power:
    """0x406: operational mode, gain schedule, UI and powerbase battery voltages (V)."""

    CAN_ID: ClassVar[int]
    NAME: ClassVar[str]
    mode: str
    gain_schedule: str
    ui_battery_v: float
    base_battery_v: float


@dataclass(frozen=True, slots=True)
class CommandEcho:
    """0x407: the velocity and turn command as the RMP received it (counts); closes a cycle."""

    CAN_ID: ClassVar[int]
    NAME: ClassVar[str]
    velocity_counts: int
    turn_counts: int
    words: tuple[int, int] = (0, 0)


@dataclass(frozen=True, slots=True)
class CUStatus:
    """0x680 CU status: controller mode word, status words 1 and 2 (bitfields)."""

    CAN_ID: ClassVar[int]
    NAME: ClassVar[str]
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
        """The E-stop switch is open (word 2, either side)."""
        return bool(self.status_word_2 & ESTOP_OPEN_BITS)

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

    CAN_ID: ClassVar[int]
    NAME: ClassVar[str]
    words: tuple[int, int, int, int]

    @property
    def ui_battery_word(self) -> int:
        return self.words[2]


# --- host -> RMP ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Shutdown:
    """0x412: shuts the RMP down immediately. Drivers send 8 zero bytes; the UI box sends
    it with its battery counts in slot 2 when motor power is off (ACFR-LOG)."""

    CAN_ID: ClassVar[int]
    NAME: ClassVar[str]
    words: tuple[int, int, int, int] = (0, 0, 0, 0)


@dataclass(frozen=True, slots=True)
class Command:
    """0x413: motion command (counts) with an optional configuration command riding along.

    ``velocity_counts`` in [-1176, 1176] (332 counts per m/s on the RMP 200);
    ``turn_counts`` in [-1024, 1024], positive CCW (7.8 counts per deg/s);
    ``config_id`` one of :data:`CONFIG_COMMANDS` (0 = none) and ``config_param`` in its range.
    """

    CAN_ID: ClassVar[int]
    NAME: ClassVar[str]
    velocity_counts: int
    turn_counts: int
    config_id: int = 0
    config_param: int = 0

    @property
    def config_name(self) -> str:
        entry = CONFIG_COMMANDS.get(self.config_id)
        return entry[0] if entry else f"unknown_{self.config_id}"


Message = (Header | Attitude | WheelSpeeds | WheelDisplacement | BodyDisplacement
           | MotorTorque | Power | CommandEcho | CUStatus | UIHeartbeat | Shutdown | Command)


# --- the wire layout table -------------------------------------------------------------------

#: Field kinds: the wire type of a field and how many 16-bit slots it takes.
KIND_SLOTS: dict[str, int] = {"s16": 1, "u16": 1, "enum": 1, "i32": 2}
#: ``struct`` codes of each kind (an int32 is its unsigned low word, then its signed high).
KIND_CODES: dict[str, str] = {"s16": "h", "u16": "H", "enum": "H", "i32": "Hh", "words": "H"}


@dataclass(frozen=True, slots=True)
class Field:
    """How one dataclass field sits on the wire.

    ``kind``: ``s16``/``u16`` (one slot), ``i32`` (two slots, low word first), ``enum``
    (a u16 named through ``values``; ``what`` names it in errors) or ``words`` (``n`` raw
    u16 slots as a tuple). The SI value of a scaled field is ``sign * counts / scale`` for a
    ``scale`` (a profile attribute: counts per unit) or ``offset + per_count * counts`` for a
    ``per_count`` (profile attribute: units per count, ``offset`` another). Unscaled fields
    are integers. ``dbc``: the DBC signal name(s), one per slot (an i32 gets ``Lo``/``Hi``).
    ``dbc_scale``/``dbc_unit``/``dbc_limit``: how the DBC shows a counts field in SI (the
    command), with ``dbc_limit`` a profile attribute bounding the counts; ``dbc_max`` an
    upper bound and ``dbc_values`` value names for the DBC only (the field stays an int).
    """

    name: str
    kind: str
    dbc: tuple[str, ...]
    scale: str | None = None
    per_count: str | None = None
    offset: str | None = None
    sign: int = 1
    unit: str = ""
    values: dict[int, str] | None = None
    what: str = ""
    n: int = 1
    dbc_scale: str | None = None
    dbc_unit: str = ""
    dbc_limit: str | None = None
    dbc_max: int | None = None
    dbc_values: dict[int, str] | None = None
    comment: str = ""

    @property
    def slots(self) -> int:
        return self.n if self.kind == "words" else KIND_SLOTS[self.kind]

    @property
    def codes(self) -> str:
        return KIND_CODES[self.kind] * (self.n if self.kind == "words" else 1)


@dataclass(frozen=True, slots=True)
class Layout:
    """One message: ID, name, dataclass, sender, fields in dataclass (= wire) order."""

    can_id: int
    name: str
    cls: type
    sender: str          # "RMP" (status) or "HOST" (commands)
    dbc_name: str
    fields: tuple[Field, ...]
    comment: str = ""

    @property
    def struct_format(self) -> str:
        return ">" + "".join(f.codes for f in self.fields)


def _s16(name: str, dbc: str, scale: str | None = None, unit: str = "", **kw: object) -> Field:
    return Field(name, "s16", (dbc,), scale=scale, unit=unit, **kw)  # type: ignore[arg-type]


def _u16(name: str, dbc: str, **kw: object) -> Field:
    return Field(name, "u16", (dbc,), **kw)  # type: ignore[arg-type]


def _words(name: str, *dbc: str) -> Field:
    return Field(name, "words", tuple(dbc), n=len(dbc))


_ANGLE = "angle_counts_per_rad"
_DISP = "displacement_counts_per_m"

LAYOUTS: tuple[Layout, ...] = (
    Layout(ids.HEADER, "header", Header, "RMP", "Header", (
        _u16("build_id", "BuildId"), _words("words", "Word1", "Word2", "Word3")),
        comment="Status message 1: frame start; slots 1-3 undocumented."),
    Layout(ids.ATTITUDE, "attitude", Attitude, "RMP", "Attitude", (
        _s16("pitch_rad", "PitchAngle", _ANGLE, "rad"),
        _s16("pitch_rate_radps", "PitchRate", _ANGLE, "rad/s"),
        _s16("roll_rad", "RollAngle", _ANGLE, "rad"),
        _s16("roll_rate_radps", "RollRate", _ANGLE, "rad/s"))),
    Layout(ids.WHEEL_SPEEDS, "wheel_speeds", WheelSpeeds, "RMP", "WheelSpeeds", (
        _s16("left_wheel_mps", "LeftWheelVelocity", "wheel_speed_counts_per_mps", "m/s"),
        _s16("right_wheel_mps", "RightWheelVelocity", "wheel_speed_counts_per_mps", "m/s"),
        _s16("yaw_rate_radps", "YawRate", _ANGLE, "rad/s", sign=-1,
             comment="Wire value is clockwise-positive; the negative factor gives "
                     "CCW-positive rad/s."),
        _u16("servo_frames", "ServoFrames", unit="frames",
             comment="100 Hz frame counter, 0.01 s per count, wraps at 65536."))),
    Layout(ids.WHEEL_DISPLACEMENT, "wheel_displacement", WheelDisplacement, "RMP",
           "WheelDisplacement", (
               Field("left_wheel_m", "i32", ("LeftWheel",), scale=_DISP, unit="m"),
               Field("right_wheel_m", "i32", ("RightWheel",), scale=_DISP, unit="m")),
           comment="Integrated wheel displacement, int32 sent low 16-bit word first. The value "
                   "in metres is Lo + Hi (DBC cannot express word-swapped integers)."),
    Layout(ids.BODY_DISPLACEMENT, "body_displacement", BodyDisplacement, "RMP",
           "BodyDisplacement", (
               Field("fore_aft_m", "i32", ("ForeAft",), scale=_DISP, unit="m"),
               Field("yaw_rad", "i32", ("Yaw",), scale="yaw_counts_per_rad", unit="rad")),
           comment="Integrated fore/aft displacement and CCW-positive yaw, int32 low word "
                   "first: value = Lo + Hi."),
    Layout(ids.MOTOR_TORQUE, "motor_torque", MotorTorque, "RMP", "MotorTorque", (
        _s16("left_torque_nm", "LeftMotorTorque", "torque_counts_per_nm", "N.m"),
        _s16("right_torque_nm", "RightMotorTorque", "torque_counts_per_nm", "N.m"),
        _words("words", "Word2", "Word3"))),
    Layout(ids.POWER, "power", Power, "RMP", "Power", (
        Field("mode", "enum", ("OperationalMode",), values=MODES, what="operational mode"),
        Field("gain_schedule", "enum", ("GainSchedule",), values=GAIN_SCHEDULES,
              what="gain schedule"),
        _u16("ui_battery_v", "UIBatteryVoltage", per_count="ui_battery_v_per_count",
             offset="ui_battery_offset_v", unit="V"),
        _u16("base_battery_v", "BaseBatteryVoltage", per_count="base_battery_v_per_count",
             unit="V"))),
    Layout(ids.COMMAND_ECHO, "command_echo", CommandEcho, "RMP", "CommandEcho", (
        _s16("velocity_counts", "VelocityCommandEcho", dbc_unit="counts"),
        _s16("turn_counts", "TurnCommandEcho", dbc_unit="counts"),
        _words("words", "Word2", "Word3")),
        comment="Velocity and turn command as received; closes a status cycle."),
    Layout(ids.SHUTDOWN, "shutdown", Shutdown, "HOST", "Shutdown", (
        _words("words", "Word0", "Word1", "Word2", "Word3"),)),
    Layout(ids.COMMAND, "command", Command, "HOST", "Command", (
        _s16("velocity_counts", "VelocityCommand", dbc_scale="velocity_cmd_counts_per_mps",
             dbc_unit="m/s", dbc_limit="max_velocity_counts"),
        _s16("turn_counts", "TurnCommand", dbc_scale="turn_cmd_counts_per_radps",
             dbc_unit="rad/s", dbc_limit="max_turn_counts"),
        _u16("config_id", "ConfigCommand",
             dbc_values={k: v[0] for k, v in CONFIG_COMMANDS.items()},
             dbc_max=max(CONFIG_COMMANDS)),
        _u16("config_param", "ConfigParameter")),
        comment="Motion command: 332 counts per m/s saturating at +-1176 counts; turn "
                "CCW-positive, 7.8 counts per deg/s saturating at +-1024 counts; configuration "
                "command rides along."),
    Layout(ids.CU_STATUS, "cu_status", CUStatus, "RMP", "CUStatus", (
        _u16("mode_word", "ModeWord"),
        _u16("status_word_1", "StatusWord1",
             comment=f"Bitfield; 0x{MOTORS_ENABLED_BIT:04X} = motors enabled."),
        _u16("status_word_2", "StatusWord2",
             comment=f"Bitfield, side A low byte, side B high; 0x{ESTOP_OPEN_BITS:04X} = "
                     "E-stop open."),
        _u16("word3", "Word3"))),
    Layout(ids.UI_HEARTBEAT, "ui_heartbeat", UIHeartbeat, "RMP", "UIHeartbeat", (
        _words("words", "Word0", "Word1", "UIBatteryWord", "Word3"),)),
)

#: The layout of each message by CAN id, and by dataclass.
LAYOUT_BY_ID: dict[int, Layout] = {lay.can_id: lay for lay in LAYOUTS}
LAYOUT_BY_CLASS: dict[type, Layout] = {lay.cls: lay for lay in LAYOUTS}
#: Message names as used in JSON output (one per CAN id), from the table.
NAMES: dict[int, str] = {lay.can_id: lay.name for lay in LAYOUTS}


def _bind_layouts() -> None:
    """Give each dataclass its CAN_ID and NAME from the table, and check the table covers
    exactly the dataclass's fields, in order, in four 16-bit slots."""
    for lay in LAYOUTS:
        names = tuple(f.name for f in fields(lay.cls))
        if names != tuple(f.name for f in lay.fields):
            raise AssertionError(f"{lay.name}: layout fields {lay.fields} != {names}")
        if sum(f.slots for f in lay.fields) != 4:
            raise AssertionError(f"{lay.name}: the layout does not fill 4 slots")
        lay.cls.CAN_ID = lay.can_id  # type: ignore[attr-defined]
        lay.cls.NAME = lay.name  # type: ignore[attr-defined]


_bind_layouts()
