"""`aopi teach | run | evaluate | demo` end to end on the emulated robot (lockstep)."""

import json
import math

import pytest

from aopi_hw.cli import main
from aopi_hw.store.dataset import Dataset


@pytest.fixture(scope="module")
def demo_db(tmp_path_factory):
    """Three synthetic demonstrations (module-scoped: recorded once)."""
    path = tmp_path_factory.mktemp("cli") / "demos.db"
    assert main(["teach", "--sim", "--synthetic", "--demos", "3", "--seed", "4",
                 "--dataset", str(path)]) == 0
    return path


def test_teach_records_complete_demonstrations(demo_db):
    with Dataset.open(demo_db, create=False) as ds:
        runs = ds.runs(kind="demonstration")
        assert len(runs) == 3 and all(r.status == "complete" for r in runs)
        assert all(r.teacher == "synthetic" and r.n_points > 100 for r in runs)
        z, a, g = ds.training_set()
        assert len(z) == sum(r.n_points for r in runs)


def test_teach_single_goal_json(tmp_path, capsys):
    path = tmp_path / "one.db"
    assert main(["teach", "--sim", "--synthetic", "--goal", "1.5,-1.0,-0.6", "--dataset", str(path),
                 "--json"]) == 0
    (rec,) = json.loads(capsys.readouterr().out)
    assert rec["success"] and rec["status"] == "complete" and rec["goal"] == [1.5, -1.0, -0.6]


def test_run_stores_the_execution(demo_db, capsys):
    assert main(["run", "--sim", "--goal", "2.0,-1.0,-0.5", "--dataset", str(demo_db), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"final_pose", "position_error_m", "heading_error_rad", "success", "run_id"}
    with Dataset.open(demo_db, create=False) as ds:
        run = ds.run(out["run_id"])
        assert run.kind == "execution" and run.teacher == "policy" and run.n_points == out["ticks"]


def test_evaluate_table_and_json(demo_db, tmp_path, capsys):
    goals = tmp_path / "goals.csv"
    goals.write_text("x,y,theta\n1.0,-1.0,-0.5\n3.0,-2.0,-1.0\n")
    assert main(["evaluate", "--sim", "--dataset", str(demo_db), "--goals", str(goals)]) == 0
    out = capsys.readouterr().out
    assert "success" in out and "e_xy" in out
    assert main(["evaluate", "--sim", "--dataset", str(demo_db), "--random", "2", "--seed", "3",
                 "--json"]) == 0
    ev = json.loads(capsys.readouterr().out)
    assert ev["n_goals"] == 2 and 0 <= ev["success_rate"] <= ev["end_pose_success_rate"] <= 1
    for g in ev["goals"]:  # strict: ended at rest by the policy inside the bounds
        inside = g["position_error_m"] < 1.0 and g["heading_error_rad"] < math.pi / 2
        assert g["end_pose_success"] == inside
        assert g["success"] == (inside and g["end_reason"] in ("stopped", "goal_reached"))


def test_same_seed_same_result(demo_db, capsys):
    args = ["run", "--sim", "--goal", "2.5,-2.0,-0.9", "--dataset", str(demo_db), "--json",
            "--no-store", "--seed", "9"]
    assert main(args) == 0
    a = json.loads(capsys.readouterr().out)
    assert main(args) == 0
    b = json.loads(capsys.readouterr().out)
    assert a["final_pose"] == b["final_pose"] and a["ticks"] == b["ticks"]


def test_demo_json(capsys):
    assert main(["demo", "--demos", "2", "--test-goals", "2", "--seed", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["demonstrations"]) == 2 and out["evaluation"]["n_goals"] == 2
    assert out["success_rate"] == out["evaluation"]["success_rate"]
    assert out["end_pose_success_rate"] == out["evaluation"]["end_pose_success_rate"]


@pytest.mark.parametrize("argv,msg", [
    (["teach", "--sim", "--synthetic", "--goal", "1,nan,0", "--dataset", "X"], "finite"),
    (["teach", "--sim", "--synthetic", "--goal", "1,2", "--dataset", "X"], "goal"),
    (["run", "--sim", "--goal", "inf,0,0", "--dataset", "X"], "finite"),
])
def test_malformed_goals_exit_2_with_a_message(argv, msg, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2 and msg in capsys.readouterr().err.lower()
    assert not (tmp_path / "X").exists()


def test_errors_are_clear_and_change_nothing(tmp_path, capsys, demo_db):
    missing = tmp_path / "missing.db"
    assert main(["run", "--sim", "--goal", "1,0,0", "--dataset", str(missing)]) == 1
    assert "error" in capsys.readouterr().err and not missing.exists()
    foreign = tmp_path / "foreign.db"
    foreign.write_bytes(b"not a database at all" * 10)
    before = foreign.read_bytes()
    assert main(["teach", "--sim", "--synthetic", "--goal", "1,0,0", "--dataset", str(foreign)]) == 1
    assert foreign.read_bytes() == before
    empty = tmp_path / "empty.db"
    Dataset.open(empty).close()
    assert main(["run", "--sim", "--goal", "1,0,0", "--dataset", str(empty)]) == 1
    assert "no demonstration" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2\n")
    assert main(["evaluate", "--sim", "--dataset", str(demo_db), "--goals", str(bad)]) == 1
    assert "3 columns" in capsys.readouterr().err
    assert main(["run", "--goal", "1,0,0", "--dataset", str(demo_db)]) == 1  # no --sim, no bus
    assert "--sim" in capsys.readouterr().err


def test_teleop_without_a_pad_fails_before_touching_the_dataset(tmp_path, capsys, monkeypatch):
    import aopi_hw.teleop.discovery as disc
    monkeypatch.setattr(disc, "DEFAULT_JS_GLOB", str(tmp_path / "js*"), raising=False)
    path = tmp_path / "new.db"
    rc = main(["teach", "--sim", "--realtime", "--joystick", str(tmp_path / "js0"), "--goal", "1,0,0",
               "--dataset", str(path)])
    assert rc == 1 and not path.exists()
    assert "error" in capsys.readouterr().err
    rc = main(["teach", "--sim", "--joystick", "--goal", "1,0,0", "--dataset", str(path)])
    assert rc == 1 and "--realtime" in capsys.readouterr().err and not path.exists()


def test_out_of_support_zero_parks_the_robot_far_from_the_data(demo_db, capsys):
    # a goal far outside the demonstrations: with the zero fallback the policy stops at once
    args = ["run", "--sim", "--goal", "40,40,3", "--dataset", str(demo_db), "--json", "--no-store"]
    assert main(args + ["--out-of-support", "zero"]) == 0
    parked = json.loads(capsys.readouterr().out)
    assert abs(parked["final_pose"][0]) < 0.05 and parked["reason"] == "stopped"
    assert main(args) == 0
    moved = json.loads(capsys.readouterr().out)
    # the kernel fallback commands motion (with bounded kernel widths the nearest data far
    # out are demonstration starts, where the teacher turns on the spot first: it may spin)
    assert (abs(moved["final_pose"][0]) + abs(moved["final_pose"][1]) > 0.1
            or abs(moved["final_pose"][2]) > 0.1)
