"""``aopi experiment``: a tiny run writes every output, and the same seed gives the same JSON."""

from __future__ import annotations

import json

import pytest

from aopi_hw.cli import SUBCOMMANDS, main

TINY = ["--seeds", "1,2", "--budget", "2", "--test-goals", "1", "--validation-goals", "1",
        "--demos", "3", "--eval-every", "1", "--hybrid-demos", "1", "--no-progress"]


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    outs = []
    for k, jobs in enumerate(("1", "2")):
        out = tmp_path_factory.mktemp(f"exp{k}")
        assert main(["experiment", *TINY, "--jobs", jobs, "--out", str(out)]) == 0
        outs.append(out)
    return outs


def test_registered() -> None:
    assert SUBCOMMANDS["experiment"] == "aopi_hw.cli.experiment"


def test_tiny_run_writes_all_outputs(two_runs) -> None:
    out = two_runs[0]
    for name in ("results.json", "run.json", "report.md", "preregistration.json",
                 "fig5_success.png", "fig6_final_errors.png", "fig7_intermediate.png",
                 "fig8_dataset_size.png"):
        assert (out / name).stat().st_size > 0, name
    for name in ("baseline", "advised", "hybrid", "teleoperation"):
        assert (out / "seed1" / f"{name}.db").exists()
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    res = json.loads((out / "results.json").read_text())
    assert res["seeds"] == [1, 2]
    for choice in ("final", "last"):
        pol = res["summary"]["policies"][choice]
        assert set(pol) == {"baseline", "advised", "hybrid", "teleoperation"}
        for p in pol.values():  # both success rules, per seed
            assert len(p["success_rate"]["per_seed"]) == 2
            assert len(p["end_pose_success_rate"]["per_seed"]) == 2
    claims = res["summary"]["claims"]["final"]
    assert claims and all({"holds", "mean", "lo", "hi", "boot_lo"} <= set(c) for c in claims)
    report = (out / "report.md").read_text()
    for text in ("88%", "aopi experiment", "strict", "end pose", "validation", "Bandwidths",
                 "effort", "paired"):
        assert text.lower() in report.lower(), text
    run = json.loads((out / "run.json").read_text())
    assert run["machine"]["cpu_count"] >= 1 and run["wall_s"] > 0
    pre = json.loads((out / "preregistration.json").read_text())
    assert pre["seeds"] == [1, 2] and pre["config"] == res["config"] and pre["claims"]


def test_same_seed_same_json(two_runs) -> None:
    """In this process (--jobs 1) and on two worker processes of a dask LocalCluster
    (--jobs 2): the same numbers, bit for bit (tests/experiment/test_experiment_dask.py
    runs them on a cluster through --scheduler)."""
    a, b = ((o / "results.json").read_bytes() for o in two_runs)
    assert a == b  # bit-identical numbers, whatever --jobs
    for name in ("baseline", "advised", "hybrid", "teleoperation"):
        assert (two_runs[1] / "seed2" / f"{name}.db").exists()  # written by the client
    run = json.loads((two_runs[1] / "run.json").read_text())
    assert run["jobs"] == 2 and run["workers"] == 2 and run["scheduler"] is None


def test_refuses_a_non_empty_out(tmp_path, capsys) -> None:
    (tmp_path / "x").write_text("x")
    assert main(["experiment", *TINY, "--out", str(tmp_path)]) == 1
    assert "not empty" in capsys.readouterr().err


def test_quick_is_one_seed_with_short_budgets_as_documented() -> None:
    from pathlib import Path

    from aopi_hw.cli import build_parser
    from aopi_hw.cli.experiment import QUICK, config_for, quick_description, seeds_for

    args = build_parser().parse_args(["experiment", "--quick"])
    cfg = config_for(args)
    assert seeds_for(args) == [1] and cfg.n_test_goals == 25
    for key, value in QUICK.items():
        assert getattr(cfg, key) == value
    doc = (Path(__file__).resolve().parents[2] / "docs" / "experiment.md").read_text()
    assert quick_description() in doc, "docs/experiment.md must state --quick's settings"


def test_default_seeds_are_the_preregistered_twenty() -> None:
    from aopi_hw.cli import build_parser
    from aopi_hw.cli.experiment import seeds_for

    assert seeds_for(build_parser().parse_args(["experiment"])) == list(range(1, 21))


def test_report_redraws_from_results_and_refuses_overlapping_merges(two_runs, tmp_path) -> None:
    from aopi_hw.experiment.report import rewrite

    rewrite(two_runs[0], tmp_path / "again")
    assert (tmp_path / "again" / "results.json").read_bytes() == (two_runs[0] / "results.json").read_bytes()
    assert (tmp_path / "again" / "fig7_intermediate.png").exists()
    with pytest.raises(ValueError, match="more than one run"):
        rewrite(two_runs, tmp_path / "merged")  # both runs hold seeds 1 and 2
