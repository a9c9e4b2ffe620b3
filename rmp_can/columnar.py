"""Vectorised decoding of many frames at once (numpy): the codec for logs and analysis.

:func:`decode_columns` turns N frames into, per message name, numpy columns of the same SI
fields the scalar :mod:`rmp_can.codec` gives (a ``words`` field is an (M, n) column; an
enum field such as ``mode`` holds its wire value), a few derived columns the scalar
:func:`rmp_can.codec.to_dict` also gives (``linear_mps``/``yaw_rate_radps`` of commands,
``motors_enabled``), and ``index`` (each row's position in the input). The columns are
derived from the layout table (:data:`rmp_can.messages.LAYOUTS`) and agree with the scalar
codec exactly (tests prove it over random payloads); decoding an hour of status traffic
(3.6 million frames) takes about a second. Frames with unknown IDs are listed under
``"unknown"``; rows with a value no enum defines (0x406 mode or gain) under ``"invalid"``
(the scalar codec raises for those).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from rmp_can import ids
from rmp_can.messages import LAYOUT_BY_ID, MOTORS_ENABLED_BIT, Layout
from rmp_can.units import DEFAULT_PROFILE, ModelProfile

Columns = dict[str, dict[str, np.ndarray]]


def _int32(words: np.ndarray, lo: int) -> np.ndarray:
    low = words[:, lo].astype(np.int64)
    high = words[:, lo + 1].astype(np.int16).astype(np.int64)
    return high * 65536 + low


def _command_si(cols: dict[str, np.ndarray], p: ModelProfile) -> dict[str, np.ndarray]:
    return {"linear_mps": cols["velocity_counts"] / p.velocity_cmd_counts_per_mps,
            "yaw_rate_radps": cols["turn_counts"] / p.turn_cmd_counts_per_radps}


#: Columns computed from the decoded fields, as ``codec.to_dict`` adds them.
_DERIVED: dict[int, Callable[[dict[str, np.ndarray], ModelProfile], dict[str, np.ndarray]]] = {
    ids.COMMAND_ECHO: _command_si,
    ids.COMMAND: _command_si,
    ids.CU_STATUS: lambda c, p: {"motors_enabled": (c["status_word_1"] & MOTORS_ENABLED_BIT) != 0},
}


def _columns(lay: Layout, u: np.ndarray, s: np.ndarray, p: ModelProfile
             ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The field columns of one message's rows, and a mask of rows no enum value defines."""
    cols: dict[str, np.ndarray] = {}
    bad = np.zeros(u.shape[0], dtype=bool)
    slot = 0
    for f in lay.fields:
        i = slot
        slot += f.slots
        if f.kind == "words":
            cols[f.name] = u[:, i:i + f.n]
        elif f.kind == "enum":
            assert f.values is not None
            bad |= ~np.isin(u[:, i], list(f.values))
            cols[f.name] = u[:, i]
        elif f.kind == "i32":
            cols[f.name] = _int32(u, i) / getattr(p, f.scale)   # type: ignore[arg-type]
        else:
            raw = s[:, i] if f.kind == "s16" else u[:, i]
            if f.scale is not None:
                cols[f.name] = (-raw if f.sign < 0 else raw) / getattr(p, f.scale)
            elif f.per_count is not None:
                per = getattr(p, f.per_count)
                cols[f.name] = getattr(p, f.offset) + per * raw if f.offset else raw * per
            else:
                cols[f.name] = raw
    return cols, bad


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
    out: Columns = {}
    order = np.argsort(cid, kind="stable")
    sorted_ids = cid[order]
    uniq, starts = np.unique(sorted_ids, return_index=True)
    bounds = list(starts) + [len(sorted_ids)]
    unknown_rows = []
    invalid_rows = []
    for j, can_id in enumerate(uniq):
        rows = order[bounds[j]:bounds[j + 1]]
        lay = LAYOUT_BY_ID.get(int(can_id))
        if lay is None:
            unknown_rows.append(rows)
            continue
        u, s = uw[rows], sw[rows]
        cols, bad = _columns(lay, u, s, profile)
        if bad.any():
            invalid_rows.append(rows[bad])
            rows = rows[~bad]
            cols = {k: v[~bad] for k, v in cols.items()}
        derive = _DERIVED.get(lay.can_id)
        if derive is not None:
            cols.update(derive(cols, profile))
        cols["index"] = rows
        out[lay.name] = cols
    if invalid_rows:
        out["invalid"] = {"index": np.sort(np.concatenate(invalid_rows))}
    if unknown_rows:
        rows = np.sort(np.concatenate(unknown_rows))
        out["unknown"] = {"index": rows, "id": cid[rows]}
    return out
