"""A recording process for the SIGKILL tests (run as a script, not collected by pytest).

    python recorder_probe.py record DB SEED     # synthetic demonstrations on the emulator
    python recorder_probe.py advice DB RUN N    # N pieces of advice on run RUN (segments k:end)

It prints one line per committed transaction on stdout, *after* the commit returned:
``tick RUN IDX`` or ``advice ID N_POINTS``; the parent kills it with SIGKILL at a seeded
random moment and checks the file holds everything reported. Lockstep simulation makes a
seed's run bit-for-bit repeatable, so the stored points must also equal a clean reference
run's points, row for row.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402

from aopi_hw.store.dataset import Dataset  # noqa: E402

GOALS = ((1.5, -0.8, -0.5), (1.0, 0.6, 0.7))


class _ReportingRecorder:
    def __init__(self, inner, out):
        self.inner, self.out = inner, out
        self.run_id = inner.run_id

    def append(self, *a, **k):
        idx = self.inner.append(*a, **k)           # committed when this returns
        self.out.write(f"tick {self.run_id} {idx}\n")
        self.out.flush()
        return idx

    def finish(self, status="complete", **end):
        self.inner.finish(status, **end)
        self.out.write(f"finish {self.run_id} {status}\n")
        self.out.flush()


class ReportingDataset:
    """The real dataset; each committed tick is reported on ``out``."""

    def __init__(self, ds, out):
        self.ds, self.out = ds, out

    def begin_run(self, *a, **k):
        return _ReportingRecorder(self.ds.begin_run(*a, **k), self.out)


def record(db: str, seed: int) -> None:
    from aopi_hw.cli.teach import TEACH_RULES
    from aopi_hw.control.episode import run_episode
    from aopi_hw.control.session import open_sim
    from aopi_hw.control.sources import SyntheticTeacher

    with Dataset.open(db) as ds:
        rds = ReportingDataset(ds, sys.stdout)
        for i, goal in enumerate(GOALS):
            with open_sim(seed=seed + i) as s:
                teacher = SyntheticTeacher(seed=seed + i, pose_provider=s.ground_truth)
                # commit_every=1: a robot's per-tick commits (lockstep would batch them)
                run_episode(s, teacher, goal, dataset=rds, teacher="synthetic",
                            rules=TEACH_RULES, meta={"seed": seed, "index": i}, commit_every=1)


def advice(db: str, run_id: int, n: int) -> None:
    from aopi_hw.learning.operators import Segment

    with Dataset.open(db, create=False) as ds:
        info = ds.run(run_id)
        pts = ds.points(run_id)
        m = info.n_points
        for k in range(n):
            start = k % (m - 1)  # a new segment each time: the same advice twice is refused
            out = Segment(pts.observations[start:], pts.actions[start:] * 1.1, pts.poses[start:],
                          np.array(info.goal), pts.t_s[start:])
            aid = ds.add_advice(run_id, 7, "ac", start, m, out, "probe")
            sys.stdout.write(f"advice {aid} {m - start}\n")
            sys.stdout.flush()


if __name__ == "__main__":
    mode = sys.argv[1]
    if mode == "record":
        record(sys.argv[2], int(sys.argv[3]))
    elif mode == "advice":
        advice(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
    else:
        raise SystemExit(f"unknown mode {mode!r}")
