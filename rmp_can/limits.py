"""One set of motion limits per session, shared by the driver (which clamps what goes on the
wire), the safety layer (which clamps and rate-limits every source), the advice-operators
and the synthetic teacher, so what is recorded as commanded is what the robot was sent.

Built from the model profile (the protocol's full-scale command, docs/protocol.md
§6.2) and the user's settings (``--max-linear``, ``--max-yaw-rate``, a config file);
a setting beyond what the model can be commanded is refused, not silently clamped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

from rmp_can.errors import ConfigurationError
from rmp_can.units import ModelProfile, get_profile


@dataclass(frozen=True, slots=True)
class MotionLimits:
    """Limits below which everything commands. Units: m/s, rad/s, m/s^2, rad/s^2; each a
    finite number > 0.

    The defaults are deliberately tame for teaching indoors from a laptop: 1.0 m/s and
    1.0 rad/s (the RMP 200's protocol full scale is 3.54 m/s and 2.29 rad/s; the paper's
    demonstrations stayed well under 1 m/s), 1.5 m/s^2 and 4.0 rad/s^2.
    """

    max_linear_mps: float = 1.0
    max_yaw_rate_radps: float = 1.0
    max_linear_accel_mps2: float = 1.5
    max_yaw_accel_radps2: float = 4.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v)
                                           and v > 0):
                raise ConfigurationError(
                    f"motion limit {f.name} must be a finite number > 0, got {v!r}")

    @classmethod
    def protocol(cls, profile: str | ModelProfile | None = None) -> MotionLimits:
        """The full commandable range of a model (no host-side speed limit)."""
        p = get_profile(profile)
        return cls(max_linear_mps=p.max_linear_mps, max_yaw_rate_radps=p.max_yaw_rate_radps)

    @classmethod
    def for_profile(cls, profile: str | ModelProfile | None = None,
                    **settings: float | None) -> MotionLimits:
        """The defaults with the user's ``settings`` (None values ignored), checked against
        what ``profile`` can be commanded: a speed beyond its full scale is refused."""
        p = get_profile(profile)
        given = {k: float(v) for k, v in settings.items() if v is not None}
        unknown = set(given) - {f.name for f in fields(cls)}
        if unknown:
            raise ConfigurationError(f"unknown motion limit(s): {', '.join(sorted(unknown))}")
        limits = replace(cls(), **given)
        for name, most in (("max_linear_mps", p.max_linear_mps),
                           ("max_yaw_rate_radps", p.max_yaw_rate_radps)):
            if getattr(limits, name) > most + 1e-9:
                raise ConfigurationError(
                    f"{name} {getattr(limits, name):g} is beyond what the {p.name.upper()} can "
                    f"be commanded ({most:.2f} at full scale)")
        return limits

    def clamp(self, linear_mps: float, yaw_rate_radps: float) -> tuple[float, float]:
        """``(v, w)`` with ``|v| <= max_linear_mps`` and ``|w| <= max_yaw_rate_radps`` (finite
        inputs): the one clamp of a velocity command, the safety layer's and the driver's (the
        advice-operators clip whole segments to the same two numbers)."""
        mv, mw = self.max_linear_mps, self.max_yaw_rate_radps
        v = mv if linear_mps > mv else -mv if linear_mps < -mv else linear_mps
        w = mw if yaw_rate_radps > mw else -mw if yaw_rate_radps < -mw else yaw_rate_radps
        return v, w

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


__all__ = ["MotionLimits"]
