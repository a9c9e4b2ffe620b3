"""The same bits on every CPU: digests of an emulator transcript, of one lockstep policy
execution and of one experiment seed's results.

``tools/check_determinism.py`` runs this folder under several OpenBLAS kernels and numpy and
glibc SIMD settings (``make test-determinism``); every digest must agree under all of them.
What can still differ, and why, is in docs/learning.md ("Determinism"). The fixtures build
their data from ``numpy.random`` and + - * / only (no sin/cos/exp of our own), so the inputs
are the same everywhere and the digests test the code under them.

When a digest changes: it changes only when the behaviour does (the emulator, the control
loop, the policy, the tuning or the protocol). Check that the change is the intended one,
regenerate the constant and say why in the commit.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from aopi_hw.control.episode import run_episode
from aopi_hw.control.sources import PolicySource
from aopi_hw.experiment.evaluation import EXECUTION_RULES, open_experiment_sim
from aopi_hw.experiment.protocol import LIMITS, ProtocolConfig, run_seed
from aopi_hw.learning.policy import LWLPolicy
from tests.virtual_rmp import test_vrmp_realism as realism
from tests.virtual_rmp.conftest import Host


def _sha(blob: str) -> str:
    return hashlib.sha256(blob.encode()).hexdigest()


def test_emulator_transcript() -> None:
    """The emulator's frames and ground truth for a fixed drive (the digest and its rules are
    tests/virtual_rmp/test_vrmp_realism.py's; this test only runs it in the determinism set).
    Changes with the emulator's behaviour."""
    made: list[Host] = []

    def host(**kw: Any) -> Host:
        made.append(Host(**kw))
        return made[-1]

    try:
        assert realism.transcript_digest(host, None) == realism.DEFAULT_DIGEST
    finally:
        for h in made:
            h.close()


def synthetic_policy(n_runs: int = 12, n_per: int = 80, seed: int = 26) -> LWLPolicy:
    """An LWL policy over a fixed synthetic dataset: runs of points along straight lines in
    z-space, the action a polynomial of z (arithmetic only, so the data are the same bits
    on every machine)."""
    rng = np.random.default_rng(seed)
    start = rng.uniform([0.5, -2.5, -2.5], [9.0, 2.5, 2.5], size=(n_runs, 3))
    step = rng.uniform(-1.0, 1.0, size=(n_runs, 3)) * [0.1, 0.03, 0.03]
    t = np.arange(n_per)[None, :, None]
    z = (start[:, None, :] - t * np.abs(step[:, None, :]) * [1.0, 0.0, 0.0]
         + t * step[:, None, :] * [0.0, 1.0, 1.0]).reshape(-1, 3)
    z[:, 0] = np.maximum(z[:, 0], 0.0)
    v = np.minimum(0.25 * z[:, 0], 0.6) * (1.0 - z[:, 1] * z[:, 1] / 8.0)
    w = np.clip(0.9 * z[:, 1] + 0.2 * z[:, 2], -1.0, 1.0)
    return LWLPolicy(z, np.column_stack([v, w]), [0.8, 6.0, 3.0])


#: One lockstep execution of :func:`synthetic_policy` on the experiment's emulator (seed
#: 2026, wheel slip and yaw drift) towards (2.0, 1.0, 0.5): every tick's time, observation,
#: pose, policy action, commanded and measured action, safety reason, and how the run ended.
#: Changes with the emulator, the driver, the control loop, the safety layer or the policy.
EXECUTION_DIGEST = "4569b214a496c465d29f7cfebf3dfff2a8b75c10bbed7dc72909b2486a0e5036"


def test_lockstep_policy_execution() -> None:
    ticks: list[list[Any]] = []

    def on_tick(r: Any) -> None:
        ticks.append([r.index, r.t_s, *r.observation.tolist(), *r.pose, *r.source_action,
                      *r.commanded, *r.measured, r.safety_reason, r.stale])

    with open_experiment_sim(2026) as session:
        ep = run_episode(session, PolicySource(synthetic_policy()), (2.0, 1.0, 0.5),
                         rules=EXECUTION_RULES, limits=LIMITS, on_tick=on_tick)
    record = {"ticks": ticks, "end": str(ep.result.end), "n": ep.result.ticks,
              "final_pose": list(ep.final_pose), "odometry_pose": list(ep.odometry_pose)}
    assert len(ticks) > 30
    digest = _sha(repr(record))
    assert digest == EXECUTION_DIGEST, digest


#: The smallest protocol: 2 demonstrations, 1 validation and 1 test goal, a budget of 2
#: practice executions (checkpoints at 0 and 2), the hybrid forking after 1 demonstration.
MICRO = ProtocolConfig(n_demos=2, n_test_goals=1, n_validation_goals=1, budget=2,
                       eval_every=2, hybrid_demos=1)
#: Seed 1's results under :data:`MICRO`: demonstrations, tuned Sigma^-1 and CV errors,
#: every checkpoint's validation and test executions, the advisor's reviews and advice.
#: Changes with anything the experiment runs (emulator, loop, teacher, tuning, policy,
#: advisor, operators, protocol).
SEED_DIGEST = "1c98e8110bb37b566f51420e65d0857887d34b1e4ded59cf6f5b692f91614508"


def test_experiment_seed(tmp_path: Path) -> None:
    res = run_seed(1, MICRO, tmp_path)
    assert set(res) == {"seed", "baseline", "advised", "teleoperation", "hybrid"}
    digest = _sha(json.dumps(res, sort_keys=True))
    assert digest == SEED_DIGEST, digest
