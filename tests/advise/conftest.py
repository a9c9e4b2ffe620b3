"""Small datasets for the advising tests, built directly with the Dataset API."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from aopi_hw.learning.observation import observe_batch
from aopi_hw.store.dataset import Dataset

GOAL = (2.0, -1.0, -0.5)
SIGMA_INV = (1.0, 2.0, 2.0)
N_EXEC = 40


def exec_actions(n: int = N_EXEC) -> np.ndarray:
    """The execution's known actions: v = 0.2 + 0.01 k m/s, w = -0.1 rad/s."""
    k = np.arange(n)
    return np.column_stack([0.2 + 0.01 * k, np.full(n, -0.1)])


def _record(ds: Dataset, kind: str, teacher: str, poses: np.ndarray, actions: np.ndarray) -> int:
    rec = ds.begin_run(kind, teacher, GOAL, poses[0], "rmp200")
    z = observe_batch(poses, GOAL)
    rec.append_many([(k / 30.0, z[k], actions[k], poses[k]) for k in range(len(poses))])
    rec.finish("complete")
    return rec.run_id


def build(path: Path) -> dict[str, int]:
    """Two demonstrations and one execution (40 points, actions from :func:`exec_actions`)."""
    with Dataset.open(path) as ds:
        ids = {}
        for j, bend in enumerate((0.2, -0.3)):
            s = np.linspace(0.0, 1.0, 30)
            poses = np.column_stack([2.0 * s, -1.0 * s + bend * np.sin(np.pi * s), -0.5 * s])
            acts = np.column_stack([0.4 - 0.3 * s, -0.2 + 0.1 * s])
            ids[f"demo{j}"] = _record(ds, "demonstration", "synthetic", poses, acts)
        s = np.linspace(0.0, 1.0, N_EXEC)
        poses = np.column_stack([1.6 * s, -0.6 * s - 0.3 * np.sin(np.pi * s), -0.2 - 0.4 * s])
        ids["exec"] = _record(ds, "execution", "policy", poses, exec_actions())
    return ids


def file_hash(path: Path) -> str:
    """Hash of the database file and its WAL (what 'nothing changed' means)."""
    h = hashlib.sha256()
    for p in (path, Path(str(path) + "-wal")):
        if p.exists():
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture
def dataset_path(tmp_path: Path) -> Path:
    p = tmp_path / "D.db"
    build(p)
    return p


@pytest.fixture
def run_ids(dataset_path: Path) -> dict[str, int]:
    with Dataset.open(dataset_path, create=False) as ds:
        runs = ds.runs()
    return {"demo0": runs[0].id, "demo1": runs[1].id, "exec": runs[2].id}


@pytest.fixture
def h():
    """Helpers and constants for the tests (import-mode=importlib: no importing conftest)."""
    import types

    return types.SimpleNamespace(GOAL=GOAL, SIGMA_INV=SIGMA_INV, N_EXEC=N_EXEC, exec_actions=exec_actions,
                                 file_hash=file_hash, build=build)
