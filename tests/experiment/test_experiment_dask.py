"""``aopi experiment --scheduler``: the seeds on a dask.distributed cluster (a LocalCluster of
worker processes on 127.0.0.1 stands in for ``dask scheduler`` + ``dask worker``) give the
results.json of ``--jobs 1`` byte for byte, the client writes every dataset, and a scheduler
that does not answer is one line and a non-zero exit, soon."""

from __future__ import annotations

import json
import socket

import pytest

from aopi_hw.cli import main
from aopi_hw.errors import AopiError

from .conftest import DATASETS, TINY_ARGS, TINY_SEEDS

pytest.importorskip("distributed")

#: The smallest protocol that still runs every strategy (for the tests that only build a
#: configuration or run single tasks): 2 seeds, 2 demonstrations, one practice execution.
MINI = ["--seeds", "1,2", "--budget", "1", "--test-goals", "1", "--validation-goals", "1",
        "--demos", "2", "--eval-every", "1", "--hybrid-demos", "1", "--no-progress"]


def _same_as_in_process(out, in_process) -> None:
    """results.json byte for byte, and every dataset written by this process with its runs."""
    from aopi_hw.store.dataset import Dataset

    assert (out / "results.json").read_bytes() == (in_process / "results.json").read_bytes()
    for seed in TINY_SEEDS:  # the tasks returned their datasets; this process wrote them
        for name in DATASETS:
            path = out / f"seed{seed}" / f"{name}.db"
            with Dataset.open(path, create=False) as ds, \
                    Dataset.open(in_process / f"seed{seed}" / f"{name}.db", create=False) as ref:
                assert [r.id for r in ds.runs()] == [r.id for r in ref.runs()]
        assert not list((out / f"seed{seed}").glob("*.part"))


@pytest.mark.xdist_group("tiny_experiment")
def test_a_cluster_gives_the_results_of_one_process(tiny_experiment, tmp_path) -> None:
    """--scheduler (a LocalCluster of 2 worker processes standing in for dask scheduler +
    dask worker) gives the in-process run's results byte for byte."""
    from aopi_hw.cli.experiment import local_cluster

    out = tmp_path / "cluster"
    with local_cluster(2) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        assert main(["experiment", *TINY_ARGS, "--scheduler", address, "--out", str(out)]) == 0
        assert len(cluster.workers) == 2
    _same_as_in_process(out, tiny_experiment)
    run = json.loads((out / "run.json").read_text())
    assert run["scheduler"] == address and run["workers"] == 2
    assert set(run["cpu_s_per_task"]) == {f"{s}:{t}" for s in TINY_SEEDS
                                          for t in ("baseline", "teleoperation", "advised")}


@pytest.mark.xdist_group("tiny_experiment")
def test_jobs_two_gives_the_results_of_one_process(tiny_experiment, tmp_path) -> None:
    """--jobs 2 (this command's own LocalCluster) likewise, on seed 1 alone: a seed's record
    is a function of the seed, whatever else runs beside it."""
    from aopi_hw.store.dataset import Dataset

    out = tmp_path / "jobs2"
    argv = [a if a != "1,2" else "1" for a in TINY_ARGS]
    assert main(["experiment", *argv, "--jobs", "2", "--out", str(out)]) == 0
    mine, ref = (json.loads((d / "results.json").read_text()) for d in (out, tiny_experiment))
    assert mine["per_seed"] == [s for s in ref["per_seed"] if s["seed"] == 1]
    for name in DATASETS:
        with Dataset.open(out / "seed1" / f"{name}.db", create=False) as ds, \
                Dataset.open(tiny_experiment / "seed1" / f"{name}.db", create=False) as r:
            assert [x.id for x in ds.runs()] == [x.id for x in r.runs()]
    run = json.loads((out / "run.json").read_text())
    assert run["jobs"] == 2 and run["workers"] == 2 and run["scheduler"] is None


def test_records_do_not_depend_on_the_order_tasks_finish(tmp_path) -> None:
    from aopi_hw.cli import build_parser
    from aopi_hw.cli.experiment import config_for
    from aopi_hw.experiment import sweep

    cfg = config_for(build_parser().parse_args(["experiment", *MINI]))
    base = sweep.baseline_task(1, cfg)
    outputs = [base] + [sweep.chain_task(c, cfg, base) for c in sweep.CHAINS]
    assert set(base.files) == {"baseline.db"}
    assert set(outputs[1].files) == {"teleoperation.db", "hybrid.db"}
    assert set(outputs[2].files) == {"advised.db"}
    recs = []
    for k, order in enumerate((outputs, outputs[::-1])):
        col = sweep._Collector(tmp_path / str(k), None)
        for o in order:
            col.add(o)
        recs.append(json.dumps(col.results(), sort_keys=True))
        assert sorted(p.name for p in (tmp_path / str(k) / "seed1").iterdir()) == \
            sorted(f"{n}.db" for n in DATASETS)
    assert recs[0] == recs[1]
    # a worker with other code would compute other numbers: its output is refused
    from dataclasses import replace

    col = sweep._Collector(tmp_path / "other", None)
    with pytest.raises(AopiError, match="other code than this process"):
        col.add(replace(base, code="0" * 16, host="elsewhere"))
    assert not (tmp_path / "other").exists()


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # nothing listens there once the socket is closed


def test_an_unreachable_scheduler_is_one_line_after_the_connect_timeout(tmp_path, capsys) -> None:
    """How soon is dask's to keep (a real-time claim, not judged here); the command waits
    --connect-timeout, says so in one line, and writes nothing."""
    out = tmp_path / "out"
    address = f"tcp://127.0.0.1:{_closed_port()}"
    rc = main(["experiment", *MINI, "--scheduler", address, "--connect-timeout", "2",
               "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert address in err[0] and "no dask scheduler answered" in err[0] and "2 s" in err[0]
    assert not out.exists()  # nothing written


def test_an_address_dask_cannot_use_is_refused_before_connecting(tmp_path, capsys,
                                                                monkeypatch) -> None:
    import distributed

    def no_connection(*args, **kwargs):
        raise AssertionError("a connection was attempted")

    monkeypatch.setattr(distributed, "Client", no_connection)
    rc = main(["experiment", *MINI, "--scheduler", "foo://127.0.0.1:1", "--out",
               str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1
    assert len(err) == 1 and "unknown address scheme" in err[0]
    assert not (tmp_path / "out").exists()


def test_jobs_and_a_scheduler_together_are_a_usage_error(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["experiment", *MINI, "--jobs", "2", "--scheduler", "tcp://127.0.0.1:1",
              "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    assert "not allowed with argument --jobs" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_jobs_minus_one_is_every_cpu_but_no_more_workers_than_tasks() -> None:
    import os

    from aopi_hw.cli.experiment import worker_count

    cpus = len(os.sched_getaffinity(0))
    assert worker_count(-1, 100) == min(cpus, 200)
    assert worker_count(8, 1) == 2 and worker_count(1, 5) == 1 and worker_count(3, 5) == 3
