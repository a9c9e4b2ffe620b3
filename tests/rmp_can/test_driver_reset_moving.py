"""The integrator-reset decision (docs/protocol.md, pitfall 7) while the robot moves and
while the transport still holds frames from before the reset, on a fake clock."""

import can
import pytest

from rmp_can.clock import FakeClock
from rmp_can.driver import RMPDriver
from rmp_can.link import make_link_pair
from rmp_can.units import RMP200

KD = RMP200.displacement_counts_per_m
V = 0.5                                   # m/s, both wheels
STEP = round(V * 0.01 * KD)               # counts per 10 ms frame at V


@pytest.fixture
def rig(cycle):
    near, far = make_link_pair("reset")
    clock = FakeClock(10.0)
    driver = RMPDriver(near, clock=clock, owns_bus=True)

    def push(servo, counts, speed=V):
        for i, d in cycle(servo, fore_aft_counts=counts, left_counts=counts,
                          right_counts=counts, left_mps=speed, right_mps=speed):
            far.send(can.Message(arbitration_id=i, data=d, is_extended_id=False))

    yield driver, clock, push
    driver.close()
    far.shutdown()


def test_a_reset_while_driving_is_recognised(rig):
    driver, clock, push = rig
    push(1, 40_000)
    driver.poll()
    driver.reset_integrators()
    counts = 0
    for servo in range(2, 40):       # the RMP resets at once, then the wheels keep turning
        clock.advance(0.01)
        counts += STEP
        push(servo, counts)
        driver.poll()
    assert driver.integrator_reset_result == "hardware"
    assert driver.offsets.counts == [0, 0, 0, 0]


def test_travel_does_not_hide_a_reset_that_failed(rig):
    driver, clock, push = rig
    push(1, 40_000)
    driver.poll()
    driver.reset_integrators()
    counts = 40_000
    for servo in range(2, 40):       # the RMP ignores the reset and drives on from 40,000
        clock.advance(0.01)
        counts += STEP
        push(servo, counts)
        driver.poll()
    assert driver.integrator_reset_result == "software"
    offset = driver.offsets.counts[3]
    assert offset > 40_000            # the old value is taken as the software offset
    assert driver.poll().fore_aft_m == pytest.approx((counts - offset) / KD)


def test_frames_queued_before_the_reset_do_not_decide(rig):
    driver, clock, push = rig
    push(1, 40_000, speed=0.0)
    driver.poll()
    driver.reset_integrators()
    clock.advance(0.5)                # our settle time has passed...
    for servo in range(2, 12):        # ...but these 10 frames were made before the reset
        push(servo, 40_000, speed=0.0)
    driver.poll()
    assert driver.integrator_reset_pending
    for servo in range(12, 40):       # the RMP's own clock catches up, the reset shows
        push(servo, 0, speed=0.0)
        driver.poll()
    assert driver.integrator_reset_result == "hardware"
