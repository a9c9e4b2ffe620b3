"""End to end with the real ControlLoop: a scripted pad (real js_event bytes through a
FIFO and the real JoystickDevice) drives the fake kinematic robot to a goal."""

import pytest

from aopi_hw.control.loop import ControlLoop, TerminationRules
from aopi_hw.learning.observation import observe
from aopi_hw.teleop.mapping import load_preset, scaled_deadzone
from aopi_hw.teleop.source import TeleopSource

GOAL = (1.0, 0.0, 0.0)
XBOX = load_preset("xbox")
STICK = -0.8                  # stick pushed 80 % up
# teleop must not be ended by the "stopped" rule while the teacher has not started yet
RULES = TerminationRules(timeout_s=20.0, start_grace_s=1e9)


def run(driver, clock, js_script, script):
    """``script``: poll (tick) index -> callable writing pad records at that tick."""
    dev = js_script.open(clock)
    js_script.init_state()
    driver.on_poll = lambda k: script[k]() if k in script else None
    src = TeleopSource(dev, XBOX, clock=clock)
    recs = []
    res = ControlLoop(driver, src, GOAL, clock=clock, termination=RULES,
                      on_tick=recs.append).run()
    src.close()
    return res, recs


def test_scripted_pad_drives_to_the_goal_and_saves(driver, clock, js_script):
    s = js_script
    v_expected = -scaled_deadzone(int(STICK * 32767) / 32767, 0.1) * 0.5   # 0.3889 m/s
    drive_ticks = round(1.0 / v_expected * 30)                             # ~1 m of driving
    press, go, stop, save = 10, 15, 15 + drive_ticks, 15 + drive_ticks + 45
    script = {
        5: lambda: (s.button(7, True), s.button(7, False)),     # start recording
        press: lambda: s.button(4, True),                        # deadman
        go: lambda: s.axis(1, STICK),
        stop: lambda: s.axis(1, 0.0),
        stop + 30: lambda: s.button(4, False),
        save: lambda: s.button(3, True),                         # Y: save
    }
    res, recs = run(driver, clock, js_script, script)

    assert res.reason == "source_done:save"
    assert len(recs) == save + 1 and [r.index for r in recs] == list(range(save + 1))
    assert res.health["missed_ticks"] == 0 and driver.stops == 1
    src_lin = [r.source_action[0] for r in recs]
    # nothing before the deadman; exactly the stick's mapped value while driving
    assert all(v == 0.0 for v in src_lin[:go])
    assert src_lin[go:stop] == pytest.approx([v_expected] * (stop - go), abs=1e-12)
    assert all(v == 0.0 for v in src_lin[stop:])
    # the safety layer only ramps the command (1.5 m/s^2 -> 0.05 m/s per tick) to it
    cmd = [r.commanded[0] for r in recs]
    assert cmd[go] == pytest.approx(0.05) and cmd[go + 10] == pytest.approx(v_expected)
    # recording from the start tick on; the audit fields beside every tick
    assert [r.extra["recording"] for r in recs] == [False] * 5 + [True] * (save + 1 - 5)
    assert recs[go].extra["axes"][1] == pytest.approx(STICK, abs=1e-4)
    assert recs[go].extra["deadman"] and not recs[stop + 31].extra["deadman"]
    # observations are the odometry relative to the goal; the robot got there
    for r in recs:
        assert r.observation == pytest.approx(observe(r.pose, GOAL))
    assert res.position_error_m < 0.08 and abs(res.final_pose[1]) < 1e-9


def test_deadman_release_mid_drive_and_unplug(driver, clock, js_script):
    s = js_script
    script = {3: lambda: (s.button(4, True), s.axis(1, -1.0)),
              30: lambda: s.button(4, False),
              40: lambda: s.button(4, True),
              50: s.unplug}
    res, recs = run(driver, clock, js_script, script)
    src = [r.source_action[0] for r in recs]
    lin = [r.commanded[0] for r in recs]
    assert src[29] == 0.5 and src[30] == 0.0 and recs[30].extra["zero_reason"] == \
        "deadman_released"                                         # released: zero at once
    # a forced zero is an immediate stop: the safety layer does not ramp it
    assert lin[29] == 0.5 and lin[30:40] == [0.0] * 10
    assert recs[30].safety_reason == "stop_requested:source:deadman_released"
    assert src[40] == 1.0 * 0.5 and lin[40] == pytest.approx(0.05)  # pressed again: ramps up
    assert src[50] == 0.0 and recs[50].extra["device_lost"]        # unplugged: zero ...
    assert res.reason == "source_done:device_lost" and len(recs) == 52   # ... then the end
    # the unplugged pad stops the robot at once, then the loop's own final stop command
    assert lin[49] == 0.5 and lin[50:52] == [0.0, 0.0]
    assert driver.stops == 1 and driver.cmd == (0.0, 0.0)
