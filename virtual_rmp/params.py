"""The documented physical parameter set of the emulated RMP (SI units throughout).

Where each number comes from (``[spec]`` = Segway RMP 200 spec sheet / user guide figures,
the batteries and limits as in docs/protocol.md §9 and its sources; ``[profile]`` = read from the
``rmp_can.units`` model profile, i.e. the wire protocol's constants; ``[assumption]`` = a
plausible engineering value chosen here, with the reasoning given):

=============================  ==========  ===============================================
field                          RMP 200     source
=============================  ==========  ===============================================
body_mass_kg                   64.0        [spec] ~64 kg base (about 140 lb)
payload_kg                     0.0         [spec] up to 100 kg rated payload; default empty
wheel_radius_m                 0.24        [spec] ~0.24 m (19 in tyres, 0.2413 m)
wheel_mass_kg (each)           4.0         [assumption] tyre + rim + hub motor rotor share
wheel_inertia_kgm2 (each)      0.15        [assumption] ~ 0.65 m r^2 (rim-heavy wheel)
com_height_m                   0.40        [assumption] CoM above the axle, battery-low base
body_pitch_inertia_kgm2        4.5         [assumption] about the CoM (box ~0.5 x 0.9 m)
yaw_inertia_kgm2               5.5         [assumption] whole robot about the vertical
track_m                        0.540       [profile] yaw counts/rad / displacement counts/m
max_speed_mps                  3.576       [spec] 8 mph, = 1176 counts at full scale
max_accel_mps2                 1.5         [assumption] comfortable 0.15 g at scale 16/16
max_wheel_torque_nm (each)     29.0        [assumption] 0x405 reports int16 at 1094
                                                        counts/Nm, i.e. at most 29.95 N*m
yaw_time_constant_s            0.12        [assumption] yaw-rate loop bandwidth ~1.3 Hz
tractor_time_constant_s        0.15        [assumption] wheel-speed loop in tractor mode
lqr_q / lqr_r                  see below   [assumption] tuned: 0.5 m/s settles in ~1.6 s,
                                                        no overshoot, torque < 21 N*m
battery_full_v                 78.0        [spec] captures read 76-78 V on the powerbase
battery_low_v                  66.0        [spec] ACFR-DEFS minimum powerbase voltage
battery_capacity_wh            800.0       [assumption] two NiMH/Li packs of ~400 Wh
battery_resistance_ohm         0.25        [assumption] pack internal resistance
idle_power_w                   60.0        [assumption] electronics + balance effort
ui_battery_v                   9.3         [spec] captures read 9.3 V on the UI battery
=============================  ==========  ===============================================

The body pitch inertia about the axle (the number the pendulum equations use) is
``body_pitch_inertia_kgm2 + total_mass * com_height_m**2`` (parallel-axis theorem).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

from rmp_can.units import STANDARD_GRAVITY_MPS2, ModelProfile, get_profile


@dataclass(frozen=True, slots=True)
class RMPParams:
    """Physical parameters of one emulated RMP (see the module table for sources)."""

    body_mass_kg: float = 64.0
    payload_kg: float = 0.0
    wheel_radius_m: float = 0.24
    wheel_mass_kg: float = 4.0
    wheel_inertia_kgm2: float = 0.15
    com_height_m: float = 0.40
    body_pitch_inertia_kgm2: float = 4.5
    yaw_inertia_kgm2: float = 5.5
    track_m: float = 0.540
    max_speed_mps: float = 3.576
    max_accel_mps2: float = 1.5
    max_wheel_torque_nm: float = 29.0
    yaw_time_constant_s: float = 0.12
    tractor_time_constant_s: float = 0.15
    #: LQR state weights for [position error m, velocity error m/s, pitch rad, pitch rate rad/s];
    #: a zero position weight means no position hold (the RMP is velocity-commanded), which
    #: avoids the catch-up overshoot a position-error state gives after every ramp
    lqr_q: tuple[float, float, float, float] = (0.0, 1000.0, 200.0, 1.0)
    #: LQR weight on the total wheel torque (N*m)^-2
    lqr_r: float = 0.01
    #: fraction (0..1) of the constant-acceleration feedforward (steady lean and torque) added
    #: while the velocity reference ramps
    lqr_feedforward: float = 0.0
    #: anti-windup bound on the balance controller's position error (m)
    max_position_error_m: float = 0.3
    gravity_mps2: float = STANDARD_GRAVITY_MPS2
    battery_full_v: float = 78.0
    battery_low_v: float = 66.0
    battery_empty_v: float = 60.0
    battery_capacity_wh: float = 800.0
    battery_resistance_ohm: float = 0.25
    idle_power_w: float = 60.0
    motor_efficiency: float = 0.8
    ui_battery_v: float = 9.3

    @property
    def total_mass_kg(self) -> float:
        """Body plus payload (kg), the pendulum mass."""
        return self.body_mass_kg + self.payload_kg

    @property
    def pitch_inertia_axle_kgm2(self) -> float:
        """Body pitch inertia about the wheel axle (parallel-axis theorem)."""
        return self.body_pitch_inertia_kgm2 + self.total_mass_kg * self.com_height_m ** 2


def params_for(profile: ModelProfile | str = "rmp200", **overrides: Any) -> RMPParams:
    """Default parameters for a model (track from its profile), with field overrides.

    The RMP 50/100 share the physical defaults except the track (0.464 m, from the profile);
    their real masses are smaller, which matters little to a controller above the bus.
    """
    p = get_profile(profile)
    base = RMPParams(track_m=p.track_m)
    return replace(base, **overrides) if overrides else base


@dataclass(frozen=True, slots=True)
class Realism:
    """How the true motion differs from what the wheels (and so the encoders) do: the
    dead-reckoning error of a real RMP on a real floor. All zero (the default) = the true
    pose is exactly what the wheels imply, bit for bit as without it.

    The encoders and integrators always report the wheels' rolling; only the ground truth
    (``VirtualRMP.ground_truth``, what a person beside the robot would measure) and the gyro
    yaw rate in 0x402 (a body-fixed sensor) follow the true motion. Random parts are seeded
    from the emulator's seed. Valid ranges in brackets.

    ``slip_fraction`` [0, 0.5]: mean longitudinal slip; each wheel's contact travels
    ``1 - slip_fraction`` of its rolling distance (odometry over-reads distance by that much).
    ``slip_noise`` [0, 0.5]: std of an extra random slip of each wheel, drawn independently
    every 10 ms; unequal slip of the two wheels turns the robot, so heading error grows as
    a random walk with the distance driven.
    ``turn_slip_fraction`` [-0.5, 0.5]: fraction of the wheels' differential rotation that
    the body does not make (tyre scrub, an effective track wider than the nominal 0.54 m);
    negative = the body turns more.
    ``yaw_drift_radps`` [-0.5, 0.5]: the true heading turns at this rate while the base
    drives (either wheel above 0.05 m/s), e.g. a sloping or carpeted floor, unequal tyre
    pressure; a robot at rest does not turn.
    """

    slip_fraction: float = 0.0
    slip_noise: float = 0.0
    turn_slip_fraction: float = 0.0
    yaw_drift_radps: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            lo, hi = _REALISM_RANGES[f.name]
            if isinstance(v, bool) or not isinstance(v, (int, float)) \
                    or not (math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"Realism.{f.name} must be a number in [{lo:g}, {hi:g}], "
                                 f"got {v!r}")

    @property
    def is_ideal(self) -> bool:
        """True when every effect is off (the true pose is what the wheels imply)."""
        return not (self.slip_fraction or self.slip_noise or self.turn_slip_fraction
                    or self.yaw_drift_radps)

    @classmethod
    def indoor(cls) -> Realism:
        """Plausible magnitudes for an RMP 200 on an indoor floor (see docs/emulator.md,
        "Realism"): 1 % longitudinal slip, 5 % turn slip, 2 % slip noise, 0.003 rad/s drift."""
        return cls(slip_fraction=0.01, slip_noise=0.02, turn_slip_fraction=0.05,
                   yaw_drift_radps=0.003)


_REALISM_RANGES = {"slip_fraction": (0.0, 0.5), "slip_noise": (0.0, 0.5),
                   "turn_slip_fraction": (-0.5, 0.5), "yaw_drift_radps": (-0.5, 0.5)}
