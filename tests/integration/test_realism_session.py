"""Realism through aopi_hw.control.session.open_sim (its **node_kwargs): the driver's odometry and
the ground truth part by the stated slip; without it they agree (lockstep and real time)."""

import pytest

from aopi_hw.control.session import open_sim
from virtual_rmp import Realism


def drive(sim, seconds, v=0.5):
    for _ in range(int(seconds * 30)):
        sim.driver.send_velocity(v, 0.0)
        sim.clock.sleep_until(sim.clock.now() + 1 / 30)
        state = sim.driver.poll()
    for _ in range(90):
        sim.driver.stop()
        sim.clock.sleep_until(sim.clock.now() + 1 / 30)
        state = sim.driver.poll()
    return state, sim.ground_truth()


def test_open_sim_passes_realism_to_the_emulator():
    with open_sim(seed=5, realism=Realism(slip_fraction=0.05)) as sim:
        assert sim.node.realism == Realism(slip_fraction=0.05)
        state, truth = drive(sim, 4.0)
    assert state.x_m > 1.8
    assert truth[0] / state.x_m == pytest.approx(0.95, abs=0.002)


def test_open_sim_default_odometry_is_the_truth():
    with open_sim(seed=5) as sim:
        assert sim.node.realism is None
        state, truth = drive(sim, 4.0)
    assert truth[0] == pytest.approx(state.x_m, abs=0.002)
