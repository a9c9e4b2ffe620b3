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

Seeds run as tasks (:mod:`aopi_hw.experiment.sweep`): ``--jobs 1`` (the default) one after
the other in this process; ``--jobs N`` on N worker processes of this machine (a
``distributed.LocalCluster``, one thread and one BLAS thread each; -1: all CPUs);
``--scheduler ADDRESS`` on an existing dask.distributed cluster (``dask scheduler`` and
``dask worker`` started by hand, or any Dask deployment: Kubernetes, SLURM through
dask-jobqueue, ...). Every way gives the same results.json, byte for byte. Each task returns
its records and dataset files to this process, which writes every file of --out: the workers
need no shared storage. Two machines, A and B, with the same aopi-hw installed on both:

    A$ dask scheduler --host 0.0.0.0 --port 8786 --no-dashboard
    A$ OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MALLOC_MMAP_THRESHOLD_=33554432 \\
         MALLOC_TRIM_THRESHOLD_=67108864 dask worker tcp://A:8786 --nworkers 2 --nthreads 1
    B$ (the same dask worker line)
    A$ aopi experiment --scheduler tcp://A:8786 --n-seeds 20 --out out/experiment

One thread and one BLAS thread per worker process, as many processes as cores. The MALLOC_
pair undoes dask's default MALLOC_TRIM_THRESHOLD_=65536 for its workers, which made the tasks
take 2-2.5x their CPU time (docs/experiment.md). The results come back through the
scheduler; the workers fetch a seed's baseline from each other, so the scheduler's port and
the workers' ports must be open between the machines (dask's tcp:// is neither encrypted nor
authenticated: a trusted network only).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

from aopi_hw.cli.common import emit_json
from aopi_hw.errors import AopiError
from aopi_hw.store.records import JSONDict
from rmp_can.argtypes import int_range, positive_seconds

if TYPE_CHECKING:
    from distributed import Client, LocalCluster

    from aopi_hw.experiment.protocol import ProtocolConfig

#: --quick: one seed and short budgets, so ``make demo`` can show it in a few minutes.
QUICK: dict[str, int] = {"budget": 12, "eval_every": 6, "hybrid_demos": 4,
                         "n_validation_goals": 5}
#: Seeds of the default run (``--n-seeds`` N: 1..N), fixed before it is run.
DEFAULT_N_SEEDS = 20
#: How long to wait for ``--scheduler`` to answer (s), unless ``--connect-timeout``.
CONNECT_TIMEOUT_S = 10.0
#: What dask's nanny sets before it starts --jobs' worker processes (its
#: ``distributed.nanny.pre-spawn-environ``): one BLAS/OpenMP thread per worker (N workers on N
#: cores), and none of dask's MALLOC_TRIM_THRESHOLD_: any fixed value switches off glibc's
#: adaptive mmap threshold, and the tasks took 2-2.5x their CPU time with dask's 65536.
WORKER_ENV: dict[str, str | None] = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                                     "MKL_NUM_THREADS": "1", "MALLOC_TRIM_THRESHOLD_": None}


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


def _address(text: str) -> str:
    if not text.strip() or any(c.isspace() for c in text):
        raise argparse.ArgumentTypeError(
            f"--scheduler wants a scheduler address such as tcp://HOST:8786, got {text!r}")
    return text


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from aopi_hw.experiment.protocol import ProtocolConfig as C

    p = sub.add_parser("experiment", help="reproduce the paper's comparison (baseline, advised, "
                       "hybrid, teleoperation)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--seeds", type=_seeds, help="comma-separated seeds, e.g. 1,2,3,4,5")
    g.add_argument("--n-seeds", type=int_range(1, 1000),
                   help=f"seeds 1..N (default {DEFAULT_N_SEEDS}; --quick: 1)")
    w = p.add_mutually_exclusive_group()
    w.add_argument("--jobs", type=int_range(-1, 1024),
                   help="worker processes on this machine (a dask LocalCluster, one thread "
                   "each; -1: all CPUs; default 1: this process, no cluster)")
    w.add_argument("--scheduler", type=_address, metavar="ADDRESS",
                   help="run the seeds on the dask.distributed cluster of this scheduler, "
                   "e.g. tcp://10.0.0.5:8786 (its workers need the same aopi-hw)")
    p.add_argument("--connect-timeout", type=positive_seconds, default=CONNECT_TIMEOUT_S,
                   metavar="S", help="seconds to wait for --scheduler to answer "
                   f"(default {CONNECT_TIMEOUT_S:g})")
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


def config_for(args: argparse.Namespace) -> ProtocolConfig:
    from aopi_hw.experiment.protocol import ProtocolConfig

    kw: JSONDict = dict(QUICK) if args.quick else {}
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


def preregistration(seeds: list[int], cfg: ProtocolConfig) -> dict[str, object]:
    """What is fixed before anything runs: seeds, protocol, the claims and how they are
    judged, the code."""
    from aopi_hw.experiment.report import CLAIMS

    return {"written_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "seeds": seeds, "config": cfg.to_dict(), "claims": [list(c) for c in CLAIMS],
            "selection": "final policy = best validation checkpoint (strict success, then "
                         "normalised error, then fewer points); test goals choose nothing",
            "code": _code_version()}


def worker_count(jobs: int, n_seeds: int) -> int:
    """Worker processes for ``--jobs`` (-1: the CPUs this process may use), no more than the
    seeds' tasks can keep busy (two chains per seed at once)."""
    if jobs == -1:
        jobs = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else \
            (os.cpu_count() or 1)
    return max(1, min(jobs, 2 * n_seeds))


def _check_address(address: str) -> None:
    """Refuse an address dask cannot even try (an unknown scheme) before connecting."""
    from distributed.comm import registry
    from distributed.comm.addressing import parse_address

    try:
        registry.get_backend(parse_address(address)[0])
    except ValueError as exc:
        raise AopiError(f"--scheduler {address}: {exc}") from None


@contextlib.contextmanager
def _dask_logs_follow_ours() -> Iterator[None]:
    """dask logs its workers' comings and goings at INFO: show them only with ``-v``."""
    log = logging.getLogger("distributed")
    level = log.level
    log.setLevel(max(level, logging.getLogger().getEffectiveLevel()))
    try:
        yield
    finally:
        log.setLevel(level)


def local_cluster(workers: int) -> LocalCluster:
    """A ``distributed.LocalCluster`` of ``workers`` processes on 127.0.0.1, one thread each
    (:data:`WORKER_ENV`), no dashboard; a context manager that stops them all."""
    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.nanny.pre-spawn-environ": WORKER_ENV}):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            host="127.0.0.1", dashboard_address=None,
                            silence_logs=logging.ERROR)


@contextlib.contextmanager
def cluster_client(scheduler: str | None, workers: int,
                   connect_timeout_s: float = CONNECT_TIMEOUT_S) -> Iterator[Client | None]:
    """A ``distributed.Client``: of the scheduler at ``scheduler``, or of a LocalCluster of
    ``workers`` processes on 127.0.0.1 (one thread each, no dashboard) that ends with it;
    None for one worker without a scheduler (the tasks run in this process)."""
    if scheduler is None and workers == 1:
        yield None
        return
    from distributed import Client

    with contextlib.ExitStack() as stack:
        stack.enter_context(_dask_logs_follow_ours())
        if scheduler is None:
            cluster = stack.enter_context(local_cluster(workers))
            yield stack.enter_context(Client(cluster, set_as_default=False))
            return
        _check_address(scheduler)
        try:
            client = Client(scheduler, timeout=connect_timeout_s, set_as_default=False)
        except OSError as exc:
            why = "" if str(exc).startswith("Timed out") else f" ({exc})"
            raise AopiError(f"no dask scheduler answered at {scheduler} within "
                            f"{connect_timeout_s:g} s{why}; start one (dask scheduler) or "
                            "check the address and that its port is open") from None
        stack.enter_context(client)
        if not client.nthreads():
            print(f"aopi experiment: the scheduler at {scheduler} has no workers yet; the "
                  f"tasks wait for them (dask worker {scheduler})", file=sys.stderr)
        yield client


def execute(seeds: list[int], cfg: ProtocolConfig, out: Path, client: Client | None = None,
            progress: bool = True, cpu_s: dict[str, float] | None = None) -> list[JSONDict]:
    """Every seed's baseline and its two chains (teleoperation with its hybrid fork; advised):
    in this process (``client`` None) or on the cluster of a ``distributed.Client``, writing
    the datasets under ``out/seedN/`` as tasks finish. Per-seed results, by seed.
    ``cpu_s`` collects the CPU seconds of each task (``"seed:task"``)."""
    from tqdm import tqdm

    from aopi_hw.experiment import sweep

    chains_left = {s: len(sweep.CHAINS) for s in seeds}
    with tqdm(total=(1 + len(sweep.CHAINS)) * len(seeds), desc="experiment", unit="task",
              disable=not progress, file=sys.stderr, dynamic_ncols=True) as bar:
        def done(o: sweep.TaskOutput) -> None:
            if cpu_s is not None:
                cpu_s[f"{o.seed}:{o.task}"] = round(o.cpu_s, 3)
            if o.task != "baseline":
                chains_left[o.seed] -= 1
            bar.set_postfix_str(f"{sum(1 for n in chains_left.values() if n == 0)}/"
                                f"{len(seeds)} seeds done", refresh=False)
            bar.update(1)

        if client is None:
            return sweep.run_local(seeds, cfg, out, done)
        return sweep.run_on(client, seeds, cfg, out, done)


def run(args: argparse.Namespace) -> int:
    jobs = 1 if args.jobs is None else args.jobs
    # the extra's modules first: a missing one is reported before anything is written
    import tqdm  # noqa: F401
    if jobs != 1 or args.scheduler:
        import distributed  # noqa: F401

    from aopi_hw.experiment.report import machine, write_outputs

    if jobs == 0:
        raise AopiError("--jobs must be >= 1, or -1 for all CPUs")
    cfg = config_for(args)
    seeds = seeds_for(args)
    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        raise AopiError(f"{out} is not empty; give a new or empty --out directory")
    workers = worker_count(jobs, len(seeds))
    t0 = time.perf_counter()  # the wall time includes starting or reaching the cluster
    with cluster_client(args.scheduler, workers, args.connect_timeout) as client:
        out.mkdir(parents=True, exist_ok=True)
        pre = preregistration(seeds, cfg)
        (out / "preregistration.json").write_text(
            json.dumps(pre, indent=1, sort_keys=True) + "\n", encoding="utf-8")
        cpu: dict[str, float] = {}
        per_seed = execute(seeds, cfg, out, client, progress=not args.no_progress, cpu_s=cpu)
        wall = time.perf_counter() - t0
        if client is not None:
            workers = len(client.nthreads())
    where = (f"on the cluster at {args.scheduler} ({workers} worker(s) at the end)"
             if args.scheduler else f"with {workers} worker process(es)" if workers > 1
             else "in this process")
    run_info = {"command": "aopi experiment " + " ".join(shlex.quote(a) for a in _argv()),
                "machine": machine(), "jobs": None if args.scheduler else jobs,
                "scheduler": args.scheduler,
                "workers": workers, "wall_s": wall, "seeds": seeds,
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
    print(f"{len(seeds)} seed(s) in {wall:.0f} s {where}; report: {out / 'report.md'}")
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


def _table(summary: JSONDict) -> str:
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
