"""Arming: nothing moves before the operator arms; a stop key stops; a latched safety stop
is never left by itself, and re-arming is refused while the fault is there."""

from __future__ import annotations

import pytest

from aopi_hw.control.arming import DeadmanGate, KeyStop, hold_until_armed
from aopi_hw.control.loop import ControlLoop, SourceAction, TerminationRules
from aopi_hw.control.safety import RobotCondition, SafetyFault, SafetyLayer
from aopi_hw.store.ending import EndReason
from aopi_hw.teleop.devices import DeviceLost


class ScriptedKeys:
    """Keys typed at given polls (poll index -> tokens); raises DeviceLost at ``lost_at``."""

    def __init__(self, script=None, lost_at=None):
        self.script, self.lost_at, self.polls = dict(script or {}), lost_at, 0

    def read(self):
        i = self.polls
        self.polls += 1
        if self.lost_at is not None and i >= self.lost_at:
            raise DeviceLost("gone")
        return self.script.get(i, [])


class Drive:
    name, kind = "drive", "execution"

    def start(self, goal, t_s):
        pass

    def act(self, tick):
        return SourceAction(0.5, 0.2)


def test_hold_sends_only_zeros_until_enter(driver, clock):
    keys = ScriptedKeys({40: ["x"], 45: ["\n"]})
    assert hold_until_armed(driver, clock, keys, (1, 0, 0)) is True
    assert len(driver.sent) == 46 and all((v, w) == (0.0, 0.0) for _, v, w in driver.sent)


@pytest.mark.parametrize("keys", [ScriptedKeys({3: ["q"]}), ScriptedKeys(lost_at=5)])
def test_quit_or_a_lost_terminal_never_arms(driver, clock, keys):
    assert hold_until_armed(driver, clock, keys, (1, 0, 0)) is False
    assert all((v, w) == (0.0, 0.0) for _, v, w in driver.sent)


def test_arming_is_refused_while_the_estop_is_open(driver, clock):
    driver.estop = True
    refused = []
    keys = ScriptedKeys({2: ["\n"], 10: ["\n"]})

    def release(i):
        if i == 8:
            driver.estop = False
    driver.on_poll = release
    assert hold_until_armed(driver, clock, keys, (1, 0, 0), on_refused=refused.append)
    assert len(refused) == 1 and "estop" in refused[0] and keys.polls == 11


def test_the_stop_key_stops_at_once_and_ends_the_run(driver, clock):
    keys = ScriptedKeys({30: [" "]})
    loop = ControlLoop(driver, Drive(), (5.0, 0.0, 0.0), clock=clock,
                       termination=TerminationRules(timeout_s=10))
    loop.source = KeyStop(loop.source, keys, loop.request_stop)
    res = loop.run()
    assert res.end.reason is EndReason.STOP_REQUESTED and res.end.detail == "stop_key"
    assert driver.sent[30][1:] == (0.0, 0.0) and len(driver.sent) == 31


def test_a_lost_console_stops_the_robot(driver, clock):
    loop = ControlLoop(driver, Drive(), (5.0, 0.0, 0.0), clock=clock,
                       termination=TerminationRules(timeout_s=10))
    loop.source = KeyStop(loop.source, ScriptedKeys(lost_at=12), loop.request_stop)
    res = loop.run()
    assert res.end.reason is EndReason.STOP_REQUESTED and driver.sent[12][1:] == (0.0, 0.0)


class Pad:
    """A teleop source look-alike: deadman held on the ticks in ``held``."""

    def __init__(self, held):
        self.held = held
        self.i = 0

    def start(self, goal, t_s):
        pass

    def act(self, tick):
        on = self.i in self.held
        self.i += 1
        if on:
            return SourceAction(0.0, 0.0, extra={"enabled": True, "deadman": True})
        return SourceAction(0.0, 0.0, extra={"enabled": False, "deadman": False},
                            stop_reason="deadman_released")


def test_deadman_gate_drives_only_while_held(driver, clock):
    loop = ControlLoop(driver, DeadmanGate(Drive(), Pad(set(range(10, 40)))), (5.0, 0, 0),
                       clock=clock, termination=TerminationRules(timeout_s=2.0))
    loop.run()
    moving = [i for i, (_, v, w) in enumerate(driver.sent) if (v, w) != (0.0, 0.0)]
    assert moving and moving[0] == 10 and moving[-1] == 39


def test_a_latched_stop_outlives_the_fault_and_rearm_needs_it_gone(driver, clock):
    layer = SafetyLayer()
    bad = RobotCondition(stale=False, estop=True)
    good = RobotCondition(stale=False)
    assert layer.filter(0.5, 0.0, bad, now_s=1.0).latched.fault is SafetyFault.ESTOP
    for _ in range(100):                      # E-stop released: still zero, still latched
        d = layer.filter(0.5, 0.0, good)
        assert (d.linear_mps, d.yaw_rate_radps) == (0.0, 0.0) and d.latched is not None
    assert layer.rearm(bad) is not None and layer.latched is not None
    assert layer.rearm(good) is None and layer.latched is None
    assert layer.filter(0.5, 0.0, good).linear_mps > 0


def test_estop_released_mid_run_never_resumes(driver, clock):
    def script(i):
        driver.estop = 20 <= i < 50
    driver.on_poll = script
    loop = ControlLoop(driver, Drive(), (5.0, 0.0, 0.0), clock=clock,
                       termination=TerminationRules(timeout_s=10))
    res = loop.run()
    assert res.end.reason is EndReason.SAFETY_STOP and res.end.detail.startswith("estop")
    assert [(v, w) for _, v, w in driver.sent[20:]] == [(0.0, 0.0)]
    assert driver.stops == 1


@pytest.mark.parametrize("fault", ["stalled: integrators unchanged", "implausible: pitch"])
def test_a_sensor_fault_in_the_state_latches(driver, clock, fault):
    driver.on_poll = lambda i: setattr(driver, "sensor_faults", (fault,) if i >= 15 else ())
    res = ControlLoop(driver, Drive(), (5.0, 0.0, 0.0), clock=clock,
                      termination=TerminationRules(timeout_s=10)).run()
    assert res.end.reason is EndReason.SAFETY_STOP and fault in res.end.detail
    assert [(v, w) for _, v, w in driver.sent[15:]] == [(0.0, 0.0)]


def test_a_latch_and_a_stop_request_on_one_tick_end_as_a_safety_stop(driver, clock):
    loop = ControlLoop(driver, Drive(), (5.0, 0.0, 0.0), clock=clock,
                       termination=TerminationRules(timeout_s=10))

    def both(i):
        if i == 12:
            driver.estop = True
            loop.request_stop("SIGTERM")
    driver.on_poll = both
    res = loop.run()
    assert res.end.reason is EndReason.SAFETY_STOP and res.end.detail.startswith("estop")
