"""`aopi show`, `aopi export` and `aopi evaluate --plot` through the CLI, on lockstep runs.

Exports are read back with the libraries that wrote them (rosbags; csv; numpy) and, for the
bag, independently with Foxglove's `mcap` reader and `mcap-ros2-support` decoder, and compared
point by point with what the dataset holds and what the raw CAN log holds."""

import csv
import hashlib
import json
import math
from pathlib import Path

import can
import numpy as np
import pytest

from aopi_hw.cli import main
from aopi_hw.store.dataset import Dataset
from aopi_hw.store.export import run_time_base_ns, topics_for

rosbags = pytest.importorskip("rosbags", reason="the export extra is not installed")


def _snapshot(directory: Path) -> dict[str, str]:
    """Every file in ``directory`` and the sha256 of its bytes."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(directory.iterdir()) if p.is_file()}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A demonstration and an execution with raw CAN logs, and an execution without."""
    d = tmp_path_factory.mktemp("export")
    db = d / "D.db"
    assert main(["teach", "--sim", "--synthetic", "--demos", "1", "--seed", "3",
                 "--dataset", str(db), "--can-log", str(d / "demo.log")]) == 0
    assert main(["run", "--sim", "--goal", "1.0,-0.5,-0.4", "--dataset", str(db),
                 "--can-log", str(d / "run.log"), "--json"]) == 0
    assert main(["run", "--sim", "--goal", "1.5,-1.0,-0.4", "--dataset", str(db), "--json"]) == 0
    with Dataset.open(db, create=False) as ds:
        ids = [r.id for r in ds.runs()]
    out = d / "out"
    out.mkdir()
    return {"db": db, "dir": d, "out": out, "demo": ids[0], "run": ids[1], "nolog": ids[2]}


def _points(db, run_id):
    with Dataset.open(db, create=False) as ds:
        return ds.run(run_id), ds.points(run_id)


def _theta(q) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def test_runs_record_their_can_log_and_start_time(runs):
    info, _ = _points(runs["db"], runs["run"])
    assert info.meta["can_log"] == str((runs["dir"] / "run.log").resolve())
    assert info.meta["can_log_timebase"] == "clock"
    assert isinstance(info.meta["clock_start_s"], float)
    nolog, _ = _points(runs["db"], runs["nolog"])
    assert "can_log" not in nolog.meta


def test_rosbag2_export_reads_back_point_by_point(runs, capsys):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from aopi_hw.store.export import CAN_FRAME_MSG

    before = _snapshot(runs["dir"])
    out = runs["out"] / "bag_run"
    assert main(["export", "--dataset", str(runs["db"]), "--run", str(runs["run"]),
                 "--format", "rosbag2", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert _snapshot(runs["dir"]) == before  # the dataset (and its directory) untouched
    assert sorted(p.suffix for p in out.iterdir()) == [".mcap", ".yaml"]

    info, pts = _points(runs["db"], runs["run"])
    topics = topics_for(info.id)
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(CAN_FRAME_MSG, "can_msgs/msg/Frame"))
    got: dict[str, list] = {}
    with Reader(out) as reader:
        assert reader.connections and {c.topic for c in reader.connections} == set(topics.values())
        for conn, t_ns, raw in reader.messages():
            got.setdefault(conn.topic, []).append((t_ns, store.deserialize_cdr(raw, conn.msgtype)))
    n = len(pts.t_s)
    base = run_time_base_ns(info)
    for role in ("odom", "true_odom", "cmd_vel", "measured_vel"):
        assert len(got[topics[role]]) == n, role
        assert f"{topics[role]}: {n} messages" in printed
    for k in range(n):
        t_ns, odom = got[topics["odom"]][k]
        assert t_ns == base + round(pts.t_s[k] * 1e9)
        assert odom.header.frame_id == "odom" and odom.child_frame_id == "base_link"
        assert odom.pose.pose.position.x == pts.poses[k, 0]
        assert odom.pose.pose.position.y == pts.poses[k, 1]
        assert math.isclose(_theta(odom.pose.pose.orientation),
                            math.remainder(pts.poses[k, 2], 2 * math.pi), abs_tol=1e-9)
        assert (odom.twist.twist.linear.x, odom.twist.twist.angular.z) == tuple(pts.measured[k])
        _, true = got[topics["true_odom"]][k]
        tp = pts.extra[k]["true_pose"]
        assert (true.pose.pose.position.x, true.pose.pose.position.y) == (tp[0], tp[1])
        _, cmd = got[topics["cmd_vel"]][k]
        assert (cmd.linear.x, cmd.angular.z) == tuple(pts.commanded[k])
        _, meas = got[topics["measured_vel"]][k]
        assert (meas.linear.x, meas.angular.z) == tuple(pts.measured[k])

    # the raw frames: exactly the log's frames within the run, in order, bytes equal
    start = info.meta["clock_start_s"]
    end = start + pts.t_s[-1] + 0.1
    logged = [m for m in can.LogReader(str(runs["dir"] / "run.log")) if start <= m.timestamp <= end]
    frames = got[topics["can"]]
    assert len(frames) == len(logged) > 1000
    assert {f.header.frame_id for _, f in frames} == {"rx", "tx"}
    for (t_ns, f), m in zip(frames, logged, strict=True):
        assert f.id == m.arbitration_id and f.dlc == m.dlc
        assert bytes(f.data[:m.dlc]) == bytes(m.data)
        assert f.header.frame_id == ("rx" if m.is_rx else "tx")
        assert t_ns == base + round((m.timestamp - start) * 1e9)
    # commands the driver sent are in the bag as tx 0x413 frames
    assert sum(1 for _, f in frames if f.header.frame_id == "tx" and f.id == 0x413) >= n - 1


def test_rosbag2_opens_with_foxglove_mcap_reader(runs):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = runs["out"] / "bag_mcap"
    assert main(["export", "--dataset", str(runs["db"]), "--run", str(runs["demo"]),
                 "--format", "rosbag2", "--out", str(out)]) == 0
    (mcap_file,) = out.glob("*.mcap")
    info, pts = _points(runs["db"], runs["demo"])
    topics = topics_for(info.id)
    odom = []
    n_can = 0
    with open(mcap_file, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, _message, decoded in reader.iter_decoded_messages():
            if channel.topic == topics["odom"]:
                assert schema.name == "nav_msgs/msg/Odometry"
                odom.append(decoded)
            elif channel.topic == topics["can"]:
                assert schema.name == "can_msgs/msg/Frame"
                n_can += 1
    assert len(odom) == len(pts.t_s) and n_can > 1000
    for k, m in enumerate(odom):
        assert (m.pose.pose.position.x, m.pose.pose.position.y) == tuple(pts.poses[k, :2])


def test_run_without_can_log_says_so(runs, capsys):
    from rosbags.rosbag2 import Reader

    out = runs["out"] / "bag_nolog"
    assert main(["export", "--dataset", str(runs["db"]), "--run", str(runs["nolog"]),
                 "--format", "rosbag2", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"run {runs['nolog']} has no raw CAN log" in printed
    with Reader(out) as reader:
        assert topics_for(runs["nolog"])["can"] not in {c.topic for c in reader.connections}


def test_csv_export_of_one_run_reads_back_exactly(runs):
    out = runs["out"] / "csv_run"
    assert main(["export", "--dataset", str(runs["db"]), "--run", str(runs["run"]),
                 "--format", "csv", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["advice.csv", "advice_points.csv",
                                                     "points.csv", "run_changes.csv", "runs.csv"]
    info, pts = _points(runs["db"], runs["run"])
    with open(out / "runs.csv", newline="") as fh:
        (row,) = list(csv.DictReader(fh))
    assert int(row["id"]) == info.id and json.loads(row["meta_json"]) == info.meta
    with open(out / "points.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(pts.t_s)
    for k, r in enumerate(rows):
        assert int(r["run_id"]) == info.id and int(r["idx"]) == k
        assert float(r["t_s"]) == pts.t_s[k]
        assert [float(r[c]) for c in ("x_m", "y_m", "theta_rad")] == pts.poses[k].tolist()
        assert [float(r[c]) for c in ("cmd_v_mps", "cmd_w_radps")] == pts.commanded[k].tolist()
        assert [float(r[c]) for c in ("meas_v_mps", "meas_w_radps")] == pts.measured[k].tolist()
        assert json.loads(r["extra_json"]) == pts.extra[k]


def test_npz_exports_one_run_and_the_whole_dataset(runs):
    one = runs["out"] / "run.npz"
    assert main(["export", "--dataset", str(runs["db"]), "--run", str(runs["demo"]),
                 "--format", "npz", "--out", str(one)]) == 0
    info, pts = _points(runs["db"], runs["demo"])
    with np.load(one, allow_pickle=False) as z:
        assert z["runs.id"].tolist() == [info.id]
        assert np.array_equal(z["points.x_m"], pts.poses[:, 0])
        assert np.array_equal(z["points.meas_w_radps"], pts.measured[:, 1])
        assert "train.Z" not in z.files
    whole = runs["out"] / "all.npz"
    assert main(["export", "--dataset", str(runs["db"]), "--format", "npz", "--out", str(whole)]) == 0
    with np.load(whole, allow_pickle=False) as z, Dataset.open(runs["db"], create=False) as ds:
        assert z["runs.id"].tolist() == [r.id for r in ds.runs()]
        assert len(z["points.run_id"]) == sum(r.n_points for r in ds.runs())
        assert np.array_equal(z["train.Z"], ds.training_set()[0])


@pytest.mark.parametrize("argv, message", [
    (["--run", "999", "--format", "csv"], "no run with id 999"),
    (["--format", "rosbag2"], "exists"),
])
def test_export_bad_input_writes_nothing(runs, capsys, argv, message):
    target = runs["out"] / "taken"
    if message == "exists":
        target.mkdir(exist_ok=True)
    before = sorted(p.name for p in runs["out"].iterdir())
    db_before = _snapshot(runs["dir"])
    assert main(["export", "--dataset", str(runs["db"]), *argv, "--out", str(target)]) == 1
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in runs["out"].iterdir()) == before  # no partial output
    assert _snapshot(runs["dir"]) == db_before
    if message == "exists":
        assert not any(target.iterdir())


def test_export_of_a_missing_dataset_creates_nothing(tmp_path, capsys):
    assert main(["export", "--dataset", str(tmp_path / "none.db"), "--format", "csv",
                 "--out", str(tmp_path / "o")]) == 1
    assert "does not exist" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


#: matplotlib's tab: colours of the paths: blue (odometry), orange (true), green/red (eval)
PATH_COLOURS = ((0x1F, 0x77, 0xB4), (0xFF, 0x7F, 0x0E), (0x2C, 0xA0, 0x2C), (0xD6, 0x27, 0x28))


def _png_is_a_real_figure(path: Path) -> None:
    import matplotlib.image as mpimg

    assert path.stat().st_size > 20_000
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 500
    flat = img[..., :3].reshape(-1, 3)
    assert len(np.unique(np.round(flat, 2), axis=0)) > 20  # lines, text, colours: not blank
    # a path is drawn: many pixels in the paths' colours
    drawn = sum(int(np.sum(np.all(np.abs(flat - np.array(c) / 255.0) < 0.05, axis=1)))
                for c in PATH_COLOURS)
    assert drawn > 100


def test_show_prints_the_summary_and_writes_the_figure(runs, capsys):
    before = _snapshot(runs["dir"])
    png = runs["out"] / "show.png"
    assert main(["show", str(runs["run"]), "--dataset", str(runs["db"]), "--out", str(png)]) == 0
    out = capsys.readouterr().out
    assert _snapshot(runs["dir"]) == before
    info, pts = _points(runs["db"], runs["run"])
    assert f"run {info.id}: execution by policy" in out
    assert f"{len(pts.t_s)} points" in out and "strict success" in out and "position error" in out
    _png_is_a_real_figure(png)
    assert main(["show", str(runs["run"]), "--dataset", str(runs["db"]), "--no-plot", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    tp = pts.extra[-1]["true_pose"]
    assert d["pose_source"] == "true" and d["final_pose"] == tp
    assert math.isclose(d["position_error_m"], math.hypot(info.goal[0] - tp[0], info.goal[1] - tp[1]))
    assert d["n_points"] == len(pts.t_s) and d["figure"] is None


def test_show_bad_input(runs, capsys):
    assert main(["show", "999", "--dataset", str(runs["db"]), "--out", str(runs["out"] / "x.png")]) == 1
    assert "no run with id 999" in capsys.readouterr().err
    assert not (runs["out"] / "x.png").exists()
    assert main(["show", str(runs["run"]), "--dataset", str(runs["db"]), "--out",
                 str(runs["out"] / "x.jpg")]) == 1
    assert ".png" in capsys.readouterr().err
    assert main(["show", str(runs["run"]), "--dataset", str(runs["db"]), "--out",
                 str(runs["out"] / "no" / "x.png")]) == 1
    err = capsys.readouterr().err
    assert "does not exist" in err and len(err.strip().splitlines()) == 1
    assert main(["evaluate", "--sim", "--dataset", str(runs["db"]), "--random", "1",
                 "--plot", str(runs["out"] / "no" / "e.png")]) == 1
    assert "does not exist" in capsys.readouterr().err
    assert not (runs["out"] / "no").exists()


def test_evaluate_plot_draws_every_path(runs, capsys):
    png = runs["out"] / "eval.png"
    assert main(["evaluate", "--sim", "--dataset", str(runs["db"]), "--random", "2", "--seed", "5",
                 "--plot", str(png)]) == 0
    _png_is_a_real_figure(png)


def test_run_prints_the_heading_wrapped(tmp_path, capsys):
    db = tmp_path / "two.db"
    assert main(["teach", "--sim", "--synthetic", "--demos", "2", "--seed", "1",
                 "--dataset", str(db), "--json"]) == 0
    capsys.readouterr()
    argv = ["run", "--sim", "--goal", "1.0,-1.5,-1.0", "--dataset", str(db), "--no-store"]
    assert main([*argv, "--json"]) == 0
    raw = json.loads(capsys.readouterr().out)["final_pose"][2]
    assert abs(raw) > math.pi      # this execution circles: the raw heading has wound up
    assert main(argv) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("final pose"))
    printed = float(line.split("(")[1].split(")")[0].split(",")[2])
    assert -math.pi < printed <= math.pi
    assert printed == pytest.approx(math.remainder(raw, 2 * math.pi), abs=1e-3)
