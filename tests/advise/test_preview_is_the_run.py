"""The policy an advisor previews is the policy that drove the robot (issue 27).

Before, the advising core tuned Sigma^-1 its own way (unbounded, on all of D) and built its
policy with the stop-out-of-support rule, so "policy there" in a preview disagreed with the
action the run had recorded at the same point (w -0.253 vs -0.715 rad/s on the issue's
reproduction). Both now come from aopi_hw.learning.derive.
"""

from __future__ import annotations

import numpy as np
import pytest

from aopi_hw.advise.core import Advising, Selection
from aopi_hw.cli import main
from aopi_hw.learning.derive import derive_policy
from aopi_hw.store.dataset import Dataset


@pytest.fixture(scope="module")
def taught_and_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("preview") / "D.db"
    assert main(["teach", "--sim", "--synthetic", "--demos", "9", "--seed", "1",
                 "--dataset", str(path)]) == 0
    assert main(["run", "--sim", "--goal", "2.0,-1.5,-0.8", "--dataset", str(path)]) == 0
    return path


def test_policy_there_is_the_action_the_run_recorded(taught_and_run):
    with Dataset.open(taught_and_run, create=False) as ds:
        advising = Advising(ds)
        ex = advising.load()
        n = len(ex.segment.actions)
        sel = Selection(0, n)
        # no_turning keeps the observations: "policy there" is asked at the executed points
        pv = advising.preview(ex, 1, None, sel)
        np.testing.assert_array_equal(pv.after_observations, pv.before_observations)
        assert pv.policy_now is not None
        moving = np.abs(pv.before_actions).max(axis=1) > 0   # the stop at the end is the rule's
        assert moving.sum() > 100
        np.testing.assert_allclose(pv.policy_now[moving], pv.before_actions[moving], atol=1e-5)
        # the point (130) in particular, and the same Sigma^-1 as the derivation's
        np.testing.assert_allclose(pv.policy_now[130], pv.before_actions[130], atol=1e-5)
        np.testing.assert_array_equal(pv.sigma_inv, derive_policy(ds).policy.sigma_inv)
