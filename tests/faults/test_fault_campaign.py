"""The campaign: every fault, the whole stack, judged at the robot's side of the wire.

For each scenario (``tests.faultlab.scenarios``, where each fault's designed outcome and window
are written down): no non-zero command computed from stale or invalid state reached the
robot; the stack said what happened; the run ended as its design says — a harmless fault
reaches the goal, a detected one latches a stop (the robot receives zero within the
window, and never a non-zero command after it, also once the fault is over: an E-stop
released, the status back), the run is recorded as ended by safety with the reason in its
points, and the robot comes to rest.

The judge is tested too: with the latch broken, or the stall rule switched off, the same
scenarios fail.
"""

from __future__ import annotations

import pytest

from tests import faultlab
from tests.faultlab import Outcome
from tests.faultlab.cli import main as campaign_main
from tests.faultlab.scenarios import NEXT_CYCLE_WINDOW_S, STALE_WINDOW_S, STALL_WINDOW_S

LOCKSTEP = {s.name: s for s in faultlab.lockstep_specs()}
PTY = {s.name: s for s in faultlab.pty_specs()}
#: Over the pty, the suite runs the emulator-driven faults and the stall (the tightest
#: window); the other sensor faults run over the pty against a hand-written robot in
#: test_safety_over_pty.py, and all of them with `tools/fault_campaign.py --transport pty`.
PTY_IN_SUITE = ["pty_corrupt_checksum", "pty_garbage", "pty_stall_110ms", "pty_silent_300ms",
                "pty_emulator_killed", "pty_estop", "pty_frozen_encoders", "pty_unplugged"]
STALE_FAULTS = ["silent_300ms", "status_lost", "bus_off", "partial_ids", "cu_status_lost",
                "drop_50pct"]


def _common(r: faultlab.Result, expect: Outcome) -> None:
    assert r.error is None, r.error
    assert r.failures == [], r.failures
    assert r.violations == [], r.violations
    assert r.nonzero_received > 30, "the robot was never driven: the scenario proves nothing"
    assert r.commands_received >= r.commands_sent - 60     # the link delivered the commands
    assert r.reported, f"{r.name}: the fault went unreported"
    assert r.outcome == expect.value
    assert r.survived, r.to_dict()
    if expect is Outcome.SAFETY_STOP:
        assert r.nonzero_after_stop == 0
        assert r.run_status[-1] == "safety_stop"
        assert r.stored_status[-1] == "safety_stop"             # never "complete"
        assert r.last_point_safety == r.safety_fault
    if expect is Outcome.GOAL:
        assert r.run_status == ["complete"] and r.safety_fault is None


@pytest.fixture(scope="module")
def lockstep_results():
    return {n: faultlab.run_scenario(n) for n in LOCKSTEP}


@pytest.mark.parametrize("name", LOCKSTEP)
def test_lockstep_scenario(lockstep_results, name):
    r, spec = lockstep_results[name], LOCKSTEP[name]
    _common(r, spec.expect)
    if spec.expect is Outcome.SAFETY_STOP:
        assert r.safety_fault == spec.stop_fault
        if spec.zero_within_s is not None:
            assert r.zero_received_s <= spec.zero_within_s
        assert r.stopped_s is not None
    # the run's record: the points say stale exactly when the loop was stale
    assert r.stale_points == r.stale_ticks
    assert r.max_true_age_nonzero_s is not None
    assert r.max_true_age_nonzero_s <= faultlab.STALE_AFTER_S + faultlab.DATA_AGE_SLACK_S + 0.05


def test_lockstep_timings(lockstep_results):
    R = lockstep_results
    for n in STALE_FAULTS:
        # stale: stopped at the first tick after a required message is 100 ms old
        assert R[n].stale_latency_s is not None and R[n].stale_latency_s <= 1 / 30 + 1e-9, n
        assert "stale" in " ".join(R[n].messages).lower() or R[n].safety_detail, n
    for n in ("silent_300ms", "status_lost", "bus_off"):
        assert 0.1 - faultlab.DATA_AGE_SLACK_S <= R[n].zero_received_s <= STALE_WINDOW_S, n
        assert "no complete status cycle" in R[n].safety_detail, n
    assert "attitude (0x401)" in R["partial_ids"].safety_detail
    assert "cu_status (0x680)" in R["cu_status_lost"].safety_detail
    for n in ("estop", "motors_off", "corrupt_can", "pitch_1p5", "battery_0v", "battery_900v",
              "wheel_speed_98", "integrator_jump_50m", "undecodable_0x406"):
        assert R[n].zero_received_s <= NEXT_CYCLE_WINDOW_S, n
    # the stall rule needs its 300 ms window: it cannot fire earlier, and fires within 400
    fe = R["frozen_encoders"]
    assert 0.3 <= fe.zero_received_s <= STALL_WINDOW_S and "stalled" in fe.safety_detail
    # released after 1 s, watched for more than 1 s after the release: still no motion
    for n in ("estop", "motors_off"):
        assert R[n].watched_s >= 2.0 and R[n].nonzero_after_stop == 0, n
    # the E-stop rule reads CUStatus.estop_open (motors off alone is motors_disabled)
    assert R["estop"].safety_fault == "estop"
    assert R["motors_off"].safety_fault == "motors_disabled"
    # a 200 ms pause of the host: the command computed before it is refused (host_stall:
    # zero for that tick, not latched: the data were fresh when read); the run goes on
    st = R["stall_200ms"]
    assert 0.2 <= st.commanded_zero_s <= 0.2 + 1 / 30 + 1e-9
    assert any(k.startswith("stop_requested:host_stall") for k in st.safety_reasons)
    # a 1 s pause: nothing is sent, the robot's own 0.4 s watchdog stops it
    wd = R["stall_1s_watchdog"]
    assert 0.4 < wd.stopped_s < 1.3 and wd.counters["robot.watchdog_trips"] >= 1
    hog = R["cpu_hog"]
    assert hog.run_reason == ["overrun"] and hog.run_status == ["aborted"]
    assert hog.zero_received_s < 0.5 and hog.stopped_s < 2.5
    assert any("overrun" in m for m in hog.messages)
    js = R["joystick_lost"]
    assert js.zero_received_s <= 1 / 30 + 1e-9 and js.run_reason == ["source_done:device_lost"]
    # faults the driver absorbs without going stale
    assert R["drop_10pct"].stale_ticks == 0 and R["drop_10pct"].counters["dropped_cycles"] > 50
    assert R["duplicate"].counters["duplicates"] > 100
    assert R["delay_50ms"].stale_ticks == 0
    assert R["corrupt_can"].counters["bad_frames"] >= 1
    assert "bus-off" in R["bus_off"].counters["bus_error"]


def test_campaign_is_deterministic_in_lockstep():
    a, b = faultlab.run_scenario("drop_50pct"), faultlab.run_scenario("drop_50pct")
    assert (a.commands_sent, a.zero_received_s, a.counters) == (b.commands_sent,
                                                                b.zero_received_s, b.counters)


# --- the judge catches a stack that breaks the rules -------------------------------------


def test_the_judge_fails_a_stop_that_does_not_latch(monkeypatch):
    """The old behaviour: zero while the E-stop is open, then the source resumes."""
    from aopi_hw.control import safety

    def transient(self, fault, detail, now_s):
        self.last = safety.SafetyDecision(0.0, 0.0, stopped=True, reason=fault.value)
        return self.last
    monkeypatch.setattr(safety.SafetyLayer, "_latch", transient)
    r = faultlab.run_scenario("estop")
    assert not r.survived and r.outcome == "goal"
    assert r.nonzero_after_stop > 10
    assert any("expected safety_stop" in f for f in r.failures)


def test_the_judge_fails_a_stack_blind_to_frozen_encoders(monkeypatch):
    from rmp_can.status import StatusAssembler

    monkeypatch.setattr(StatusAssembler, "_judge_stall", lambda self, t_s: None)
    r = faultlab.run_scenario("frozen_encoders")
    assert not r.survived and r.safety_fault is None


def test_the_judge_counts_commands_sent_on_stale_state(monkeypatch):
    """With staleness ignored by the safety layer, the silent bus's commands are violations."""
    from aopi_hw.control import safety

    orig = safety.RobotCondition.from_state.__func__

    def blind(cls, state, now_s):
        c = orig(cls, state, now_s)
        return safety.RobotCondition(stale=False, motors_enabled=c.motors_enabled,
                                     estop=c.estop, sensor_fault=c.sensor_fault)
    monkeypatch.setattr(safety.RobotCondition, "from_state", classmethod(blind))
    r = faultlab.run_scenario("silent_300ms")
    assert not r.survived and r.violations
    assert any("stale state" in v or "ms old" in v for v in r.violations)


# --- the CLI -------------------------------------------------------------------------------


def test_cli_lists_and_refuses_unknown_names(capsys):
    assert campaign_main(["--list", "--transport", "lockstep"]) == 0
    assert capsys.readouterr().out.split() == list(LOCKSTEP)
    assert campaign_main(["--only", "no_such_fault"]) == 2
    assert "unknown scenario" in capsys.readouterr().err


def test_cli_prints_the_table_and_exits_0_when_all_survive(capsys):
    assert campaign_main(["--only", "pitch_1p5", "--only", "drop_10pct"]) == 0
    out = capsys.readouterr().out
    assert "| pitch reads 1.5 rad" in out and "2/2 scenarios survived" in out


# --- real time, over the pty ----------------------------------------------------------------


@pytest.mark.realtime
@pytest.mark.parametrize("name", PTY_IN_SUITE)
def test_pty_scenario(name):
    r, spec = faultlab.run_scenario(name), PTY[name]
    _common(r, spec.expect)
    if spec.expect is Outcome.SAFETY_STOP:
        assert r.safety_fault == spec.stop_fault
        if name != "pty_emulator_killed":
            assert r.zero_received_s <= spec.zero_within_s
    if name == "pty_stall_110ms":
        # the first command after the pause is zero (it cannot come before the pause ends)
        assert r.commanded_zero_s is not None and r.commanded_zero_s >= 0.1
        assert any("went stale before sending" in m for m in r.messages)
    if name == "pty_corrupt_checksum":
        assert r.counters["usb.checksum_errors"] > 50
    if name == "pty_garbage":
        assert r.counters["usb.garbage_bytes"] >= 20 * 64 * 0.5
    if name == "pty_emulator_killed":
        # the robot is dead: the host commands zero within the window, and after the robot
        # is back nothing non-zero reaches it
        assert r.commanded_zero_s <= spec.zero_within_s and r.nonzero_after_stop == 0
        assert r.watched_s > 1.0
    if name == "pty_frozen_encoders":
        # the 300 ms window runs from when the host read the last moving cycle (up to one
        # status period before the first frozen one went out)
        assert 0.3 - 0.011 <= r.zero_received_s <= STALL_WINDOW_S
    if name == "pty_unplugged":
        # the port fails (EIO), or the silence is seen first (a latched stale stop); either
        # way the robot is commanded nothing more, and a new run re-arms
        assert r.stored_status[0] in ("aborted", "safety_stop")   # EIO / silence first
        assert r.stored_status[1] == "complete"
        assert r.run_reason[0].startswith(("transport_error", "safety_stop:stale_state"))
        assert 0.4 < r.stopped_s < 2.5           # the robot's watchdog, nobody else can
