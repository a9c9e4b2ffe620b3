"""The practice loop (section IV-B): goals without replacement, injected executor, re-derivation."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from aopi_hw.advise.app import AdviseApp
from aopi_hw.advise.core import Advising, Selection
from aopi_hw.advise.practice import PracticeExhausted, PracticeLoop, practice_goals
from aopi_hw.cli import build_parser, main
from aopi_hw.learning.observation import PAPER_GOAL_BOUNDS, observe_batch
from aopi_hw.store.dataset import Dataset


class FakeRobot:
    """Executes by writing a short straight run towards the goal; remembers what it was given."""

    def __init__(self) -> None:
        self.requests = []

    def __call__(self, req) -> int:
        self.requests.append(req)
        a = req.policy.predict_batch(np.zeros((1, 3)))  # the derived policy is usable
        assert a.shape == (1, 2)
        s = np.linspace(0, 0.5, 12)[:, None]
        poses = np.hstack([s * req.goal[0], s * req.goal[1], s * 0])
        rec = req.dataset.begin_run("execution", "policy", req.goal, poses[0], "rmp200")
        z = observe_batch(poses, req.goal)
        rec.append_many([(k / 30, z[k], (0.3, 0.0), poses[k]) for k in range(12)])
        rec.finish()
        return rec.run_id


def derive_counting(seen):
    def derive(ds):
        from aopi_hw.learning.derive import derive_policy
        seen.append(len(ds.training_set()[0]))
        return derive_policy(ds, sigma_inv=(1.0, 1.0, 1.0))
    return derive


def test_practice_goals_are_uniform_within_the_papers_bounds():
    g = practice_goals(7, 500)
    b = np.asarray(PAPER_GOAL_BOUNDS)
    assert g.shape == (500, 3) and np.all(g >= b[:, 0]) and np.all(g <= b[:, 1])
    np.testing.assert_array_equal(g, practice_goals(7, 500))


def test_loop_draws_without_replacement_executes_and_rederives(dataset_path):
    goals = practice_goals(1, 6)
    robot, seen = FakeRobot(), []
    loop = PracticeLoop(dataset_path, goals, robot, runs=4, seed=2, derive=derive_counting(seen))
    assert loop.runs == 4 and loop.remaining == 4
    steps = []
    for i in range(4):
        steps.append(loop.next_execution())
        if i == 1:  # advice between cycles reaches the next derivation
            with Dataset.open(dataset_path, create=False) as ds:
                adv = Advising(ds, sigma_inv=(1, 1, 1))
                adv.commit(adv.load(), 8, None, Selection(0, 12))
    used = [tuple(s.goal) for s in steps]
    assert len(set(used)) == 4 and all(any(np.allclose(u, g) for g in goals) for u in used)
    assert [r.goal for r in robot.requests] == used and [r.index for r in robot.requests] == [0, 1, 2, 3]
    assert seen == [60, 60, 72, 72]
    assert loop.remaining == 0 and loop.next_goal() is None
    with pytest.raises(PracticeExhausted, match="all 4 goals"):
        loop.next_execution()
    with Dataset.open(dataset_path, create=False) as ds:
        assert [r.id for r in ds.runs(kind="execution")][-4:] == [s.run_id for s in steps]
    # all goals of the set are used exactly once when runs = set size
    loop2 = PracticeLoop(dataset_path, goals, FakeRobot(), seed=5, derive=derive_counting([]))
    assert sorted(loop2.order) == list(range(6))


def test_loop_rejects_bad_sizes(dataset_path):
    with pytest.raises(ValueError, match="1..3"):
        PracticeLoop(dataset_path, practice_goals(0, 3), FakeRobot(), runs=4)
    with pytest.raises(ValueError, match="no goals"):
        PracticeLoop(dataset_path, np.zeros((0, 3)), FakeRobot())


def test_stop_reaches_the_running_loop(dataset_path):
    stopped = []

    def execute(req):
        req.on_loop(SimpleNamespace(request_stop=stopped.append))
        loop.stop()
        return FakeRobot()(req)

    loop = PracticeLoop(dataset_path, practice_goals(0, 1), execute, derive=derive_counting([]))
    loop.next_execution()
    assert stopped == ["advisor"]
    loop.stop()  # nothing running: no effect
    assert stopped == ["advisor"]


def test_app_in_the_practice_loop(dataset_path, h):
    robot = FakeRobot()
    loop = PracticeLoop(dataset_path, practice_goals(3, 2), robot, derive=derive_counting([]))

    async def go():
        app = AdviseApp(dataset_path, executor=loop, execute_on_start=True, sigma_inv=h.SIGMA_INV)
        async with app.run_test(size=(120, 36)) as pilot:
            await app.workers.wait_for_complete()
            await pilot.pause()
            assert app.execution.run_id == loop.steps[0].run_id and len(app.execution) == 12
            await pilot.press("5", "c", "n")
            await app.workers.wait_for_complete()
            await pilot.pause()
            assert app.execution.run_id == loop.steps[1].run_id
            await pilot.press("n")
            await app.workers.wait_for_complete()
            await pilot.pause()
            assert "practice set is done" in app.message
    asyncio.run(go())
    assert len(robot.requests) == 2


def test_practice_cli_wiring(dataset_path, monkeypatch, capsys):
    robot = FakeRobot()
    monkeypatch.setattr("aopi_hw.cli.practice.make_executor", lambda args: robot)

    def fake_run(self):  # the advisor presses n twice
        self.executor()
        self.executor()
    monkeypatch.setattr(AdviseApp, "run", fake_run)
    rc = main(["practice", "--sim", "--dataset", str(dataset_path), "--runs", "2", "--practice-set", "5"])
    assert rc == 0 and "2 of 2 goals executed" in capsys.readouterr().out
    assert len(robot.requests) == 2
    assert main(["practice", "--sim", "--dataset", str(dataset_path), "--runs", "3", "--practice-set", "2"]) == 1
    assert "at least --runs" in capsys.readouterr().err


def test_practice_on_the_emulator(tmp_path, h):
    """End to end: synthetic demonstrations, then the app executes on the emulated robot."""
    from aopi_hw.cli.practice import build_loop

    db = tmp_path / "sim.db"
    assert main(["teach", "--sim", "--synthetic", "--demos", "2", "--seed", "1", "--dataset", str(db),
                 "--json"]) == 0
    args = build_parser().parse_args(["practice", "--sim", "--dataset", str(db), "--runs", "1", "--seed", "4"])
    loop = build_loop(args)

    async def go():
        app = AdviseApp(db, executor=loop, execute_on_start=True)
        async with app.run_test(size=(120, 36)) as pilot:
            await app.workers.wait_for_complete()
            await pilot.pause()
            assert app.execution is not None and app.execution.run_id == loop.steps[0].run_id, app.message
            n = len(app.execution)
            assert len(app._live) == n  # every tick reached the app's live path
            await pilot.press("right_square_bracket", "end", "shift+left", "shift+left", "shift+left", "7", "p")
            await pilot.pause()
            await app.workers.wait_for_complete()
            await pilot.pause()
            assert app.preview is not None and app.param == "de"
            shot = Path(app.save_screenshot(filename="advise_practice.svg", path=str(tmp_path)))
            assert "operators" in shot.read_text(encoding="utf-8")
            await pilot.press("c")
            await pilot.pause()
            assert "committed" in app.message
            return n
    n = asyncio.run(go())
    with Dataset.open(db, create=False) as ds:
        (rec,) = ds.advice_list()
        assert (rec.op_number, rec.parameter, rec.seg_start, rec.seg_end) == (7, "de", 0, n - 30)
        run = ds.run(loop.steps[0].run_id)
        assert run.kind == "execution" and run.meta["purpose"] == "practice"
    json.dumps(loop.steps[0].goal)
