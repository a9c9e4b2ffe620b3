"""ControlLoop on a fake clock: deadlines, skip-on-overrun, the leaky counter, the safety
rules in the loop, termination rules, signal stop."""

import math

import pytest

from aopi_hw.control.loop import ControlLoop, SourceAction, TerminationRules
from aopi_hw.control.sources import ConstantSource, SyntheticTeacher

P = 1 / 30


class Scripted:
    name = "scripted"

    def __init__(self, fn):
        self.fn = fn
        self.ticks = []

    def start(self, goal, t_s):
        pass

    def act(self, tick):
        self.ticks.append(tick)
        return self.fn(tick)


def make(driver, clock, source, **kw):
    kw.setdefault("termination", TerminationRules(timeout_s=2.0, start_grace_s=100))
    return ControlLoop(driver, source, (1.0, 0.0, 0.0), clock=clock, **kw)


def test_absolute_deadlines_at_30hz(driver, clock):
    t0 = clock.now()
    res = make(driver, clock, Scripted(lambda t: SourceAction(0.1, 0.0))).run()
    times = [t for t, _, _ in driver.sent]
    assert res.reason == "timeout"
    assert len(times) == 61  # ticks 0..60 inclusive over 2 s
    for k, t in enumerate(times):
        assert t == pytest.approx(t0 + k * P, abs=1e-9)
    assert res.health["missed_ticks"] == 0 and res.health["lateness_max_ms"] == 0.0
    assert driver.stops == 1  # always a final stop


def test_overrun_skips_ticks_never_bursts(driver, clock):
    t0 = clock.now()
    driver.stall_at_tick = {10: 0.21}  # a 210 ms stall inside tick 10
    rec = []
    res = make(driver, clock, Scripted(lambda t: SourceAction(0.1, 0.0)), on_tick=rec.append).run()
    times = [t for t, _, _ in driver.sent]
    # after the stall, the next tick is the first deadline after the stall ended
    assert times[11] == pytest.approx(t0 + 17 * P, abs=1e-9)
    # never a catch-up burst: every later tick wakes on its own deadline of the 30 Hz grid
    for j, t in enumerate(times[11:], start=17):
        assert t == pytest.approx(t0 + j * P, abs=1e-9)
    assert len(times) == 61 - 6
    assert rec[10].missed == 6 and res.health["missed_ticks"] == 6 and res.health["overruns"] == 1


def test_leaky_counter_stops_after_sustained_overruns(driver, clock):
    driver.poll_work_s = 1.5 * P  # every tick overruns
    res = make(driver, clock, Scripted(lambda t: SourceAction(0.3, 0.0)), overrun_limit=5).run()
    assert res.reason == "overrun" and res.ticks == 5 and driver.stops == 1


def test_occasional_overruns_leak_away(driver, clock):
    driver.stall_at_tick = {k: 1.2 * P for k in range(0, 60, 15)}
    res = make(driver, clock, Scripted(lambda t: SourceAction(0.3, 0.0)), overrun_limit=2,
               overrun_leak=0.2).run()
    assert res.reason == "timeout" and res.health["overruns"] == 4


def test_stale_state_stops_within_one_tick(driver, clock):
    driver.stale_from_s = clock.now() + 0.5
    rec = []
    make(driver, clock, Scripted(lambda t: SourceAction(0.5, 0.0)), on_tick=rec.append).run()
    first_stale = next(r for r in rec if r.stale)
    # stale means older than 100 ms: the first stale tick is at most 0.1 s + one period late
    assert first_stale.t_s <= 0.5 + 0.1 + P + 1e-9
    assert first_stale.commanded == (0.0, 0.0) and first_stale.safety_reason == "stale_state"
    assert all(r.commanded == (0.0, 0.0) for r in rec if r.t_s >= first_stale.t_s)


def test_motors_disabled_and_estop_stop(driver, clock):
    driver.motors_enabled = False
    rec = []
    make(driver, clock, Scripted(lambda t: SourceAction(0.5, 0.2)), on_tick=rec.append).run()
    assert all(r.commanded == (0.0, 0.0) and r.safety_reason == "motors_disabled" for r in rec)
    driver.motors_enabled, driver.estop = True, True
    rec.clear()
    make(driver, clock, Scripted(lambda t: SourceAction(0.5, 0.2)), on_tick=rec.append).run()
    assert all(r.safety_reason == "estop" for r in rec)


def test_non_finite_source_action_commands_zero(driver, clock):
    rec = []
    make(driver, clock, Scripted(lambda t: SourceAction(math.nan, 0.0)), on_tick=rec.append).run()
    assert all(r.commanded == (0.0, 0.0) for r in rec)


def test_source_exception_stops_the_robot(driver, clock):
    def boom(t):
        if t.index == 3:
            raise RuntimeError("policy broke")
        return SourceAction(0.2, 0.0)
    res = make(driver, clock, Scripted(boom)).run()
    assert res.reason == "source_error:RuntimeError"
    # the failing tick itself commands zero (not a ramp), and the run ends on it
    assert len(driver.sent) == 4 and driver.sent[3][1:] == (0.0, 0.0)
    assert driver.sent[2][1] > 0.0


def test_stop_request_sends_zero_then_ends(driver, clock):
    loop = None

    def fn(t):
        if t.index == 5:
            loop.request_stop("SIGTERM")
        return SourceAction(0.4, 0.0)
    loop = make(driver, clock, Scripted(fn))
    res = loop.run()
    assert res.reason == "stop_requested:SIGTERM"
    assert driver.sent[-1][1:] == (0.0, 0.0) and len(driver.sent) == 6


def test_stopped_rule_and_source_done(driver, clock):
    rules = TerminationRules(timeout_s=10, stopped_ticks=10, start_grace_s=0.5)
    res = make(driver, clock, Scripted(lambda t: SourceAction(0.0, 0.0)), termination=rules).run()
    assert res.reason == "stopped" and res.ticks == 15 + 10 - 0  # grace 0.5 s = 15 ticks, +10 still
    res = make(driver, clock, ConstantSource(0.2, 0.0, 0.3)).run()
    assert res.reason == "source_done:duration"


def test_goal_reached_rule_with_the_synthetic_teacher(driver, clock):
    rules = TerminationRules(timeout_s=40, goal_tolerance_m=0.25, goal_tolerance_rad=0.35)
    loop = ControlLoop(driver, SyntheticTeacher(seed=3), (2.0, -1.0, -0.8), clock=clock,
                       termination=rules)
    res = loop.run()
    assert res.reason == "goal_reached", res
    assert res.position_error_m < 0.25 and res.heading_error_rad < 0.35




def test_source_stop_reason_stops_at_once_without_ramp(driver, clock):
    rec = []

    def fn(t):
        if t.index < 60:
            return SourceAction(0.8, 0.0)
        return SourceAction(0.0, 0.0, stop_reason="deadman_released")
    rules = TerminationRules(timeout_s=2.5, start_grace_s=100)
    ControlLoop(driver, Scripted(fn), (1, 0, 0), clock=clock, termination=rules,
                on_tick=rec.append).run()
    assert rec[59].commanded[0] > 0.5
    assert rec[60].commanded == (0.0, 0.0) and rec[60].safety_reason == "stop_requested:source:deadman_released"


def test_a_tick_that_went_stale_while_it_worked_is_recorded_stale(driver, clock):
    """Regression (fault campaign): the host_stall tick counted a stale tick in the health
    figures but recorded ``stale=False``, so the run's points disagreed with the loop."""
    driver.stall_at_tick = {10: 0.21}  # the state is fresh at wake, 210 ms old at sending
    rec = []
    res = make(driver, clock, Scripted(lambda t: SourceAction(0.1, 0.0)), on_tick=rec.append).run()
    assert rec[10].commanded == (0.0, 0.0)
    assert rec[10].safety_reason.startswith("stop_requested:host_stall")
    assert rec[10].stale
    assert res.health["stale_ticks"] == sum(r.stale for r in rec) == 1
    assert res.reason == "timeout"         # not latched: the robot's data were fresh


def test_data_that_age_past_the_limit_in_an_ordinary_tick_latch_at_once(driver, clock):
    """Regression (fault campaign, pty): a state 95 ms old at wake and 105 ms old at sending,
    after 10 ms of work, was taken for a stall of this process ("the tick took 10 ms"):
    zero without a latch, and the stale stop came one tick later. The robot's data, not
    this process, were late: that tick latches stale_state."""
    orig = driver.poll

    def aging_poll():
        st = orig()
        if driver.polls == 31:
            driver.clock.advance(0.010)
            st.t_s = driver.clock.now() - 0.010 - 0.095
        return st
    driver.poll = aging_poll
    rec = []
    res = make(driver, clock, Scripted(lambda t: SourceAction(0.3, 0.0)), on_tick=rec.append).run()
    assert res.end.reason.value == "safety_stop" and res.end.detail.startswith("stale_state")
    last = rec[-1]
    assert last.index == 30 and last.stale and last.safety_reason == "stale_state"
    assert last.commanded == (0.0, 0.0)
    assert not any(r.safety_reason and "host_stall" in r.safety_reason for r in rec)
