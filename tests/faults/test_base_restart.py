"""Regression: the RMP base restarting under a running driver (brown-out, emulator process
killed and started again) resets its servo-frame counter and its integrators to zero. The
driver must not read that as the robot having driven back to where it was switched on:
it says so in words and takes the restarted integrators as a new reference."""

import logging

from rmp_can.clock import FakeClock
from rmp_can.driver import RMPDriver
from rmp_can.link import make_link_pair
from virtual_rmp.node import VirtualRMP


def _drive(node, driver, clock, seconds, v=0.5):
    for _ in range(int(round(seconds / 0.01))):
        if driver.state.t_s is not None:
            driver.send_velocity(v, 0.0)
        node.step(clock.t + 0.01)
        clock.t = node.now_s
        driver.poll()


def test_base_restart_does_not_make_the_odometry_jump(caplog):
    near, far = make_link_pair("restart")
    clock = FakeClock(0.0)
    driver = RMPDriver(near, clock=clock)
    node = VirtualRMP(far, seed=1)
    _drive(node, driver, clock, 4.0)
    before = driver.state
    assert before.x_m > 1.0                 # it drove well over a metre
    node.close()                            # the base goes away (its port stays: same wire)
    clock.t += 0.5
    node2 = VirtualRMP(far, seed=2, t0_s=clock.t)  # ... and comes back: counters at zero
    with caplog.at_level(logging.WARNING, logger="rmp_can.driver"):
        _drive(node2, driver, clock, 2.0, v=0.0)
    after = driver.state
    assert driver.counters["counter_restarts"] == 1
    # the restarted robot stood still: the pose must stay where it was, not jump back
    assert abs(after.x_m - before.x_m) < 0.15, (before.x_m, after.x_m)
    assert any("restarted" in r.getMessage() for r in caplog.records)
    driver.close()
    node2.close()
    near.shutdown()
    far.shutdown()


def test_reordered_status_is_not_taken_for_a_restart():
    from virtual_rmp.faults import FaultConfig
    near, far = make_link_pair("reorder")
    clock = FakeClock(0.0)
    driver = RMPDriver(near, clock=clock)
    node = VirtualRMP(far, seed=1, faults=FaultConfig(reorder_fraction=0.3,
                                                      delay_s=0.05, delay_bursts=[(1.0, 1.0)]))
    _drive(node, driver, clock, 4.0)
    gt = node.ground_truth
    assert abs(driver.state.x_m - gt.x_m) < 0.05
    node.close()
    near.shutdown()
    far.shutdown()
