"""The experiment's seeds as tasks: run in this process, or on a dask.distributed cluster.

Per seed three tasks: the baseline, then the two chains that start from it (``teleoperation``,
which forks ``hybrid``; ``advised``: :func:`aopi_hw.experiment.protocol.run_chain`). A task
works in a temporary directory of its own, on whichever machine runs it, and *returns* its
record and the dataset files it wrote; the caller (:func:`run_local`, :func:`run_on`) writes
them under ``out/seedN/`` as each task finishes. So the workers need no storage shared with
the client, a task retried on another worker (when its worker died) starts clean, and one
process writes every file of the output directory. The records depend on the seed and the
protocol only, not on what ran a task or when it finished -- given the same code: each task
says which code it ran (:func:`code_fingerprint`), and a task from a worker with other code
or other numerical libraries is refused.

On a cluster the chains of a seed depend on its baseline's result (the scheduler passes it
from worker to worker), so a chain starts as soon as its baseline is done; priorities run
the baselines first, then the teleoperation chains (the longest), then the advised ones.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import importlib.util
import platform
import socket
import sqlite3
import tempfile
import time
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from aopi_hw.errors import AopiError
from aopi_hw.experiment.protocol import ProtocolConfig, run_baseline, run_chain, seed_dir
from aopi_hw.store.records import JSONDict

if TYPE_CHECKING:
    from distributed import Client

#: The chains of a seed, the longest first (teleoperation runs the hybrid's fork too).
CHAINS: tuple[str, ...] = ("teleoperation", "advised")
#: Scheduler priorities (higher first): baselines unlock the chains; long chains first.
PRIORITY: dict[str, int] = {"baseline": 2, "teleoperation": 1, "advised": 0}


#: Our packages whose source :func:`code_fingerprint` covers, and the libraries whose
#: versions it includes (the numbers go through them).
PACKAGES: tuple[str, ...] = ("aopi_hw", "rmp_can", "virtual_rmp")
LIBRARIES: tuple[str, ...] = ("numpy", "scipy")


@functools.cache
def code_fingerprint() -> str:
    """A digest of the source of :data:`PACKAGES` this process imports, and of the Python
    and :data:`LIBRARIES` versions: two processes that could compute different numbers
    from the same seed differ in it."""
    h = hashlib.sha256(platform.python_version().encode())
    for name in LIBRARIES:
        h.update(f"\0{name}=={importlib.import_module(name).__version__}".encode())
    for name in PACKAGES:
        spec = importlib.util.find_spec(name)
        for loc in (spec.submodule_search_locations or []) if spec else []:
            root = Path(loc)
            for path in sorted(root.rglob("*.py")):
                h.update(f"\0{name}/{path.relative_to(root).as_posix()}\0".encode())
                h.update(path.read_bytes())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class TaskOutput:
    """What one task hands back: its record, the CPU seconds it took (``time.process_time``
    of the process that ran it), the dataset files it wrote (by file name), and where and
    with which code (:func:`code_fingerprint`) it ran."""

    seed: int
    task: str                   # "baseline" or a chain in CHAINS
    record: JSONDict      # the baseline record, or {strategy: result} of a chain
    cpu_s: float
    files: dict[str, bytes]
    host: str = field(default_factory=socket.gethostname)
    code: str = field(default_factory=code_fingerprint)


def _datasets(d: Path) -> dict[str, bytes]:
    """Every dataset file in ``d``, each as one consistent SQLite image (write-ahead log
    included: SQLite's serialisation, not the raw file)."""
    out = {}
    for p in sorted(d.glob("*.db")):
        con = sqlite3.connect(str(p))
        try:
            out[p.name] = con.serialize()
        finally:
            con.close()
    return out


def baseline_task(seed: int, cfg: ProtocolConfig) -> TaskOutput:
    """Record and evaluate the baseline of ``seed`` in a temporary directory."""
    with tempfile.TemporaryDirectory(prefix=f"aopi-experiment-s{seed}-") as tmp:
        t0 = time.process_time()
        rec = run_baseline(seed, cfg, Path(tmp))
        cpu = time.process_time() - t0
        return TaskOutput(seed, "baseline", rec, cpu, _datasets(Path(tmp)))


def chain_task(chain: str, cfg: ProtocolConfig, baseline: TaskOutput) -> TaskOutput:
    """Run one chain (:data:`CHAINS`) of ``baseline``'s seed, from a copy of its dataset."""
    with tempfile.TemporaryDirectory(prefix=f"aopi-experiment-s{baseline.seed}-") as tmp:
        d = Path(tmp)
        for name, data in baseline.files.items():
            (d / name).write_bytes(data)
        t0 = time.process_time()
        rec = run_chain(baseline.seed, chain, cfg, d, baseline.record)
        cpu = time.process_time() - t0
        files = {k: v for k, v in _datasets(d).items() if k not in baseline.files}
        return TaskOutput(baseline.seed, chain, rec, cpu, files)


class _Collector:
    """Writes each finished task's files under ``out/seedN/`` and assembles the per-seed
    records (the same records whatever order the tasks finish in)."""

    def __init__(self, out: Path, on_done: Callable[[TaskOutput], None] | None) -> None:
        self.out = Path(out)
        self.on_done = on_done
        self.by_seed: dict[int, JSONDict] = {}

    def add(self, o: TaskOutput) -> None:
        if o.code != code_fingerprint():
            raise AopiError(
                f"a worker on {o.host} runs other code than this process (aopi-hw source, "
                f"Python, {', '.join(LIBRARIES)}: fingerprint {o.code}, here "
                f"{code_fingerprint()}); install the same commit and versions everywhere")
        d = seed_dir(self.out, o.seed)
        d.mkdir(parents=True, exist_ok=True)
        for name, data in o.files.items():
            dst = d / name
            if dst.exists():
                raise AopiError(f"{dst} exists; the experiment writes fresh datasets")
            part = dst.with_name(dst.name + ".part")  # a file under its name is complete
            part.write_bytes(data)
            part.replace(dst)
        rec = self.by_seed.setdefault(o.seed, {"seed": o.seed})
        if o.task == "baseline":
            rec["baseline"] = o.record
        else:
            rec.update(o.record)
        if self.on_done is not None:
            self.on_done(o)

    def results(self) -> list[JSONDict]:
        return [self.by_seed[s] for s in sorted(self.by_seed)]


def run_local(seeds: Iterable[int], cfg: ProtocolConfig, out: Path,
              on_done: Callable[[TaskOutput], None] | None = None) -> list[JSONDict]:
    """Every task in this process, one after the other (baselines, then the chains).
    Per-seed records, by seed; ``on_done`` is called with each finished task."""
    seeds = list(seeds)
    col = _Collector(out, on_done)
    bases = {}
    for s in seeds:
        bases[s] = baseline_task(s, cfg)
        col.add(bases[s])
    for chain in CHAINS:
        for s in seeds:
            col.add(chain_task(chain, cfg, bases[s]))
    return col.results()


def run_on(client: Client, seeds: Iterable[int], cfg: ProtocolConfig, out: Path,
           on_done: Callable[[TaskOutput], None] | None = None) -> list[JSONDict]:
    """Every task on the cluster of ``client`` (a ``distributed.Client``); files and records
    are collected here as the tasks finish, in any order. The workers need the same
    aopi-hw installed (they import the tasks from it), nothing else of this machine."""
    from distributed import as_completed

    seeds = list(seeds)
    tag = uuid.uuid4().hex[:8]  # keys of this run only, however many share the scheduler
    col = _Collector(out, on_done)
    base = {s: client.submit(baseline_task, s, cfg, key=f"aopi-{tag}-s{s}-baseline",
                             priority=PRIORITY["baseline"]) for s in seeds}
    futures = set(base.values())
    futures.update(client.submit(chain_task, c, cfg, base[s], key=f"aopi-{tag}-s{s}-{c}",
                                 priority=PRIORITY[c]) for c in CHAINS for s in seeds)
    del base  # every future is held once, in ``futures``, until its result is collected
    try:
        for fut in as_completed(list(futures), loop=client.loop):
            futures.discard(fut)
            try:
                output = fut.result()
            except ImportError as exc:
                raise AopiError(f"a worker could not import {exc.name or exc}: install the "
                                "same aopi-hw[experiment] where the workers run") from exc
            finally:
                fut.release()  # the result leaves the cluster's memory
            col.add(output)
    finally:
        if futures:  # an error or an interrupt: the rest is not wanted
            client.cancel(list(futures))
    return col.results()
