"""Sensor faults at the robot's side of the wire: rewrite the status frames a robot sends.

The emulator injects transport faults (drops, delays, silence, bus-off, corruption) and the
E-stop itself; the faults of issue 14 — a robot that keeps talking while what it says is
frozen, partial or impossible — are injected here, on the frames as they leave the robot,
so both rigs judge the real host stack against them (the lockstep rig rewrites the
emulator's frames before they reach the link, the pty rig's fake cable rewrites the USB
packets it forwards). Each kind, from ``begin(t_s)`` for ``duration_s``:

========================  ===================================================================
``frozen_encoders``       the servo-frame counter counts on, wheel speeds and all four
                          integrators repeat the last values before the onset (a dead
                          encoder, a stuck firmware task)
``partial_ids``           only 0x402 and 0x407 arrive (0x400, 0x401, 0x403-0x406, 0x680 lost)
``cu_status_lost``        0x680 (motors / E-stop words) no longer arrives
``pitch_1p5``             pitch reads 1.5 rad (the base has fallen)
``battery_0v``            the powerbase battery reads 0 V
``battery_900v``          the powerbase battery reads 900 V
``wheel_speed_98``        both wheel speeds read 98 m/s
``integrator_jump_50m``   wheel and fore/aft integrators jump 50 m (and stay offset)
``undecodable_0x406``     0x406 cannot be decoded: 6 bytes on CAN; over USB, whose packets
                          always carry 8 data bytes, an operational mode (9) the protocol
                          does not define
``motors_off``            status word 1 says the motors are disabled (bit 0x0080 clear)
========================  ===================================================================
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from rmp_can import codec, ids
from rmp_can.messages import MOTORS_ENABLED_BIT
from rmp_can.units import ModelProfile, get_profile

#: kind -> what the robot does (the campaign table's "fault" column)
TAMPER_KINDS: dict[str, str] = {
    "frozen_encoders": "servo counter counting, wheel speeds and integrators frozen",
    "partial_ids": "only 0x402 + 0x407 arrive (0x401, 0x403, 0x404 ... lost)",
    "cu_status_lost": "0x680 (motors / E-stop words) stops arriving",
    "pitch_1p5": "pitch reads 1.5 rad (the base has fallen)",
    "battery_0v": "powerbase battery reads 0 V",
    "battery_900v": "powerbase battery reads 900 V",
    "wheel_speed_98": "wheel speeds read 98 m/s",
    "integrator_jump_50m": "integrators jump 50 m",
    "undecodable_0x406": "0x406 undecodable",
    "motors_off": "motors reported off for 1 s, then on again",
}
_KEEP_PARTIAL = frozenset({ids.WHEEL_SPEEDS, ids.COMMAND_ECHO})
_FROZEN_IDS = (ids.WHEEL_SPEEDS, ids.WHEEL_DISPLACEMENT, ids.BODY_DISPLACEMENT)
_UNDEFINED_MODE = 9


class FrameTamper:
    """Rewrites one robot's outgoing status frames (see the module docstring).

    :param kind: one of :data:`TAMPER_KINDS`.
    :param usb: the frames travel in RMP USB packets (8 data bytes, always).
    Times are on the robot's clock; :attr:`onset_s` is the time of the first frame altered.
    """

    def __init__(self, kind: str, *, usb: bool = False,
                 profile: str | ModelProfile = "rmp200") -> None:
        if kind not in TAMPER_KINDS:
            raise ValueError(f"unknown tamper kind {kind!r}; known: {', '.join(TAMPER_KINDS)}")
        self.kind, self.usb = kind, usb
        self.profile = get_profile(profile)
        self.start_s = math.inf
        self.end_s = math.inf
        self.onset_s: float | None = None
        self.altered = 0
        self._last: dict[int, bytes] = {}
        self._frozen: dict[int, bytes] | None = None

    def begin(self, t_s: float, duration_s: float = math.inf) -> None:
        """Start the fault at ``t_s`` (s, robot's clock) for ``duration_s``."""
        self.start_s, self.end_s = t_s, t_s + duration_s

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s

    def apply(self, can_id: int, data: bytes, t_s: float, *, learn: bool = True) -> bytes | None:
        """The payload to send instead of ``data`` at ``t_s`` (None: the frame is lost).
        ``learn``: this copy may teach the frozen values (the USB relay passes False for
        the channel-B copy)."""
        if not self.active(t_s):
            if learn and can_id in _FROZEN_IDS:
                self._last[can_id] = bytes(data)
            return data
        out = self._rewrite(can_id, data)
        if out != data:
            self.altered += 1
            if self.onset_s is None:
                self.onset_s = t_s
        return out

    def _decode(self, can_id: int, data: bytes) -> Any:
        # the message type follows from can_id; Any spares a cast per field below
        return codec.decode(can_id, data, self.profile)

    def _replace(self, can_id: int, data: bytes, **changes: Any) -> bytes:
        return codec.encode(dataclasses.replace(self._decode(can_id, data), **changes),
                            self.profile)

    def _rewrite(self, can_id: int, data: bytes) -> bytes | None:
        k = self.kind
        if k == "frozen_encoders":
            if self._frozen is None:
                self._frozen = dict(self._last)
            frozen = self._frozen.get(can_id)
            if frozen is None:
                return data
            # 0x402: the servo-frame counter (bytes 6-7) counts on; the speeds repeat
            return frozen[:6] + data[6:] if can_id == ids.WHEEL_SPEEDS else frozen
        if k == "partial_ids":
            return data if can_id in _KEEP_PARTIAL else None
        if k == "cu_status_lost":
            return None if can_id == ids.CU_STATUS else data
        if k == "pitch_1p5" and can_id == ids.ATTITUDE:
            return self._replace(can_id, data, pitch_rad=1.5)
        if k in ("battery_0v", "battery_900v") and can_id == ids.POWER:
            return self._replace(can_id, data, base_battery_v=0.0 if k == "battery_0v" else 900.0)
        if k == "wheel_speed_98" and can_id == ids.WHEEL_SPEEDS:
            return self._replace(can_id, data, left_wheel_mps=98.0, right_wheel_mps=98.0)
        if k == "integrator_jump_50m":
            if can_id == ids.WHEEL_DISPLACEMENT:
                m = self._decode(can_id, data)
                return self._replace(can_id, data, left_wheel_m=m.left_wheel_m + 50.0,
                                     right_wheel_m=m.right_wheel_m + 50.0)
            if can_id == ids.BODY_DISPLACEMENT:
                m = self._decode(can_id, data)
                return self._replace(can_id, data, fore_aft_m=m.fore_aft_m + 50.0)
        if k == "undecodable_0x406" and can_id == ids.POWER:
            if self.usb:
                return bytes((0, _UNDEFINED_MODE)) + data[2:]
            return data[:6]
        if k == "motors_off" and can_id == ids.CU_STATUS:
            m = self._decode(can_id, data)
            return self._replace(can_id, data, status_word_1=m.status_word_1 & ~MOTORS_ENABLED_BIT)
        return data
