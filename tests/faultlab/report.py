"""The campaign table (Markdown) and its one-line summary."""

from __future__ import annotations

from collections.abc import Sequence

from tests.faultlab.records import Result, ms


def _stopped(r: Result) -> str:
    stop = ms(r.stopped_s)
    if r.stop_note and r.stopped_s is None:
        return f"— ({r.stop_note})"
    return f"{stop} ({r.stop_note})" if r.stop_note else stop


def table(results: Sequence[Result]) -> str:
    """One row per scenario: the designed outcome and what happened, the robot-side
    timings, what the stack said and what the run's record says."""
    rows = [("| fault | rig | expected | survived | violations | robot got 0 after | non-zero "
             "after the stop | robot at rest after | latched | run record | reported as |"),
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        latched = r.safety_fault or "—"
        record = ", ".join(r.stored_status or r.run_status)
        if r.run_status and r.stored_status and r.run_status != r.stored_status:
            record = f"{', '.join(r.run_status)} (stored {', '.join(r.stored_status)})"
        if r.stale_points:
            record += f"; {r.stale_points} points stale"
        if r.last_point_safety:
            record += f"; last point safety={r.last_point_safety}"
        words = "; ".join(m.split(": ", 1)[-1][:90] for m in r.messages[:2])
        zero = ms(r.zero_received_s)
        if r.zero_received_s is None and r.commanded_zero_s is not None:
            zero = f"— (host sent 0 after {ms(r.commanded_zero_s)})"
        rows.append(
            f"| {r.fault} | {r.transport} | {r.expect} | "
            f"{'yes' if r.survived else 'NO: ' + '; '.join(r.failures)[:120]} | "
            f"{len(r.violations)} of {r.nonzero_received} | {zero} | "
            f"{r.nonzero_after_stop if r.expect == 'safety_stop' else '—'} | {_stopped(r)} | "
            f"{latched} | {record} | {words} |")
    return "\n".join(rows)


def summary(results: Sequence[Result]) -> str:
    """``"36/36 scenarios survived; 0 violations; ..."``."""
    return (f"{sum(r.survived for r in results)}/{len(results)} scenarios survived; "
            f"{sum(len(r.violations) for r in results)} violations; "
            f"{sum(r.nonzero_after_stop for r in results)} non-zero commands after a stop; "
            f"data lost: {sum(r.data_lost for r in results)}")
