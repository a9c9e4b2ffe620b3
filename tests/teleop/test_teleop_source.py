"""TeleopSource safety rules and episode control, on a FakeClock, with a scripted pad and
with the real js backend reading a FIFO."""

import pytest

from aopi_hw.teleop.mapping import MappingError, load_preset
from aopi_hw.teleop.source import TeleopSource

P = 1 / 30
XBOX = load_preset("xbox")          # deadman LB 4, turbo RB 5, start 7, save 3, discard 2, abort 1
FULL_UP = -1.0                      # joydev: stick up is negative; the preset inverts


def make(pad, clock, **kw):
    src = TeleopSource(pad, XBOX, clock=clock, **kw)
    src.start((1.0, 0.0, 0.0), clock.now())
    return src


def step(src, clock, tick, n=1):
    out = None
    for _ in range(n):
        clock.advance(P)
        out = src.act(tick(clock))
    return out


def test_nothing_moves_until_deadman_pressed_after_start(pad, clock, tick):
    src = make(pad, clock)
    pad.axis(1, FULL_UP)
    a = step(src, clock, tick, 5)
    assert (a.linear_mps, a.yaw_rate_radps) == (0.0, 0.0) and not a.extra["enabled"]
    pad.button(4, True)
    a = step(src, clock, tick)
    assert a.linear_mps == pytest.approx(0.5) and a.extra["enabled"] and a.done is None


def test_deadman_held_at_open_does_not_arm(pad, clock, tick):
    pad.button(4, True, init=True).axis(1, FULL_UP, init=True)    # INIT events on open
    src = make(pad, clock)
    a = step(src, clock, tick, 10)
    assert a.linear_mps == 0.0 and a.extra["deadman"] and not a.extra["enabled"]
    pad.button(4, False)
    assert step(src, clock, tick).linear_mps == 0.0
    pad.button(4, True)
    assert step(src, clock, tick).linear_mps == pytest.approx(0.5)


def test_press_before_start_does_not_count(pad, clock, tick):
    src = TeleopSource(pad, XBOX, clock=clock)
    pad.button(4, True).axis(1, FULL_UP)                  # a real press, before the run
    src.start((1.0, 0.0, 0.0), clock.now())
    assert step(src, clock, tick, 3).linear_mps == 0.0


def test_init_press_after_start_never_arms(pad, clock, tick):
    # the kernel resends INIT events after a buffer overrun: they report, never arm
    src = make(pad, clock)
    pad.axis(1, FULL_UP).button(4, True, init=True)
    assert step(src, clock, tick).linear_mps == 0.0


def test_deadman_release_zero_on_the_next_tick(pad, clock, tick):
    src = make(pad, clock)
    pad.button(4, True).axis(1, FULL_UP).axis(0, -0.55)
    a = step(src, clock, tick)
    assert (a.linear_mps, a.yaw_rate_radps) == (pytest.approx(0.5), pytest.approx(0.4))
    pad.button(4, False)                   # stick still held
    a = step(src, clock, tick)
    assert (a.linear_mps, a.yaw_rate_radps) == (0.0, 0.0) and not a.extra["deadman"]
    pad.button(4, True)                    # a new press drives again
    assert step(src, clock, tick).linear_mps == pytest.approx(0.5)


def test_tap_within_one_tick_gives_zero(pad, clock, tick):
    src = make(pad, clock)
    pad.axis(1, FULL_UP).button(4, True).button(4, False)
    assert step(src, clock, tick).linear_mps == 0.0


def test_healthy_silent_stick_keeps_driving(pad, clock, tick):
    # a js pad held still sends nothing, but each poll confirms the device is there
    src = make(pad, clock)
    pad.button(4, True).axis(1, FULL_UP)
    a = step(src, clock, tick, 300)         # 10 s without a single event
    assert a.linear_mps == pytest.approx(0.5) and not a.extra["stale"]


def test_stale_input_zero_within_timeout_then_needs_a_new_press(pad, clock, tick):
    src = make(pad, clock, input_timeout_s=0.25)
    pad.button(4, True).axis(1, FULL_UP)
    step(src, clock, tick)
    t_last = clock.now()
    pad.hang()                               # polls return, but nothing confirms liveness
    zero_at = None
    for _ in range(30):
        a = step(src, clock, tick)
        if a.linear_mps == 0.0:
            zero_at = clock.now()
            break
        assert not a.extra["stale"]
    assert zero_at is not None and zero_at - t_last <= 0.25 + P + 1e-9
    assert a.extra["stale"] and a.done is None
    pad.hung = False                         # the stream comes back, deadman still held
    a = step(src, clock, tick, 5)
    assert a.linear_mps == 0.0 and not a.extra["stale"]
    pad.button(4, False).button(4, True)
    assert step(src, clock, tick).linear_mps == pytest.approx(0.5)


def test_event_timeout_for_streaming_pads(pad, clock, tick):
    src = make(pad, clock, event_timeout_s=0.5)
    pad.button(4, True).axis(1, FULL_UP)
    assert step(src, clock, tick).linear_mps == pytest.approx(0.5)
    a = step(src, clock, tick, int(0.5 / P) + 1)
    assert a.linear_mps == 0.0 and a.extra["stale"]


def test_device_lost_zero_once_then_done(pad, clock, tick):
    src = make(pad, clock)
    pad.button(4, True).axis(1, FULL_UP)
    assert step(src, clock, tick).linear_mps == pytest.approx(0.5)
    pad.lose()
    a = step(src, clock, tick)
    assert (a.linear_mps, a.yaw_rate_radps, a.done) == (0.0, 0.0, None)
    assert a.extra["device_lost"]
    a = step(src, clock, tick)
    assert (a.linear_mps, a.done) == (0.0, "device_lost")


def test_turbo(pad, clock, tick):
    src = make(pad, clock)
    pad.button(4, True).axis(1, FULL_UP).button(5, True)
    a = step(src, clock, tick)
    assert a.linear_mps == pytest.approx(1.0) and a.extra["turbo"]


@pytest.mark.parametrize("button, done", [(3, "save"), (2, "discard"), (1, "abort")])
def test_episode_buttons(pad, clock, tick, button, done):
    src = make(pad, clock)
    pad.button(7, True)
    a = step(src, clock, tick)
    assert a.extra["recording"] and a.done is None
    pad.button(7, False).button(4, True).axis(1, FULL_UP)
    assert step(src, clock, tick).linear_mps == pytest.approx(0.5)
    pad.button(button, True)
    a = step(src, clock, tick)
    assert (a.linear_mps, a.done) == (0.0, done)
    assert step(src, clock, tick).done == done          # sticky


def test_save_before_start_is_ignored(pad, clock, tick):
    src = make(pad, clock)
    pad.button(3, True)
    a = step(src, clock, tick)
    assert a.done is None and not a.extra["recording"]


def test_abort_beats_save_in_one_tick(pad, clock, tick):
    src = make(pad, clock)
    pad.button(7, True)
    step(src, clock, tick)
    pad.button(3, True).button(1, True)
    assert step(src, clock, tick).done == "abort"


def test_episode_buttons_held_at_open_do_nothing(pad, clock, tick):
    pad.button(1, True, init=True).button(7, True, init=True)
    src = make(pad, clock)
    a = step(src, clock, tick, 3)
    assert a.done is None and not a.extra["recording"]


def test_extra_for_audit(pad, clock, tick):
    src = make(pad, clock)
    pad.button(4, True).axis(1, -0.5).axis(0, 0.25)
    e = step(src, clock, tick).extra
    assert e["axes"] == [0.25, -0.5, 0, 0, 0, 0, 0, 0]
    assert len(e["buttons"]) == 11 and e["buttons"][4] == 1
    assert e["deadman"] and e["enabled"] and not e["turbo"] and not e["recording"]
    assert e["input_age_s"] == 0.0 and e["device_lost"] is False



def test_mapping_checked_against_device(pad, clock):
    pad.num_axes, pad.num_buttons, pad.name = 2, 4, "tiny"
    with pytest.raises(MappingError, match="deadman button 4 does not exist on tiny"):
        TeleopSource(pad, XBOX, clock=clock)


def test_bad_timeouts(pad, clock):
    with pytest.raises(ValueError):
        TeleopSource(pad, XBOX, clock=clock, input_timeout_s=0)
    with pytest.raises(ValueError):
        TeleopSource(pad, XBOX, clock=clock, event_timeout_s=-1)


# --- the same rules through the real js backend reading a FIFO ------------------------------


def test_js_fifo_init_release_and_unplug(js_script, clock, tick):
    dev = js_script.open(clock)
    js_script.init_state(axes=(0.0, -1.0) + (0.0,) * 6,
                         buttons=(0, 0, 0, 0, 1) + (0,) * 6)    # deadman + stick held at open
    src = TeleopSource(dev, XBOX, clock=clock)
    src.start((1.0, 0.0, 0.0), clock.now())
    a = step(src, clock, tick, 3)
    assert a.linear_mps == 0.0 and a.extra["deadman"]         # held at open does not arm
    js_script.button(4, False)
    js_script.button(4, True)
    a = step(src, clock, tick)
    assert a.linear_mps == pytest.approx(0.5)
    a = step(src, clock, tick, 60)                             # 2 s silent: still driving
    assert a.linear_mps == pytest.approx(0.5)
    js_script.axis(1, -0.55)
    assert step(src, clock, tick).linear_mps == pytest.approx(0.5 * (0.55 - 0.1) / 0.9, abs=1e-4)
    js_script.button(4, False)
    assert step(src, clock, tick).linear_mps == 0.0            # release: the next tick
    js_script.button(4, True)
    assert step(src, clock, tick).linear_mps > 0
    js_script.unplug()
    a = step(src, clock, tick)
    assert (a.linear_mps, a.done, a.extra["device_lost"]) == (0.0, None, True)
    assert step(src, clock, tick).done == "device_lost"
    src.close()


def test_zero_reason(pad, clock, tick):
    src = make(pad, clock)
    assert step(src, clock, tick).extra["zero_reason"] == "deadman_released"
    pad.button(4, True, init=True)
    assert step(src, clock, tick).extra["zero_reason"] == "not_armed"
    pad.button(4, False).button(4, True)
    assert step(src, clock, tick).extra["zero_reason"] is None
    pad.hang()
    assert step(src, clock, tick, 10).extra["zero_reason"] == "stale_input"
    pad.lose()
    assert step(src, clock, tick).extra["zero_reason"] == "device_lost"
