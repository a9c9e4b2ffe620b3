"""Dead reckoning from the RMP's fore/aft and yaw integrators (0x404), and the integrator
reset fallback (docs/protocol.md §10, pitfall 7). Pure: no bus, no clock.

Rules:

- Inputs are the raw int32 counter readings; deltas are modular
  (:func:`rmp_can.units.counter_delta32`), so a counter wrapping from +2^31-1 to -2^31 is a
  step of one count, not a jump of 64 km.
- **First-frame rule**: the first reading after construction or :meth:`Odometry.reset` only
  sets the reference; the pose stays (0, 0, 0). Integration starts with the second reading.
  (The integrators' absolute values are meaningless at start-up: they hold whatever the
  base accumulated since power-on, or garbage if the base was powered after the host.)
- Midpoint heading: ``x += d*cos(theta + dtheta/2)``, ``y += d*sin(theta + dtheta/2)``,
  ``theta += dtheta``, with theta wrapped to (-pi, pi]. Exact for constant-curvature motion
  between readings up to the chord/arc factor, and second-order accurate.
- The yaw integrator is CCW-positive (project convention), REP 103 frame: x forward, y left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rmp_can.angles import wrap  # the exact wrap onto (-pi, pi]
from rmp_can.messages import RESET_FORE_AFT, RESET_LEFT_WHEEL, RESET_RIGHT_WHEEL, RESET_YAW
from rmp_can.units import DEFAULT_PROFILE, ModelProfile, counter_delta32


@dataclass(frozen=True, slots=True)
class Pose:
    """Planar pose in the odometry frame (m, m, rad in (-pi, pi])."""

    x_m: float
    y_m: float
    theta_rad: float


class Odometry:
    """Integrates (fore/aft counts, yaw counts) readings into a planar pose.

    Attributes ``x_m``, ``y_m``, ``theta_rad`` are plain floats (read them directly; the
    driver does, once per cycle). ``updates`` counts readings integrated (not the reference).
    """

    __slots__ = ("_m_per_count", "_rad_per_count", "_ref_fa", "_ref_yaw", "x_m", "y_m",
                 "theta_rad", "updates")

    def __init__(self, profile: ModelProfile = DEFAULT_PROFILE) -> None:
        self._m_per_count = 1.0 / profile.displacement_counts_per_m
        self._rad_per_count = 1.0 / profile.yaw_counts_per_rad
        self.reset()

    def reset(self) -> None:
        """Pose to (0, 0, 0); the next reading becomes the reference (first-frame rule)."""
        self._ref_fa: int | None = None
        self._ref_yaw = 0
        self.x_m = 0.0
        self.y_m = 0.0
        self.theta_rad = 0.0
        self.updates = 0

    @property
    def has_reference(self) -> bool:
        return self._ref_fa is not None

    def rereference(self, fore_aft_counts: int, yaw_counts: int) -> None:
        """Take this reading as the reference without moving the pose (used while an
        integrator reset is in flight, when the counters may jump to zero at any frame)."""
        self._ref_fa = fore_aft_counts
        self._ref_yaw = yaw_counts

    def update(self, fore_aft_counts: int, yaw_counts: int) -> None:
        """Fold one int32 reading of the fore/aft and yaw integrators into the pose."""
        ref = self._ref_fa
        self._ref_fa = fore_aft_counts
        if ref is None:
            self._ref_yaw = yaw_counts
            return
        d = counter_delta32(fore_aft_counts, ref) * self._m_per_count
        dth = counter_delta32(yaw_counts, self._ref_yaw) * self._rad_per_count
        self._ref_yaw = yaw_counts
        th = self.theta_rad
        if d:
            mid = th + 0.5 * dth
            self.x_m += d * math.cos(mid)
            self.y_m += d * math.sin(mid)
        if dth:
            th += dth
            self.theta_rad = th if -math.pi < th <= math.pi else wrap(th)
        self.updates += 1

    @property
    def pose(self) -> Pose:
        return Pose(self.x_m, self.y_m, self.theta_rad)


#: Reset-integrator mask bits -> index into the (right, left, yaw, fore/aft) reading.
_RESET_BITS: tuple[tuple[int, int], ...] = (
    (RESET_RIGHT_WHEEL, 0), (RESET_LEFT_WHEEL, 1), (RESET_YAW, 2), (RESET_FORE_AFT, 3))


class IntegratorOffsets:
    """Software offsets of the four integrators (right wheel, left wheel, yaw, fore/aft),
    in counts; reported values are ``counter_delta32(raw, offset)``.

    The software-reset fallback (docs/protocol.md pitfall 7, after the ROS node): after
    sending the hardware reset, wait ``settle_s`` (~0.25 s); if every integrator in the mask
    reads below ``tolerance`` in SI units (m or rad) the hardware reset worked and the offsets
    for the mask are cleared; otherwise the current raw values are adopted as the offsets.
    """

    __slots__ = ("counts",)

    def __init__(self) -> None:
        self.counts: list[int] = [0, 0, 0, 0]

    def apply(self, index: int, raw_counts: int) -> int:
        return counter_delta32(raw_counts, self.counts[index])

    def resolve(self, mask: int, raw_counts: tuple[int, int, int, int],
                si_per_count: tuple[float, float, float, float],
                tolerance: float | tuple[float, ...] = 1e-3) -> bool:
        """Decide after a reset: returns True when the hardware reset took effect (offsets
        cleared), False when the current raw values were adopted as offsets. ``tolerance``
        (m or rad): one for all four integrators, or one each (right, left, yaw, fore/aft)."""
        tol = (tolerance,) * 4 if isinstance(tolerance, (int, float)) else tuple(tolerance)
        bits = [(bit, i) for bit, i in _RESET_BITS if mask & bit]
        hardware_ok = all(abs(raw_counts[i] * si_per_count[i]) < tol[i] for _, i in bits)
        for _, i in bits:
            self.counts[i] = 0 if hardware_ok else raw_counts[i]
        return hardware_ok


__all__ = ["IntegratorOffsets", "Odometry", "Pose"]
