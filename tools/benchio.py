"""What the benchmarks share: the bench policy, and their last step (print the JSON result and
write it to ``--out``)."""

from __future__ import annotations

import json
import os
from typing import Any


def emit(result: dict[str, Any], out: str | None) -> None:
    """Print (and write to ``out``) a benchmark's JSON."""
    text = json.dumps(result, indent=2)
    print(text)
    if out:
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        with open(out, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")


def make_policy(n: int = 3000, seed: int = 0, fallback: str = "zero") -> Any:
    """An LWL policy of ``n`` points around a bench goal (tools/bench_loop.py and
    tools/bench_emulator.py)."""
    import numpy as np

    from aopi_hw.learning.observation import observe_batch, sample_goals
    from aopi_hw.learning.policy import LWLPolicy
    rng = np.random.default_rng(seed)
    goal = sample_goals(rng, 1)[0]
    poses = np.column_stack([rng.uniform(-0.5, 4.5, n), rng.uniform(-4, 0.2, n),
                             rng.uniform(-np.pi, np.pi, n)])
    z = observe_batch(poses, goal)
    a = np.column_stack([np.clip(0.3 * np.sqrt(z[:, 0]), 0, 0.5), np.clip(z[:, 1], -1, 1)])
    return LWLPolicy(z, a, np.array([0.3, 4.0, 1.0]), fallback=fallback)  # type: ignore[arg-type]
