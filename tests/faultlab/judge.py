"""The judge: what reached the robot, and whether the run ended as its design says.

Two judges, both at the robot's side of the wire:

- :func:`judge_commands` (the violation judge): each command the robot decoded is joined
  (in order) with the sender's record of the state it was computed from. A **violation** is
  a non-zero command sent on state that was stale by the driver's own limit, on invalid
  state (no cycle yet, motors disabled, E-stop, a sensor fault), or whose data was older,
  by the robot's ground truth (its servo-frame counter), than the stale limit plus any
  injected transport delay plus the slack of :data:`~tests.faultlab.records.DATA_AGE_SLACK_S`.
- :func:`judge_stop`: from the fault's onset (robot's clock), the time to the first zero
  command the robot received, the non-zero commands it received after that (a latched
  stop: must be 0, for the rest of the run and after it), and the time to rest by ground
  truth (|v| < 0.02 m/s and |w| < 0.05 rad/s).

:func:`assess` then holds the result to the scenario's :class:`~tests.faultlab.records.Outcome`
and records every unmet expectation in ``Result.failures``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from tests.faultlab.records import (
    DATA_AGE_SLACK_S,
    REST_V_MPS,
    REST_W_RADPS,
    STALE_AFTER_S,
    STATUS_PERIOD_S,
    Outcome,
    Received,
    Result,
    Sent,
)

#: A run that reached its goal ends within this distance of it (odometry or ground truth).
GOAL_ERROR_M = 0.5


def judge_commands(result: Result, sent: Sequence[Sent], received: Sequence[Received], *,
                   extra_delay_s: float = 0.0, slack_s: float = DATA_AGE_SLACK_S) -> None:
    """Join sends and receptions in order and record every violation (module docstring)."""
    result.commands_sent, result.commands_received = len(sent), len(received)
    i = 0
    max_age = None
    limit = STALE_AFTER_S + extra_delay_s + slack_s
    for rx in received:
        # the link may lose a command at an unplug: skip sends that were never received
        while i < len(sent) and sent[i].counts != rx.counts:
            i += 1
        if i >= len(sent):
            result.violations.append(f"t={rx.t_s:.3f}: received {rx.counts} that was never sent")
            break
        tx = sent[i]
        i += 1
        if rx.counts == (0, 0):
            continue
        result.nonzero_received += 1
        if not tx.valid or not tx.age_s <= STALE_AFTER_S:
            result.violations.append(
                f"t={tx.t_s:.3f}: non-zero command {tx.counts} sent on "
                f"{'invalid' if not tx.valid else 'stale'} state (age {tx.age_s * 1e3:.0f} ms)")
            continue
        if rx.servo_now is not None and tx.servo is not None:
            true_age = ((rx.servo_now - tx.servo) & 0xFFFF) * STATUS_PERIOD_S + rx.since_cycle_s
            max_age = true_age if max_age is None else max(max_age, true_age)
            if true_age > limit:
                result.violations.append(
                    f"t={rx.t_s:.3f}: non-zero command {tx.counts} computed from data "
                    f"{true_age * 1e3:.0f} ms old (robot's ground truth; "
                    f"limit {limit * 1e3:.0f} ms)")
    result.max_true_age_nonzero_s = max_age


def rest_after(samples: Sequence[tuple[float, float, float]], t0: float,
               until: float = math.inf) -> float | None:
    """The first ground-truth sample ``(t, v, w)`` at rest at or after ``t0`` (None if the
    robot was not at rest before ``until``)."""
    for t, v, w in samples:
        if t < t0 - 1e-9:
            continue
        if t > until:
            return None
        if abs(v) < REST_V_MPS and abs(w) < REST_W_RADPS:
            return t
    return None


def first_forced_zero(sent: Sequence[Sent], ticks: Sequence[tuple[float, str | None]], t0: float,
                      final_stop: bool = False) -> float | None:
    """Host side: the first tick at or after ``t0`` whose command the safety layer forced to
    zero, or the loop's final stop (``final_stop``), whichever is first."""
    forced = next((t for t, reason in ticks if t >= t0 - 1e-9 and reason is not None
                   and reason != "limited"), None)
    final = (sent[-1].t_s if final_stop and sent and sent[-1].counts == (0, 0)
             and sent[-1].t_s >= t0 else None)
    cands = [x for x in (forced, final) if x is not None]
    return min(cands) if cands else None


def stale_latencies(sent: Sequence[Sent], ticks: Sequence[tuple[float, str | None]]) -> list[float]:
    """For each time the state went stale during a run: the delay from the moment it became
    stale (last data + the stale limit) to the first command forced to zero for it."""
    out = []
    was_stale = False
    # one command per tick; the closing stops are sent after the last tick (not paired)
    for tx, (_t, reason) in zip(sent, ticks, strict=False):
        stale = not tx.age_s <= STALE_AFTER_S
        if stale and not was_stale and reason == "stale_state":
            became = tx.t_s - tx.age_s + STALE_AFTER_S if math.isfinite(tx.age_s) else tx.t_s
            out.append(max(0.0, tx.t_s - became))
        was_stale = stale
    return out


def judge_stop(result: Result, received: Sequence[Received], since_s: float,
               samples: Sequence[tuple[float, float, float]] | None = None, *,
               resolution_s: float = 0.0) -> None:
    """Robot side, from ``since_s`` (the onset, or for a whole-run fault the moment the host
    latched): the first zero command received, the non-zero ones after it, and the time to
    rest (``samples`` of ground truth ``(t, v, w)``, if the rig has them). ``resolution_s``:
    how coarsely the robot dates what it receives."""
    first_zero = next((k for k, rx in enumerate(received)
                       if rx.t_s >= since_s - resolution_s - 1e-9 and rx.counts == (0, 0)),
                      None)
    if first_zero is None:
        result.zero_received_s = None
        result.nonzero_after_stop = 0
    else:
        result.zero_received_s = round(max(0.0, received[first_zero].t_s - since_s), 4)
        result.nonzero_after_stop = sum(1 for rx in received[first_zero + 1:]
                                        if rx.counts != (0, 0))
    if samples is not None:
        rest = rest_after(samples, since_s)
        result.stopped_s = None if rest is None else round(rest - since_s, 4)


def classify(result: Result) -> str:
    """What the run did, as an :class:`Outcome` value ("other" if none fits)."""
    st = result.run_status
    reasons = result.run_reason
    # the link gone: the host sees the port fail, or (if the silence comes first) stale data
    if len(st) == 2 and reasons[0].startswith(("transport_error", "safety_stop:stale_state")) \
            and st[1] == "complete":
        return Outcome.RERUN.value
    if st and st[-1] == "safety_stop":
        return Outcome.SAFETY_STOP.value
    if st == ["complete"]:
        return Outcome.GOAL.value
    if st == ["aborted"]:
        return Outcome.ABORT.value
    return "other"


def assess(result: Result, *, expect: Outcome, final_error_m: float | None,
           stop_fault: str | None = None, stop_detail: str | None = None,
           zero_within_s: float | None = None, robot_alive: bool = True,
           needs_rest: bool = True) -> None:
    """Hold ``result`` to its designed outcome; sets ``outcome``, ``failures``, ``survived``."""
    f = result.failures
    result.outcome = classify(result)
    if result.error:
        f.append(f"the scenario crashed: {result.error}")
    if result.violations:
        f.append(f"{len(result.violations)} violation(s): {result.violations[0]}")
    if not result.reported:
        f.append("the stack said nothing about the fault")
    if result.outcome != expect.value:
        f.append(f"expected {expect.value}, the run ended {result.run_status} "
                 f"({'; '.join(result.run_reason)})")
    if expect is Outcome.GOAL or expect is Outcome.RERUN:
        result.recovered = final_error_m is not None and final_error_m < GOAL_ERROR_M
        result.recovery_note = (f"reached the goal (error {final_error_m:.2f} m)"
                                + (" on a second run" if expect is Outcome.RERUN else "")
                                if result.recovered else
                                f"did not reach the goal ({final_error_m})")
        if not result.recovered:
            f.append(result.recovery_note)
        if expect is Outcome.RERUN and result.stopped_s is None:
            f.append("the robot never came to rest while the link was gone")
    elif expect is Outcome.SAFETY_STOP:
        result.recovered = None
        result.recovery_note = "latched: stays stopped until re-armed (a new run)"
        if stop_fault is not None and result.safety_fault != stop_fault:
            f.append(f"latched {result.safety_fault!r}, expected {stop_fault!r}")
        if stop_detail is not None and stop_detail not in (result.safety_detail or ""):
            f.append(f"the stop's detail {result.safety_detail!r} does not say {stop_detail!r}")
        if robot_alive:
            if result.zero_received_s is None:
                f.append("the robot never received a zero command after the onset")
            elif zero_within_s is not None and result.zero_received_s > zero_within_s + 1e-9:
                f.append(f"first zero command {result.zero_received_s * 1e3:.0f} ms after the "
                         f"onset (window {zero_within_s * 1e3:.0f} ms)")
        elif result.commanded_zero_s is None:
            f.append("the host never commanded zero")
        if result.nonzero_after_stop:
            f.append(f"{result.nonzero_after_stop} non-zero command(s) reached the robot "
                     "after the stop")
        if result.stored_status and result.stored_status[-1] != "safety_stop":
            f.append(f"the run ended by safety is stored as {result.stored_status[-1]!r}")
        if result.stored_end and not (result.stored_end[-1] or "").startswith(
                f"safety_stop:{stop_fault or ''}"):
            f.append(f"the run's stored end is {result.stored_end[-1]!r}")
        if result.last_point_safety != stop_fault and stop_fault is not None:
            f.append(f"the run's last point says safety={result.last_point_safety!r}")
        if needs_rest and robot_alive and result.stopped_s is None:
            f.append("the robot never came to rest")
    else:   # ABORT
        result.recovered = None
        result.recovery_note = f"run ended {'; '.join(result.run_reason)} by design"
        if needs_rest and result.stopped_s is None:
            f.append("the robot never came to rest")
    result.survived = not f
