"""Benchmark opening a dataset: the open-time ``quick_check`` and its budget (wall-clock; JSON).

Builds datasets of recorded-like runs (10 min of 30 Hz ticks each, 18,000 points with an
``extra`` record per tick as ``run_episode`` stores it) of 1, 6 and 60 runs, then measures:

- ``Dataset.open(path, mode="r")`` (header read, ``quick_check``, close): best of 3;
- ``PRAGMA quick_check`` alone and its throughput (MB/s, the file in the page cache);
- the file size a check within :data:`aopi_hw.store.files.CHECK_BUDGET_S` covers at that
  throughput (larger files are checked in part, with a warning);
- ``aopi salvage`` of the largest file with one damaged page.

Usage: ``python -m tools.bench_dataset_check [--quick] [--out FILE]`` (``--quick``: 1 and 6
runs only). The docs/reliability.md figures come from the full run.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sqlite3
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from aopi_hw.store.dataset import Dataset
from aopi_hw.store.files import CHECK_BUDGET_S
from aopi_hw.store.salvage import salvage
from tools.benchio import emit

POINTS_PER_RUN = 18_000  # 10 min at 30 Hz


def build(path: Path, n_runs: int) -> None:
    extra = {"late_ms": 0.123, "missed": 0, "safety": None, "stale": False,
             "true_pose": [0.123456, -0.654321, 0.5]}
    with Dataset.open(path, mode="c") as ds:
        for _ in range(n_runs):
            rec = ds.begin_run("demonstration", "synthetic", (2.0, -1.0, 0.5), (0, 0, 0), "rmp200")
            rec.append_many([(i / 30, (4.0 - i * 1e-4, 0.1, -0.2), (0.3, 0.01), (i * 1e-4, 0, 0),
                              (0.3, 0.01), (0.29, 0.01), extra) for i in range(POINTS_PER_RUN)])
            rec.finish("complete")


def best_of(fn: Any, n: int = 3) -> float:
    best = math.inf
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def measure(path: Path) -> dict[str, Any]:
    size = path.stat().st_size

    def check() -> None:
        con = sqlite3.connect(path.resolve().as_uri() + "?mode=ro", uri=True)
        try:
            assert con.execute("PRAGMA quick_check").fetchone()[0] == "ok"
        finally:
            con.close()

    check_s = best_of(check)
    open_s = best_of(lambda: Dataset.open(path, mode="r").close())
    return {"bytes": size, "mb": round(size / 1e6, 1), "quick_check_s": round(check_s, 4),
            "open_read_only_s": round(open_s, 4),
            "throughput_mb_per_s": round(size / 1e6 / check_s, 1)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1 and 6 runs only")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    sizes = (1, 6) if args.quick else (1, 6, 60)
    result: dict[str, Any] = {"benchmark": "dataset_check", "python": platform.python_version(),
                              "sqlite": sqlite3.sqlite_version, "machine": platform.machine(),
                              "cpus": os.cpu_count(), "check_budget_s": CHECK_BUDGET_S,
                              "points_per_run": POINTS_PER_RUN, "datasets": []}
    with tempfile.TemporaryDirectory(prefix="bench-dscheck-") as d:
        for n in sizes:
            path = Path(d) / f"runs{n}.db"
            t0 = time.perf_counter()
            build(path, n)
            row = {"runs": n, "points": n * POINTS_PER_RUN, "hours_at_30hz": round(n / 6, 2),
                   "build_s": round(time.perf_counter() - t0, 2), **measure(path)}
            result["datasets"].append(row)
        largest = result["datasets"][-1]
        result["mb_checked_within_budget"] = round(largest["throughput_mb_per_s"] * CHECK_BUDGET_S)
        path = Path(d) / f"runs{sizes[-1]}.db"
        data = bytearray(path.read_bytes())
        page = int.from_bytes(data[16:18], "big")
        mid = (len(data) // page) // 2
        data[page * mid] = 0xFF
        bad = Path(d) / "damaged.db"
        bad.write_bytes(bytes(data))
        t0 = time.perf_counter()
        rep = salvage(bad, Path(d) / "saved.db")
        result["salvage"] = {"s": round(time.perf_counter() - t0, 2),
                             "copied_points": rep.copied["points"],
                             "of_points": largest["points"], "gaps": rep.gaps["points"]}
    emit(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
