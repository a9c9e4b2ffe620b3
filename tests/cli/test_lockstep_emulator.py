"""On the emulator (lockstep): the same seed gives the same run bit for bit, and the
synthetic teacher reaches most of 25 random goals within the paper's success tolerance."""

import numpy as np

from aopi_hw.cli.teach import TEACH_RULES
from aopi_hw.control.episode import run_episode
from aopi_hw.control.session import open_sim
from aopi_hw.control.sources import SyntheticTeacher
from aopi_hw.learning.observation import sample_goals
from aopi_hw.store.dataset import Dataset


def record(path, seed):
    with Dataset.open(path) as ds, open_sim(seed=seed) as s:
        ep = run_episode(s, SyntheticTeacher(seed=seed, pose_provider=s.ground_truth),
                         (2.5, -1.5, -0.7), dataset=ds, teacher="synthetic", rules=TEACH_RULES)
        return ds.points(ep.run_id), s.ground_truth()


def test_same_seed_bit_for_bit(tmp_path):
    a, gta = record(tmp_path / "a.db", 11)
    b, gtb = record(tmp_path / "b.db", 11)
    for field in ("t_s", "observations", "actions", "poses", "commanded", "measured"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    assert a.extra == b.extra and gta == gtb
    c, _ = record(tmp_path / "c.db", 12)  # another seed: another (noisy) run
    assert len(c.t_s) != len(a.t_s) or not np.array_equal(c.actions, a.actions)


def test_synthetic_teacher_reaches_most_of_25_random_goals():
    goals = sample_goals(np.random.default_rng(2024), 25)
    ok = 0
    for i, g in enumerate(goals):
        with open_sim(seed=100 + i) as s:
            ep = run_episode(s, SyntheticTeacher(seed=i, pose_provider=s.ground_truth), tuple(g),
                             rules=TEACH_RULES)
        ok += ep.success
    assert ok >= 20, ok
