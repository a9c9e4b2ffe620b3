"""What the run's own record says: the episode's status and reason, the dataset's stored
status, the points' ``extra`` (safety reason, stale flag) and the latched stop."""

from __future__ import annotations

from typing import Any

from tests.faultlab.records import Result


def record_run(res: Result, ds: Any, ep: Any) -> None:
    """Append one episode (``aopi_hw.control.episode.EpisodeResult``) and its stored record."""
    res.run_status.append(ep.status)
    res.run_reason.append(ep.result.reason)
    if ep.run_id is None:
        return
    info = ds.run(ep.run_id)
    res.stored_status.append(info.status)
    end = getattr(info, "end_reason", None)         # schema 2: how the run ended
    res.stored_end.append(end if not getattr(info, "end_detail", None)
                          else f"{end}:{info.end_detail}")
    pts = ds.points(ep.run_id)
    extras = [e or {} for e in pts.extra]
    res.stale_points += sum(1 for e in extras if e.get("stale"))
    for e in extras:
        r = e.get("safety")
        if r:
            res.safety_reasons[r] = res.safety_reasons.get(r, 0) + 1
    res.stale_ticks += int(ep.result.health.get("stale_ticks", 0))
    res.last_point_safety = extras[-1].get("safety") if extras else None


def record_latch(res: Result, latched: Any) -> None:
    """Copy the latched stop (``aopi_hw.control.safety.SafetyStop`` or None) into the result."""
    if latched is not None:
        res.safety_fault = latched.fault.value
        res.safety_detail = latched.detail
