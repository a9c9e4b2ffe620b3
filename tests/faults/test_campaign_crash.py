"""A scenario that crashes is a failed scenario, never a silent pass (both rigs share
``Result.crashed``)."""

from __future__ import annotations

from tests.faultlab.lockstep import run_lockstep
from tests.faultlab.scenarios import LockstepSpec


def test_a_crashing_lockstep_scenario_fails_with_its_error():
    # an emulator fault option that does not exist: the rig raises before the run starts
    res = run_lockstep(LockstepSpec("broken", "no such fault", faults={"no_such_option": 1}))
    assert res.survived is False
    assert res.error is not None and res.error.startswith("TypeError")
    assert res.failures == [f"the scenario crashed: {res.error}"]
