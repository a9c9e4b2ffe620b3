"""Vectorised decoding of many frames at once (numpy): the codec for logs and analysis.

:func:`decode_columns` turns N frames into, per message name, numpy columns of the same SI
fields the scalar :mod:`rmp_can.codec` gives, plus ``index`` (each row's position in the
input). It agrees with the scalar codec exactly (tests prove it over random payloads) and
is what makes decoding an hour of status traffic (2.9 million frames) take about a second.
Frames with unknown IDs are listed under ``"unknown"``; 0x406 rows with an undefined mode
or gain value under ``"invalid"`` (the scalar codec raises for those).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from rmp_can import ids
from rmp_can.units import DEFAULT_PROFILE, ModelProfile

Columns = dict[str, dict[str, np.ndarray]]


def _int32(words: np.ndarray, lo: int) -> np.ndarray:
    low = words[:, lo].astype(np.int64)
    high = words[:, lo + 1].astype(np.int16).astype(np.int64)
    return high * 65536 + low


def decode_columns(can_ids: Sequence[int] | np.ndarray, payloads: bytes | np.ndarray,
                   profile: ModelProfile = DEFAULT_PROFILE) -> Columns:
    """Decode N frames: ``can_ids`` (N,), ``payloads`` (N, 8) uint8 or N*8 bytes."""
    cid = np.asarray(can_ids, dtype=np.int64)
    raw = np.frombuffer(payloads, dtype=np.uint8) if isinstance(payloads, (bytes, bytearray)) \
        else np.asarray(payloads, dtype=np.uint8)
    raw = np.ascontiguousarray(raw.reshape(-1, 8))
    if raw.shape[0] != cid.shape[0]:
        raise ValueError(f"{cid.shape[0]} ids but {raw.shape[0]} payloads")
    uw = raw.view(">u2").astype(np.int64)          # (N, 4) unsigned words
    sw = raw.view(">i2").astype(np.int64)          # (N, 4) signed words
    p = profile
    out: Columns = {}
    order = np.argsort(cid, kind="stable")
    sorted_ids = cid[order]
    uniq, starts = np.unique(sorted_ids, return_index=True)
    bounds = list(starts) + [len(sorted_ids)]
    known = set(ids.NAMES)
    unknown_rows = []
    for j, can_id in enumerate(uniq):
        rows = order[bounds[j]:bounds[j + 1]]
        if int(can_id) not in known:
            unknown_rows.append(rows)
            continue
        u, s = uw[rows], sw[rows]
        k = p.angle_counts_per_rad
        name = ids.NAMES[int(can_id)]
        if can_id == ids.ATTITUDE:
            cols = {"pitch_rad": s[:, 0] / k, "pitch_rate_radps": s[:, 1] / k,
                    "roll_rad": s[:, 2] / k, "roll_rate_radps": s[:, 3] / k}
        elif can_id == ids.WHEEL_SPEEDS:
            ws = p.wheel_speed_counts_per_mps
            cols = {"left_wheel_mps": s[:, 0] / ws, "right_wheel_mps": s[:, 1] / ws,
                    "yaw_rate_radps": -s[:, 2] / k, "servo_frames": u[:, 3]}
        elif can_id == ids.WHEEL_DISPLACEMENT:
            d = p.displacement_counts_per_m
            cols = {"left_wheel_m": _int32(u, 0) / d, "right_wheel_m": _int32(u, 2) / d}
        elif can_id == ids.BODY_DISPLACEMENT:
            cols = {"fore_aft_m": _int32(u, 0) / p.displacement_counts_per_m,
                    "yaw_rad": _int32(u, 2) / p.yaw_counts_per_rad}
        elif can_id == ids.MOTOR_TORQUE:
            t = p.torque_counts_per_nm
            cols = {"left_torque_nm": s[:, 0] / t, "right_torque_nm": s[:, 1] / t}
        elif can_id == ids.POWER:
            bad = (u[:, 0] > 3) | (u[:, 1] > 2)
            if bad.any():
                out.setdefault("invalid", {"index": np.empty(0, np.int64)})
                out["invalid"]["index"] = np.concatenate([out["invalid"]["index"], rows[bad]])
                rows, u = rows[~bad], u[~bad]
            cols = {"mode": u[:, 0], "gain_schedule": u[:, 1],
                    "ui_battery_v": p.ui_battery_offset_v + p.ui_battery_v_per_count * u[:, 2],
                    "base_battery_v": u[:, 3] * p.base_battery_v_per_count}
        elif can_id in (ids.COMMAND_ECHO, ids.COMMAND):
            cols = {"velocity_counts": s[:, 0], "turn_counts": s[:, 1],
                    "linear_mps": s[:, 0] / p.velocity_cmd_counts_per_mps,
                    "yaw_rate_radps": s[:, 1] / p.turn_cmd_counts_per_radps}
            if can_id == ids.COMMAND:
                cols.update(config_id=u[:, 2], config_param=u[:, 3])
        elif can_id == ids.CU_STATUS:
            cols = {"mode_word": u[:, 0], "status_word_1": u[:, 1], "status_word_2": u[:, 2],
                    "motors_enabled": (u[:, 1] & 0x0080) != 0}
        else:  # header, ui heartbeat, shutdown: raw words
            cols = {"words": u}
        cols["index"] = rows
        out[name] = cols
    if unknown_rows:
        rows = np.sort(np.concatenate(unknown_rows))
        out["unknown"] = {"index": rows, "id": cid[rows]}
    return out
