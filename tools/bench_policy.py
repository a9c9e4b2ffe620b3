"""Benchmark the LWL policy and its cross-validation (wall-clock; JSON out).

Data: synthetic demonstrations like the paper's (runs of 100 points at 30 Hz from the origin
towards goals drawn within PAPER_GOAL_BOUNDS, a smooth proportional teacher). Bandwidths are
tuned by leave-one-execution-out CV at N = 3,000; for larger N they are narrowed at the
standard kernel-regression rate (bandwidth ~ N**(-1/7), so sigma_inv ~ N**(2/7)), which is
what re-tuning on more data of the same kind does.

Measures per-query latency of ``LWLPolicy.predict`` (single query) for N = 900, 3,000,
30,000, 300,000 with method "brute" and "tree", of consecutive queries along runs through
``LWLPolicy.along_trajectory`` (the control loop's path, ``trajectory_us``), the time of one
CV evaluation and of a whole tuning at N = 3,000.

Usage: ``python -m tools.bench_policy [--quick] [--out FILE] [--strict]`` (``--strict``: exit 1
when a target is missed; timings on a shared machine are noisy, so it is off by default).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from typing import Any

import numpy as np
import scipy

from aopi_hw.learning.observation import PAPER_GOAL_BOUNDS, sample_goals
from aopi_hw.learning.policy import LWLPolicy
from aopi_hw.learning.tuning import cv_error, tune_sigma_inv
from rmp_can.angles import wrap_array
from tools.benchio import emit

TICK_S = 1.0 / 30.0
POINTS_PER_RUN = 100
TARGET_US_AT_3000 = 50.0
TARGET_TREE_SPEEDUP_AT_300000 = 10.0
TARGET_CV_S_AT_3000 = 2.0


def synthetic_demonstrations(rng: np.random.Generator,
                             n_points: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Z, A, groups) of ceil(n_points / 100) runs, truncated to n_points."""
    n_runs = math.ceil(n_points / POINTS_PER_RUN)
    goals = sample_goals(rng, n_runs, PAPER_GOAL_BOUNDS)
    pose = np.zeros((n_runs, 3))
    gains = rng.uniform(0.8, 1.2, size=(n_runs, 2))  # teachers are not perfectly consistent
    zs, acts = [], []
    for _ in range(POINTS_PER_RUN):
        # observe() per run, vectorised over runs (each run has its own goal)
        xv, yv = goals[:, 0] - pose[:, 0], goals[:, 1] - pose[:, 1]
        z = np.column_stack([xv * xv + yv * yv, wrap_array(np.arctan2(yv, xv) - pose[:, 2]),
                             wrap_array(goals[:, 2] - pose[:, 2])])
        dist = np.sqrt(z[:, 0])
        v = np.clip(0.5 * gains[:, 0] * dist, 0.0, 0.8) * np.cos(z[:, 1]).clip(0.0)
        near = dist < 0.3
        w = np.clip(np.where(near, 1.0 * z[:, 2], 1.5 * gains[:, 1] * z[:, 1] + 0.2 * z[:, 2]),
                    -1.2, 1.2)
        zs.append(z)
        acts.append(np.column_stack([v, w]))
        pose = pose + TICK_S * np.column_stack([v * np.cos(pose[:, 2]), v * np.sin(pose[:, 2]), w])
    Z = np.stack(zs, axis=1).reshape(-1, 3)[:n_points]
    A = np.stack(acts, axis=1).reshape(-1, 2)[:n_points]
    groups = np.repeat(np.arange(n_runs), POINTS_PER_RUN)[:n_points]
    return Z, A, groups


def time_queries(policy: LWLPolicy, queries: np.ndarray, repeats: int) -> float:
    """Seconds per ``predict`` call: the best of ``repeats`` passes over ``queries``
    (the minimum filters out other processes sharing the machine, as ``timeit`` does)."""
    policy.predict(queries[0])  # warm-up
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for q in queries:
            policy.predict(q)
        best = min(best, (time.perf_counter() - t0) / len(queries))
    return best


def time_trajectories(policy: LWLPolicy, queries: np.ndarray, repeats: int) -> float:
    """Seconds per query through :meth:`LWLPolicy.along_trajectory`, one session per run of
    ``POINTS_PER_RUN`` consecutive queries (as the control loop asks along an execution),
    session set-up included."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for start in range(0, len(queries), POINTS_PER_RUN):
            tq = policy.along_trajectory()
            for q in queries[start:start + POINTS_PER_RUN]:
                tq.predict_flagged(q)
        best = min(best, (time.perf_counter() - t0) / len(queries))
    return best


def run(quick: bool, seed: int = 0) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    z3, a3, g3 = synthetic_demonstrations(rng, 3000)

    t0 = time.perf_counter()
    tuned = tune_sigma_inv(z3, a3, g3, scheme="loeo")
    tune_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    e = cv_error(z3, a3, tuned.sigma_inv, g3, scheme="loeo")
    cv_eval_s = time.perf_counter() - t0
    cv = {
        "n": 3000,
        "scheme": "loeo",
        "tune_s": tune_s,
        "n_evals": tuned.n_evals,
        "one_evaluation_s": cv_eval_s,
        "sigma_inv": tuned.sigma_inv.tolist(),
        "cv_error": e,
    }

    sizes = (900, 3000, 30000, 300000)
    n_queries = ({900: 400, 3000: 400, 30000: 200, 300000: 60} if not quick
                 else {900: 100, 3000: 100, 30000: 40, 300000: 10})
    repeats = 2 if quick else 5
    predict = []
    for n in sizes:
        z, a, _ = synthetic_demonstrations(np.random.default_rng(seed + n), n)
        s = tuned.sigma_inv * (n / 3000.0) ** (2.0 / 7.0)
        qz, _, _ = synthetic_demonstrations(np.random.default_rng(seed + n + 1), n_queries[n])
        qz = qz + np.random.default_rng(seed + 2).normal(0.0, 0.01, qz.shape)
        row: dict[str, Any] = {"n": n, "sigma_inv": s.tolist(), "queries": len(qz)}
        for method in ("brute", "tree"):
            t_build = time.perf_counter()
            pol = LWLPolicy(z, a, s, method=method)
            row[f"{method}_build_s"] = time.perf_counter() - t_build
            row[f"{method}_us"] = 1e6 * time_queries(pol, qz, repeats)
            if method == "tree":
                infos = [pol.predict_with_info(q) for q in qz[:20]]
                row["tree_mean_points_evaluated"] = float(np.mean([i.n_evaluated for i in infos]))
                row["out_of_support_fraction"] = float(np.mean([i.out_of_support for i in infos]))
                # consecutive queries of one run from a cached neighbourhood (the loop's path)
                row["trajectory_us"] = 1e6 * time_trajectories(pol, qz, repeats)
        row["tree_speedup"] = row["brute_us"] / row["tree_us"]
        predict.append(row)

    by_n = {r["n"]: r for r in predict}
    best_3000 = min(by_n[3000]["brute_us"], by_n[3000]["tree_us"])
    targets = {
        "predict_us_at_3000": {"value": best_3000, "target": TARGET_US_AT_3000,
                               "ok": best_3000 <= TARGET_US_AT_3000},
        "tree_speedup_at_300000": {
            "value": by_n[300000]["tree_speedup"],
            "target": TARGET_TREE_SPEEDUP_AT_300000,
            "ok": by_n[300000]["tree_speedup"] >= TARGET_TREE_SPEEDUP_AT_300000,
        },
        "cv_tune_s_at_3000": {"value": tune_s, "target": TARGET_CV_S_AT_3000,
                              "ok": tune_s <= TARGET_CV_S_AT_3000},
    }
    return {
        "benchmark": "bench_policy",
        "quick": quick,
        "environment": {
            "python": sys.version.split()[0],
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
        },
        "cv": cv,
        "predict": predict,
        "targets": targets,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", help="write the JSON result to this file")
    parser.add_argument("--quick", action="store_true", help="fewer queries (a short run)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--strict", action="store_true", help="exit 1 if a target is missed")
    args = parser.parse_args(argv)
    result = run(args.quick, args.seed)
    emit(result, args.out)
    missed = [name for name, t in result["targets"].items() if not t["ok"]]
    if missed:
        print(f"targets missed: {', '.join(missed)}", file=sys.stderr)
    return 1 if (missed and args.strict) else 0


if __name__ == "__main__":
    raise SystemExit(main())
