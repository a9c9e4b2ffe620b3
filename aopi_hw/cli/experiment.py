"""``aopi experiment``: the paper's comparison on the emulated robot, over several seeds.

    aopi experiment --quick                              # one seed, short budgets
    aopi experiment --n-seeds 5 --jobs 2 --out out/experiment
    aopi experiment --seeds 1,2,3 --budget 30 --json

Per seed: the baseline from 9 synthetic demonstrations, then three improvement strategies
(A-OPI advised, A-OPI hybrid, more teleoperation) on practice goals, with intermediate
test-set evaluations, until test performance stops improving or the budget of practice
runs is spent (see docs/experiment.md). Writes results.json (every number), run.json,
report.md and fig5..fig8 PNGs into --out, and each strategy's dataset under --out/seedN/.

Seeds run in parallel with joblib (``--jobs``); any joblib backend works, e.g. a dask or
ray cluster through ``joblib.parallel_config(backend=...)`` around
:func:`aopi_hw.cli.experiment.run`.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from aopi_hw.cli.common import emit_json
from aopi_hw.errors import AopiError
from rmp_can.cli.framework import int_range

#: --quick: one seed and short budgets, so ``make demo`` can show the comparison (its time
#: on this machine is measured by tools/measure_docs.py, not promised here).
QUICK = {"budget": 10, "eval_every": 5, "patience": 1, "min_improvements": 5, "hybrid_demos": 5}


def _seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds wants comma-separated integers, got {text!r}") from None
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"--seeds wants distinct non-negative integers, got {text!r}")
    return seeds


def add_parser(sub: Any) -> None:
    from aopi_hw.experiment.protocol import ProtocolConfig as C

    p = sub.add_parser("experiment", help="reproduce the paper's comparison (baseline, advised, "
                       "hybrid, teleoperation)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--seeds", type=_seeds, help="comma-separated seeds, e.g. 1,2,3,4,5")
    g.add_argument("--n-seeds", type=int_range(1, 1000), help="seeds 1..N (default 5; --quick: 1)")
    p.add_argument("--jobs", type=int_range(-1, 1024), default=1, help="parallel workers (joblib n_jobs; -1: all CPUs)")
    p.add_argument("--out", default="out/experiment", help="output directory (must be empty or new)")
    p.add_argument("--quick", action="store_true",
                   help=f"one seed, short budgets (budget {QUICK['budget']}, evaluation every "
                        f"{QUICK['eval_every']}, patience {QUICK['patience']})")
    p.add_argument("--budget", type=int_range(1, 10_000), help="practice runs per strategy (default "
                   f"{C.budget}; --quick: {QUICK['budget']})")
    p.add_argument("--eval-every", type=int_range(1, 10_000), help="test-set evaluation every N improvements (default "
                   f"{C.eval_every}; --quick: {QUICK['eval_every']})")
    p.add_argument("--patience", type=int_range(1, 1000), help="evaluations without a new best before stopping "
                   f"(default {C.patience}; --quick: {QUICK['patience']})")
    p.add_argument("--hybrid-demos", type=int_range(1, 1000), help="demonstrations before the hybrid advises (default "
                   f"{C.hybrid_demos}; --quick: {QUICK['hybrid_demos']})")
    p.add_argument("--test-goals", type=int_range(1, 10_000), help=f"test-set size (default {C.n_test_goals})")
    p.add_argument("--demos", type=int_range(1, 10_000), help=f"baseline demonstrations (default {C.n_demos})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def config_for(args: argparse.Namespace) -> Any:
    from aopi_hw.experiment.protocol import ProtocolConfig

    kw: dict[str, Any] = dict(QUICK) if args.quick else {}
    for opt, key in (("budget", "budget"), ("eval_every", "eval_every"), ("patience", "patience"),
                     ("hybrid_demos", "hybrid_demos"), ("test_goals", "n_test_goals"),
                     ("demos", "n_demos")):
        v = getattr(args, opt, None)
        if v is not None:
            kw[key] = v
    if "hybrid_demos" in kw and not args.quick:
        kw.setdefault("min_improvements", kw["hybrid_demos"])
    if "budget" in kw and kw.get("min_improvements", 14) > kw["budget"]:
        kw["min_improvements"] = kw["budget"]
    return ProtocolConfig(**kw)


def seeds_for(args: argparse.Namespace) -> list[int]:
    if args.seeds:
        return list(args.seeds)
    n = args.n_seeds if args.n_seeds is not None else (1 if args.quick else 5)
    if n < 1:
        raise AopiError(f"--n-seeds must be >= 1, got {n}")
    return list(range(1, n + 1))


def _baseline_task(seed: int, cfg: Any, out: str) -> dict[str, Any]:
    from aopi_hw.experiment.protocol import run_baseline, seed_dir
    return run_baseline(seed, cfg, seed_dir(Path(out), seed))


def _chain_task(seed: int, chain: str, cfg: Any, out: str, baseline: dict[str, Any]) -> tuple[int, dict[str, Any]]:
    from aopi_hw.experiment.protocol import run_chain, seed_dir
    return seed, run_chain(seed, chain, cfg, seed_dir(Path(out), seed), baseline)


def _parallel(tasks: list[Any], jobs: int, bar: Any) -> list[Any]:
    """Run delayed tasks with joblib, advancing ``bar`` as each finishes (any order)."""
    from joblib import Parallel

    results = []
    for r in Parallel(n_jobs=jobs, return_as="generator_unordered")(tasks):
        results.append(r)
        bar.update(1)
    return results


def execute(seeds: list[int], cfg: Any, out: Path, jobs: int, progress: bool = True) -> list[dict[str, Any]]:
    """Baselines in parallel, then the two chains of every seed in parallel (teleoperation
    with its hybrid fork first: it takes longest). Per-seed results, by seed."""
    from joblib import delayed
    from tqdm import tqdm

    total = 3 * len(seeds)
    with tqdm(total=total, desc="experiment", unit="task", disable=not progress,
              file=sys.stderr, dynamic_ncols=True) as bar:
        bar.set_postfix_str("baselines")
        bases = _parallel([delayed(_baseline_task)(s, cfg, str(out)) for s in seeds], jobs, bar)
        by_seed = {b["seed"]: {"seed": b["seed"], "baseline": b} for b in bases}
        bar.set_postfix_str("strategies")
        tasks = [delayed(_chain_task)(s, c, cfg, str(out), by_seed[s]["baseline"])
                 for c in ("teleoperation", "advised") for s in seeds]
        for seed, res in _parallel(tasks, jobs, bar):
            by_seed[seed].update(res)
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
    t0 = time.perf_counter()
    per_seed = execute(seeds, cfg, out, args.jobs, progress=not args.no_progress)
    wall = time.perf_counter() - t0
    run_info = {"command": "aopi experiment " + " ".join(shlex.quote(a) for a in _argv()),
                "machine": machine(), "jobs": args.jobs, "wall_s": wall, "seeds": seeds}
    results = write_outputs(per_seed, cfg.to_dict(), run_info, out)
    summary = results["summary"]
    if args.json:
        emit_json({"out": str(out), "wall_s": wall, "summary": summary["policies"],
                   "claims": summary["claims"]})
        return 0
    print(_table(summary))
    print(f"{len(seeds)} seed(s) in {wall:.0f} s with {args.jobs} job(s); report: {out / 'report.md'}")
    return 0


def _argv() -> list[str]:
    argv = sys.argv[1:]
    return argv[1:] if argv and argv[0] == "experiment" else argv


def _table(summary: dict[str, Any]) -> str:
    from aopi_hw.experiment.protocol import PAPER
    from aopi_hw.experiment.report import LABELS, POLICIES

    lines = [f"{'policy':<15} {'paper':>6} {'success':>8} {'e_xy m':>7} {'e_th rad':>8} "
             f"{'exec in D':>9} {'points':>7}"]
    for p in POLICIES:
        e = summary["policies"][p]
        lines.append(f"{LABELS[p]:<15} {100 * PAPER[p]['success']:>5.0f}% "
                     f"{100 * e['success_rate']['mean']:>7.0f}% {e['mean_position_error_m']['mean']:>7.3f} "
                     f"{e['mean_heading_error_rad']['mean']:>8.3f} {e['n_executions_in_D']['mean']:>9.1f} "
                     f"{e['n_points']['mean']:>7.0f}")
    for c in summary["claims"]:
        lines.append(f"  [{'x' if c['holds'] else ' '}] {c['claim']}")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    from aopi_hw.cli import main
    sys.exit(main(["experiment", *sys.argv[1:]]))
