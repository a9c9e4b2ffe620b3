"""Episodes record what the paper records: demonstrations store the encoder-measured
action, executions the policy's action; discard/abort end the run accordingly."""

import numpy as np
import pytest

from aopi_hw.control.episode import run_episode
from aopi_hw.control.loop import SourceAction, TerminationRules
from aopi_hw.control.session import Session
from aopi_hw.control.sources import SyntheticTeacher
from aopi_hw.store.dataset import Dataset

RULES = TerminationRules(timeout_s=40, stopped_ticks=15, start_grace_s=2.0)


class Ending:
    name, kind = "human", "demonstration"

    def __init__(self, done_at, done):
        self.done_at, self.done = done_at, done

    def start(self, goal, t):
        pass

    def act(self, tick):
        return SourceAction(0.3, 0.1, done=self.done if tick.index == self.done_at else None)


@pytest.fixture
def session(driver, clock):
    return Session(driver, clock, "rmp200", simulated=True, lockstep=True)


def test_demonstration_records_encoder_action(tmp_path, session):
    with Dataset.open(tmp_path / "d.db") as ds:
        ep = run_episode(session, SyntheticTeacher(seed=1), (1.5, -1.0, -0.5), dataset=ds,
                         teacher="synthetic", rules=RULES)
        assert ep.status == "complete" and ep.success
        pts = ds.points(ep.run_id)
        assert len(pts.idx) == ep.result.ticks
        np.testing.assert_allclose(pts.actions, pts.measured)
        assert not np.allclose(pts.actions, pts.commanded)  # lag: encoders are not the command
        z, a, g = ds.training_set()
        assert len(z) == ep.result.ticks and set(g.tolist()) == {ep.run_id}
        # observations are of the odometry pose against the goal
        from aopi_hw.learning.observation import observe_batch
        np.testing.assert_allclose(pts.observations, observe_batch(pts.poses, (1.5, -1.0, -0.5)))


def test_execution_records_policy_action(tmp_path, session):
    class Pol:
        name, kind = "policy", "execution"

        def start(self, g, t):
            pass

        def act(self, tick):
            return SourceAction(0.2, -0.1, done="enough" if tick.index == 30 else None)
    with Dataset.open(tmp_path / "d.db") as ds:
        ep = run_episode(session, Pol(), (1, 0, 0), dataset=ds, teacher="policy", rules=RULES)
        pts = ds.points(ep.run_id)
        assert np.all(pts.actions == [0.2, -0.1]) and ds.run(ep.run_id).kind == "execution"
        assert len(ds.training_set()[0]) == 0  # executions are not in D until advised


@pytest.mark.parametrize("done,status", [("save", "complete"), ("discard", "discarded"),
                                         ("abort", "aborted")])
def test_episode_control(tmp_path, session, done, status):
    with Dataset.open(tmp_path / "d.db") as ds:
        ep = run_episode(session, Ending(20, done), (1, 0, 0), dataset=ds, teacher="human", rules=RULES)
        assert ep.status == status and ds.run(ep.run_id).status == status
        assert ds.run(ep.run_id).n_points == 21
        assert len(ds.training_set()[0]) == (21 if status == "complete" else 0)
