"""``aopi experiment``: the paper's comparison on the emulated robot, over paired seeds.

    aopi experiment --quick                              # one seed, short budgets (a few minutes)
    aopi experiment --n-seeds 20 --jobs 2 --out out/experiment   # the pre-registered run
    aopi experiment --seeds 1,2,3 --budget 30 --json

Per seed: the baseline from 9 synthetic demonstrations, then three improvement strategies
(A-OPI advised, A-OPI hybrid, more teleoperation) with the same practice budget, checkpointed
on the same schedule on validation and test goals; the final policy of each is chosen on the
validation goals only (see docs/experiment.md). Success is strict (ended at rest inside the
bounds); the end-pose rule is reported beside it. Writes preregistration.json (seeds,
protocol and claims, *before* anything runs), results.json (every number), run.json,
report.md and fig5..fig8 PNGs into --out, and each strategy's dataset under --out/seedN/.

Seeds run in parallel with joblib (``--jobs``); any joblib backend works, e.g. a dask or
ray cluster through ``joblib.parallel_config(backend=...)`` around
:func:`aopi_hw.cli.experiment.execute`.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from aopi_hw.cli.common import emit_json
from aopi_hw.errors import AopiError
from rmp_can.cli.framework import int_range

#: --quick: one seed and short budgets, so ``make demo`` can show it in a few minutes.
QUICK: dict[str, int] = {"budget": 12, "eval_every": 6, "hybrid_demos": 4,
                         "n_validation_goals": 5}
#: Seeds of the default run (``--n-seeds`` N: 1..N), fixed before it is run.
DEFAULT_N_SEEDS = 20


def quick_description() -> str:
    """--quick's settings as docs/experiment.md states them (a test holds the two equal)."""
    return "`--quick` = 1 seed, " + ", ".join(f"{k}={v}" for k, v in QUICK.items())


def _seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--seeds wants comma-separated integers, got {text!r}") from None
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise argparse.ArgumentTypeError(
            f"--seeds wants distinct non-negative integers, got {text!r}")
    return seeds


def add_parser(sub: Any) -> None:
    from aopi_hw.experiment.protocol import ProtocolConfig as C

    p = sub.add_parser("experiment", help="reproduce the paper's comparison (baseline, advised, "
                       "hybrid, teleoperation)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--seeds", type=_seeds, help="comma-separated seeds, e.g. 1,2,3,4,5")
    g.add_argument("--n-seeds", type=int_range(1, 1000),
                   help=f"seeds 1..N (default {DEFAULT_N_SEEDS}; --quick: 1)")
    p.add_argument("--jobs", type=int_range(-1, 1024), default=1,
                   help="parallel workers (joblib n_jobs; -1: all CPUs)")
    p.add_argument("--out", default="out/experiment",
                   help="output directory (must be empty or new)")
    p.add_argument("--quick", action="store_true",
                   help="one seed, short budgets ("
                        + ", ".join(f"{k} {v}" for k, v in QUICK.items()) + ")")
    p.add_argument("--budget", type=int_range(1, 10_000),
                   help="practice executions per strategy (default "
                   f"{C.budget}; --quick: {QUICK['budget']})")
    p.add_argument("--eval-every", type=int_range(1, 10_000),
                   help="checkpoint (validation and test) every N practice executions "
                   f"(default {C.eval_every}; --quick: {QUICK['eval_every']})")
    p.add_argument("--patience", type=int_range(0, 1000),
                   help="stop a strategy after N checkpoints without a new best validation "
                   f"score (default {C.patience}: spend the whole budget)")
    p.add_argument("--hybrid-demos", type=int_range(1, 1000),
                   help="demonstrations before the hybrid advises (default "
                   f"{C.hybrid_demos}; --quick: {QUICK['hybrid_demos']})")
    p.add_argument("--test-goals", type=int_range(1, 10_000),
                   help=f"test-set size (default {C.n_test_goals})")
    p.add_argument("--validation-goals", type=int_range(1, 10_000),
                   help="validation-set size (default "
                   f"{C.n_validation_goals}; --quick: {QUICK['n_validation_goals']})")
    p.add_argument("--demos", type=int_range(1, 10_000),
                   help=f"baseline demonstrations (default {C.n_demos})")
    p.add_argument("--ideal", action="store_true",
                   help="an emulator without wheel slip and yaw drift (exact odometry)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def config_for(args: argparse.Namespace) -> Any:
    from aopi_hw.experiment.protocol import ProtocolConfig

    kw: dict[str, Any] = dict(QUICK) if args.quick else {}
    for opt, key in (("budget", "budget"), ("eval_every", "eval_every"), ("patience", "patience"),
                     ("hybrid_demos", "hybrid_demos"), ("test_goals", "n_test_goals"),
                     ("validation_goals", "n_validation_goals"), ("demos", "n_demos")):
        v = getattr(args, opt, None)
        if v is not None:
            kw[key] = v
    if getattr(args, "ideal", False):
        kw.update(slip_fraction=0.0, slip_noise=0.0, turn_slip_fraction=0.0,
                  yaw_drift_sd_radps=0.0)
    return ProtocolConfig(**kw)


def seeds_for(args: argparse.Namespace) -> list[int]:
    if args.seeds:
        return list(args.seeds)
    n = args.n_seeds if args.n_seeds is not None else (1 if args.quick else DEFAULT_N_SEEDS)
    if n < 1:
        raise AopiError(f"--n-seeds must be >= 1, got {n}")
    return list(range(1, n + 1))


def _code_version() -> str | None:
    """``git describe`` of the source tree, when it is a git checkout."""
    try:
        res = subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True,
                             text=True, timeout=5, cwd=Path(__file__).resolve().parent)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() or None if res.returncode == 0 else None


def preregistration(seeds: list[int], cfg: Any) -> dict[str, Any]:
    """What is fixed before anything runs: seeds, protocol, the claims and how they are
    judged, the code."""
    from aopi_hw.experiment.report import CLAIMS

    return {"written_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "seeds": seeds, "config": cfg.to_dict(), "claims": [list(c) for c in CLAIMS],
            "selection": "final policy = best validation checkpoint (strict success, then "
                         "normalised error, then fewer points); test goals choose nothing",
            "code": _code_version()}


def _baseline_task(seed: int, cfg: Any, out: str) -> tuple[dict[str, Any], float]:
    """The baseline of one seed, and the CPU seconds it took (all threads of the worker)."""
    from aopi_hw.experiment.protocol import run_baseline, seed_dir
    t0 = time.process_time()
    res = run_baseline(seed, cfg, seed_dir(Path(out), seed))
    return res, time.process_time() - t0


def _chain_task(seed: int, chain: str, cfg: Any, out: str,
                baseline: dict[str, Any]) -> tuple[int, str, dict[str, Any], float]:
    from aopi_hw.experiment.protocol import run_chain, seed_dir
    t0 = time.process_time()
    res = run_chain(seed, chain, cfg, seed_dir(Path(out), seed), baseline)
    return seed, chain, res, time.process_time() - t0


def _parallel(tasks: list[Any], jobs: int, bar: Any) -> list[Any]:
    """Run delayed tasks with joblib, advancing ``bar`` as each finishes (any order)."""
    from joblib import Parallel

    results = []
    for r in Parallel(n_jobs=jobs, return_as="generator_unordered")(tasks):
        results.append(r)
        bar.update(1)
    return results


def execute(seeds: list[int], cfg: Any, out: Path, jobs: int, progress: bool = True,
            cpu_s: dict[str, float] | None = None) -> list[dict[str, Any]]:
    """Baselines in parallel, then the two chains of every seed in parallel (teleoperation
    with its hybrid fork first: it takes longest). Per-seed results, by seed. ``cpu_s``
    collects the CPU seconds of each task (``"seed:task"``)."""
    from joblib import delayed
    from tqdm import tqdm

    total = 3 * len(seeds)
    with tqdm(total=total, desc="experiment", unit="task", disable=not progress,
              file=sys.stderr, dynamic_ncols=True) as bar:
        bar.set_postfix_str("baselines")
        bases = _parallel([delayed(_baseline_task)(s, cfg, str(out)) for s in seeds], jobs, bar)
        by_seed = {b["seed"]: {"seed": b["seed"], "baseline": b} for b, _ in bases}
        if cpu_s is not None:
            cpu_s.update({f"{b['seed']}:baseline": round(c, 3) for b, c in bases})
        bar.set_postfix_str("strategies")
        tasks = [delayed(_chain_task)(s, c, cfg, str(out), by_seed[s]["baseline"])
                 for c in ("teleoperation", "advised") for s in seeds]
        for seed, chain, res, cpu in _parallel(tasks, jobs, bar):
            by_seed[seed].update(res)
            if cpu_s is not None:
                cpu_s[f"{seed}:{chain}"] = round(cpu, 3)
    return [by_seed[s] for s in sorted(by_seed)]


def run(args: argparse.Namespace) -> int:
    # the extra's modules first: a missing one is reported before anything is written
    import joblib  # noqa: F401
    import tqdm  # noqa: F401

    from aopi_hw.experiment.report import machine, write_outputs

    if args.jobs == 0:
        raise AopiError("--jobs must be >= 1 or negative (joblib: -1 = all CPUs)")
    cfg = config_for(args)
    seeds = seeds_for(args)
    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        raise AopiError(f"{out} is not empty; give a new or empty --out directory")
    out.mkdir(parents=True, exist_ok=True)
    pre = preregistration(seeds, cfg)
    (out / "preregistration.json").write_text(json.dumps(pre, indent=1, sort_keys=True) + "\n",
                                              encoding="utf-8")
    t0 = time.perf_counter()
    cpu: dict[str, float] = {}
    per_seed = execute(seeds, cfg, out, args.jobs, progress=not args.no_progress, cpu_s=cpu)
    wall = time.perf_counter() - t0
    run_info = {"command": "aopi experiment " + " ".join(shlex.quote(a) for a in _argv()),
                "machine": machine(), "jobs": args.jobs, "wall_s": wall, "seeds": seeds,
                "started_utc": pre["written_utc"], "preregistration": pre,
                "cpu_s": round(sum(cpu.values()), 1), "cpu_s_per_task": cpu,
                "load_average": _loadavg()}
    results = write_outputs(per_seed, cfg.to_dict(), run_info, out)
    summary = results["summary"]
    if args.json:
        emit_json({"out": str(out), "wall_s": wall, "summary": summary["policies"],
                   "claims": summary["claims"]})
        return 0
    print(_table(summary))
    print(f"{len(seeds)} seed(s) in {wall:.0f} s with {args.jobs} job(s); "
          f"report: {out / 'report.md'}")
    return 0


def _loadavg() -> list[float] | None:
    """The machine's 1/5/15-minute load averages at the end (other work sharing the CPUs
    stretches the wall time; the CPU seconds above do not depend on it much)."""
    try:
        import os
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def _argv() -> list[str]:
    argv = sys.argv[1:]
    return argv[1:] if argv and argv[0] == "experiment" else argv


def _table(summary: dict[str, Any]) -> str:
    from aopi_hw.experiment.protocol import PAPER
    from aopi_hw.experiment.report import LABELS, POLICIES

    lines = [f"{'policy (final)':<15} {'paper':>6} {'strict':>7} {'pose':>6} {'e_xy m':>7} "
             f"{'e_th rad':>8} {'exec in D':>9} {'points':>7} {'last: strict':>12}"]
    fin, last = summary["policies"]["final"], summary["policies"]["last"]
    for p in POLICIES:
        e, el = fin[p], last[p]
        lines.append(f"{LABELS[p]:<15} {100 * PAPER[p]['success']:>5.0f}% "
                     f"{100 * e['success_rate']['mean']:>6.0f}% "
                     f"{100 * e['end_pose_success_rate']['mean']:>5.0f}% "
                     f"{e['mean_position_error_m']['mean']:>7.3f} "
                     f"{e['mean_heading_error_rad']['mean']:>8.3f} "
                     f"{e['n_executions_in_D']['mean']:>9.1f} "
                     f"{e['n_points']['mean']:>7.0f} {100 * el['success_rate']['mean']:>11.0f}%")
    for c in summary["claims"]["final"]:
        lines.append(f"  [{'x' if c['holds'] else ' '}] {c['id']} {c['claim']}")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    from aopi_hw.cli import main
    sys.exit(main(["experiment", *sys.argv[1:]]))
