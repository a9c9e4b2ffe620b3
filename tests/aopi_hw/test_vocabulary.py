"""One vocabulary (issue 27): a run's status is RunStatus everywhere, the dataset's SQL CHECK
is generated from it, and the session's one MotionLimits is what the operators clip to."""

from __future__ import annotations

import re
import sqlite3

import pytest

from aopi_hw.store.dataset import Dataset
from aopi_hw.store.ending import END_STATUSES, RunStatus
from aopi_hw.store.records import RUN_KINDS, TEACHERS


def _check_values(path, column: str = "status") -> set[str]:
    con = sqlite3.connect(path)
    try:
        (sql,) = con.execute("SELECT sql FROM sqlite_master WHERE name = 'runs'").fetchone()
    finally:
        con.close()
    listed = re.search(rf"{column} IN \(([^)]*)\)", sql).group(1)
    return {v.strip().strip("'") for v in listed.split(",")}


def test_the_status_check_is_the_enum(tmp_path):
    path = tmp_path / "d.db"
    with Dataset.open(path):
        pass
    assert _check_values(path) == {s.value for s in RunStatus}
    assert _check_values(path, "kind") == set(RUN_KINDS)
    assert _check_values(path, "teacher") == set(TEACHERS)
    # a status outside the enum cannot be written, even by hand
    con = sqlite3.connect(path)
    with pytest.raises(sqlite3.IntegrityError):
        con.execute("INSERT INTO runs (kind, teacher, goal_x_m, goal_y_m, goal_theta_rad, "
                    "start_x_m, start_y_m, start_theta_rad, robot_model, software_version, "
                    "created_utc, status) VALUES ('execution', 'policy', 0, 0, 0, 0, 0, 0, "
                    "'rmp200', 'x', 'now', 'finished')")
    con.close()


def test_statuses_read_back_as_the_enum_and_print_as_their_value(tmp_path):
    with Dataset.open(tmp_path / "d.db") as ds:
        rec = ds.begin_run("demonstration", "human", (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), "rmp200")
        rec.finish(RunStatus.ABORTED)
        info = ds.run(rec.run_id)
        assert info.status is RunStatus.ABORTED
        assert info.status == "aborted" and f"{info.status}" == "aborted"
        assert [r.id for r in ds.runs(status=RunStatus.ABORTED)] == [rec.run_id]
        assert [r.id for r in ds.runs(status="aborted")] == [rec.run_id]
    assert RunStatus.RECORDING not in END_STATUSES and RunStatus.INTERRUPTED not in END_STATUSES
