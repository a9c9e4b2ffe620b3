"""No recorded work is lost: the recording process killed with SIGKILL at 20 seeded random
moments of a run; each time the file passes ``PRAGMA integrity_check``, holds every tick the
process reported committed before it died, and those points equal, row for row, the points
of a clean reference run of the same seed (lockstep runs are bit-for-bit repeatable). An
advice commit is all or nothing, whether the store is killed in a loop of large commits or
the advising command (``aopi advise`` scripted) is killed mid-commit."""

from __future__ import annotations

import signal
import sqlite3
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from aopi_hw.store.dataset import Dataset

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
PROBE = str(HERE / "recorder_probe.py")
SEED = 5
KILLS = 20
POINT_COLS = "run_id, idx, t_s, z0, z1, z2, v_mps, w_radps, x_m, y_m, theta_rad, " \
             "cmd_v_mps, cmd_w_radps, meas_v_mps, meas_w_radps, extra_json"


def _points(db: Path) -> list[tuple]:
    con = sqlite3.connect(db)
    try:
        return con.execute(f"SELECT {POINT_COLS} FROM points ORDER BY run_id, idx").fetchall()
    finally:
        con.close()


def _integrity(db: Path) -> str:
    con = sqlite3.connect(db)
    try:
        return con.execute("PRAGMA integrity_check").fetchone()[0]
    finally:
        con.close()


def _kill_after(cmd: list[str], lines_before_kill: int, jitter_s: float,
                what: str = "tick") -> tuple[list[str], int]:
    """Run ``cmd``, SIGKILL it once it reported ``lines_before_kill`` lines of ``what``
    (plus ``jitter_s``); return every line it reported (all committed) and its return code."""
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                         cwd=str(ROOT))
    lines: list[str] = []
    seen = 0
    assert p.stdout is not None
    for line in p.stdout:
        lines.append(line.strip())
        if line.startswith(what):
            seen += 1
            if seen >= lines_before_kill:
                time.sleep(jitter_s)
                p.send_signal(signal.SIGKILL)
                break
    lines += [ln.strip() for ln in p.stdout.read().splitlines()]  # written before it died
    p.stdout.close()
    return lines, p.wait(10)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    db = tmp_path_factory.mktemp("ref") / "ref.db"
    out = subprocess.run([sys.executable, PROBE, "record", str(db), str(SEED)],
                         capture_output=True, text=True, check=True, cwd=str(ROOT))
    ticks = [ln for ln in out.stdout.splitlines() if ln.startswith("tick")]
    return _points(db), len(ticks)


def test_recording_killed_at_20_random_moments_loses_nothing(tmp_path, reference):
    ref_points, n_ticks = reference
    assert n_ticks > 200
    rng = np.random.default_rng(20240610)
    plan = [(int(rng.integers(1, n_ticks)), float(rng.uniform(0, 0.003))) for _ in range(KILLS)]

    def one(k: int) -> tuple[int, int, int]:
        at, jitter = plan[k]
        db = tmp_path / f"kill{k}.db"
        lines, rc = _kill_after([sys.executable, PROBE, "record", str(db), str(SEED)], at, jitter)
        assert rc == -signal.SIGKILL, (k, rc)
        committed = {(int(a), int(b)) for _, a, b in (ln.split() for ln in lines
                                                        if ln.startswith("tick"))}
        assert _integrity(db) == "ok", k
        stored = _points(db)
        keys = {(r[0], r[1]) for r in stored}
        missing = committed - keys
        assert not missing, f"kill {k}: committed ticks lost: {sorted(missing)[:5]}"
        # no partial or foreign rows: the stored points are the reference run's, in order
        assert stored == ref_points[:len(stored)], f"kill {k}: stored points differ"
        # the file opens again; the first write closes the dead recorder's run as interrupted
        with Dataset.open(db) as ds:
            recording = [r.id for r in ds.runs(status="recording")]
            ds.begin_run("execution", "policy", (0, 0, 0), (0, 0, 0), "rmp200").finish("aborted")
            assert all(ds.run(i).status == "interrupted" for i in recording)
            assert ds.runs(status="recording") == []
            assert ds.integrity_check() == "ok"
        return at, len(committed), len(stored)

    with ThreadPoolExecutor(max_workers=4) as pool:
        results = list(pool.map(one, range(KILLS)))
    assert len(results) == KILLS
    # the kills really were spread over the run
    assert min(r[1] for r in results) < n_ticks * 0.3 < n_ticks * 0.7 < max(r[1] for r in results)


def _execution_db(path: Path, n: int = 4000) -> int:
    with Dataset.open(path) as ds:
        rec = ds.begin_run("execution", "policy", (2.0, -1.0, 0.0), (0, 0, 0), "rmp200")
        t = np.arange(n) / 30.0
        rec.append_many([(t[i], (2.0 - i * 1e-3, -1.0, 0.0), (0.3, 0.05), (i * 1e-3, 0, 0),
                          (0.3, 0.05), (0.3, 0.05), {"safety": None, "stale": False})
                         for i in range(n)])
        rec.finish("complete")
        return rec.run_id


def _check_advice_all_or_nothing(db: Path, reported: set[int]) -> int:
    assert _integrity(db) == "ok"
    con = sqlite3.connect(db)
    try:
        rows = con.execute("SELECT a.id, a.seg_end - a.seg_start, count(q.idx) FROM advice a "
                           "LEFT JOIN advice_points q ON q.advice_id = a.id GROUP BY a.id").fetchall()
        orphans = con.execute("SELECT count(*) FROM advice_points WHERE advice_id NOT IN "
                              "(SELECT id FROM advice)").fetchone()[0]
    finally:
        con.close()
    assert orphans == 0
    for aid, want, got in rows:
        assert want == got, f"advice {aid}: {got} of {want} points stored"
    assert reported <= {r[0] for r in rows}
    return len(rows)


def test_advice_commit_is_all_or_nothing_under_sigkill(tmp_path):
    rng = np.random.default_rng(7)
    for k in range(6):
        db = tmp_path / f"adv{k}.db"
        run_id = _execution_db(db)
        lines, rc = _kill_after([sys.executable, PROBE, "advice", str(db), str(run_id), "1000"],
                                int(rng.integers(1, 6)), float(rng.uniform(0, 0.05)), "advice")
        assert rc == -signal.SIGKILL
        reported = {int(ln.split()[1]) for ln in lines if ln.startswith("advice")}
        assert _check_advice_all_or_nothing(db, reported) >= len(reported)


def test_advising_command_killed_mid_commit(tmp_path):
    """``aopi advise`` (scripted; the same code path as the app's commit) SIGKILLed at
    random moments of its life: the advice is in the file with all its points, or absent."""
    db = tmp_path / "app.db"
    run_id = _execution_db(db, n=6000)
    def exe(start: int) -> list[str]:  # a new segment each time: repeated advice is refused
        return [sys.executable, "-m", "aopi_hw.cli", "advise", "--dataset", str(db), "--run",
                str(run_id), "--op", "7", "--param", "ac", "--segment", f"{start}:6000",
                "--advisor", "k"]
    t0 = time.perf_counter()
    subprocess.run(exe(0), check=True, capture_output=True, cwd=str(ROOT))
    full_s = time.perf_counter() - t0
    rng = np.random.default_rng(11)
    outcomes = set()
    for k in range(5):
        before = _check_advice_all_or_nothing(db, set())
        p = subprocess.Popen(exe(k + 1), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             cwd=str(ROOT))
        time.sleep(float(rng.uniform(0.5, 1.0)) * full_s)
        p.send_signal(signal.SIGKILL)
        p.wait(10)
        after = _check_advice_all_or_nothing(db, set())
        assert after in (before, before + 1)
        outcomes.add(after - before)
    with Dataset.open(db, create=False) as ds:
        assert ds.integrity_check() == "ok"
