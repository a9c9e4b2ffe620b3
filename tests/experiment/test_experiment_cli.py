"""``aopi experiment``: the tiny run (tests/experiment/conftest.py) writes every output; the
report redraws from results.json. (The same numbers on a cluster:
tests/experiment/test_experiment_dask.py.)"""

from __future__ import annotations

import json

import pytest

from aopi_hw.cli import SUBCOMMANDS, main

from .conftest import DATASETS, TINY_ARGS

pytestmark = pytest.mark.xdist_group("tiny_experiment")


def test_registered() -> None:
    assert SUBCOMMANDS["experiment"] == "aopi_hw.cli.experiment"


def test_tiny_run_writes_all_outputs(tiny_experiment) -> None:
    out = tiny_experiment
    for name in ("results.json", "run.json", "report.md", "preregistration.json",
                 "fig5_success.png", "fig6_final_errors.png", "fig7_intermediate.png",
                 "fig8_dataset_size.png"):
        assert (out / name).stat().st_size > 0, name
    for seed in (1, 2):
        for name in DATASETS:
            assert (out / f"seed{seed}" / f"{name}.db").exists()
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
    assert run["jobs"] == 1 and run["workers"] == 1 and run["scheduler"] is None
    pre = json.loads((out / "preregistration.json").read_text())
    assert pre["seeds"] == [1, 2] and pre["config"] == res["config"] and pre["claims"]


def test_refuses_a_non_empty_out(tmp_path, capsys) -> None:
    (tmp_path / "x").write_text("x")
    assert main(["experiment", *TINY_ARGS, "--out", str(tmp_path)]) == 1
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


def test_report_redraws_from_results_and_refuses_overlapping_merges(tiny_experiment,
                                                                   tmp_path) -> None:
    import shutil

    from aopi_hw.experiment.report import rewrite

    rewrite(tiny_experiment, tmp_path / "again")
    assert (tmp_path / "again" / "results.json").read_bytes() == \
        (tiny_experiment / "results.json").read_bytes()
    assert (tmp_path / "again" / "fig7_intermediate.png").exists()
    copy = tmp_path / "copy"
    shutil.copytree(tiny_experiment, copy)
    with pytest.raises(ValueError, match="more than one run"):
        rewrite([tiny_experiment, copy], tmp_path / "merged")  # both hold seeds 1 and 2
