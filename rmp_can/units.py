"""Model profiles and the project's conventions (docs/protocol.md §0 and §6).

Conventions, decided once here and read by both the driver and the emulator:

- ROS REP 103 frames: x forward, y left, z up; angles and rates counter-clockwise (CCW)
  positive; SI units (m, m/s, rad, rad/s, V, N*m) everywhere above the codec.
- The gyro yaw rate in 0x402 is clockwise-positive on the wire; the codec negates it.
- The yaw integrator in 0x404 is CCW-positive.
- The turn command (0x413 bytes 2-3) is positive CCW (left), 7.8 counts per deg/s
  (about 446.9 counts per rad/s), saturating at +-1024 counts.
- The velocity command is 332 counts per m/s (the feedback constant), saturating at +-1176.
- 32-bit counters are two's-complement int32 sent low 16-bit word first; odometry deltas are
  modular: ((new - old + 2**31) mod 2**32) - 2**31.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from rmp_can.errors import ConfigurationError

DEG_PER_RAD = 180.0 / math.pi
#: 7.8 counts per degree (and per deg/s) for pitch, roll, yaw rate and the turn command.
ANGLE_COUNTS_PER_DEG = 7.8
ANGLE_COUNTS_PER_RAD = ANGLE_COUNTS_PER_DEG * DEG_PER_RAD  # = 446.9071...
STANDARD_GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True, slots=True)
class ModelProfile:
    """Protocol constants of one RMP model (docs/protocol.md §6.1 / §6.2).

    All ``*_counts_per_*`` fields convert SI to wire counts by multiplication.
    """

    name: str
    displacement_counts_per_m: float
    wheel_speed_counts_per_mps: float
    yaw_counts_per_rev: float
    torque_counts_per_nm: float
    velocity_cmd_counts_per_mps: float
    angle_counts_per_rad: float = ANGLE_COUNTS_PER_RAD
    turn_cmd_counts_per_radps: float = ANGLE_COUNTS_PER_RAD
    max_velocity_counts: int = 1176
    max_turn_counts: int = 1024
    servo_frame_s: float = 0.01
    ui_battery_offset_v: float = 1.4
    ui_battery_v_per_count: float = 0.0125
    base_battery_v_per_count: float = 0.25
    #: lateral-acceleration limit the emulator applies to turns at speed (0.5 g)
    lateral_accel_limit_mps2: float = 0.5 * STANDARD_GRAVITY_MPS2
    #: whether the model balances on two wheels (RMP 100/200) or stands on casters (50/400)
    balancing: bool = True

    @property
    def yaw_counts_per_rad(self) -> float:
        return self.yaw_counts_per_rev / (2.0 * math.pi)

    @property
    def track_m(self) -> float:
        """Effective wheel track implied by the yaw integrator: the integrator counts
        (right - left) wheel displacement, so track = counts_per_rad / counts_per_m
        (0.540 m on the RMP 200, 0.464 m on the RMP 50/100; docs/protocol.md §6.1)."""
        return self.yaw_counts_per_rad / self.displacement_counts_per_m

    @property
    def max_linear_mps(self) -> float:
        """Largest commandable speed at full velocity scale (1176 counts)."""
        return self.max_velocity_counts / self.velocity_cmd_counts_per_mps

    @property
    def max_yaw_rate_radps(self) -> float:
        """Largest commandable turn rate at full turn scale (1024 counts, ~131 deg/s)."""
        return self.max_turn_counts / self.turn_cmd_counts_per_radps


RMP200 = ModelProfile(
    name="rmp200",
    displacement_counts_per_m=33215.0,
    wheel_speed_counts_per_mps=332.0,
    yaw_counts_per_rev=112644.0,
    torque_counts_per_nm=1094.0,
    velocity_cmd_counts_per_mps=332.0,
)
RMP400 = replace(RMP200, name="rmp400", balancing=False)  # two RMP 200 powerbases, skid steer
RMP100 = ModelProfile(
    name="rmp100",
    displacement_counts_per_m=40181.0,
    wheel_speed_counts_per_mps=401.0,
    yaw_counts_per_rev=117031.0,
    torque_counts_per_nm=1463.0,
    velocity_cmd_counts_per_mps=401.0,
)
RMP50 = replace(RMP100, name="rmp50", balancing=False)  # the caster (non-balancing) version

#: Profiles by name; RMP 200 is the default.
PROFILES: dict[str, ModelProfile] = {p.name: p for p in (RMP200, RMP400, RMP100, RMP50)}
DEFAULT_PROFILE = RMP200


def get_profile(name: str | ModelProfile | None = None) -> ModelProfile:
    """Return a model profile by name (``rmp200``, ``rmp400``, ``rmp100``, ``rmp50``);
    case and a ``-``/``_``/space in the name are ignored. ``None`` gives the default."""
    if name is None:
        return DEFAULT_PROFILE
    if isinstance(name, ModelProfile):
        return name
    key = str(name).lower().replace("-", "").replace("_", "").replace(" ", "")
    try:
        return PROFILES[key]
    except KeyError:
        raise ConfigurationError(
            f"unknown RMP model {name!r}; choose one of {', '.join(PROFILES)}") from None


# --- 32-bit counters ---------------------------------------------------------------------

_U32 = 1 << 32
_I31 = 1 << 31


def int32_from_words(low_word: int, high_word: int) -> int:
    """Combine two 16-bit words, low word first on the wire, into a signed int32."""
    value = ((high_word & 0xFFFF) << 16) | (low_word & 0xFFFF)
    return value - _U32 if value & _I31 else value


def words_from_int32(value: int) -> tuple[int, int]:
    """Split a signed int32 into (low_word, high_word), each unsigned 16-bit."""
    if not -_I31 <= value < _I31:
        raise ValueError(f"{value} does not fit in int32")
    u = value & 0xFFFFFFFF
    return u & 0xFFFF, u >> 16


def wrap_int32(value: int) -> int:
    """Wrap any integer onto the int32 range, as the RMP's integrators do."""
    return ((value + _I31) % _U32) - _I31


def counter_delta32(new: int, old: int) -> int:
    """Modular difference of two int32 counter readings: ((new - old + 2^31) mod 2^32) - 2^31.

    Correct across a wrap as long as the true change is below 2^31 counts in magnitude."""
    return ((new - old + _I31) % _U32) - _I31


def counter_delta16(new: int, old: int) -> int:
    """Modular forward difference of the uint16 servo-frame counter (0..65535)."""
    return (new - old) & 0xFFFF
