"""The advising app, headless (App.run_test + Pilot): select, preview, commit, undo, errors."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np

from aopi_hw.advise.app import AdviseApp, TimelineView
from aopi_hw.dataset import Dataset

SHOTS = Path(__file__).resolve().parents[2] / "docs" / "screenshots"
SIZE = (120, 36)
RAMP = np.linspace(1.1, 2.0, 10)


def app_for(path, h, **kw):
    return AdviseApp(path, advisor="tester", sigma_inv=h.SIGMA_INV, **kw)


async def select_10_20(pilot):
    await pilot.press("left_square_bracket", "shift+right")          # start marker 0 -> 10
    await pilot.press("right_square_bracket", "home", "shift+right", "shift+right")  # end 0 -> 20
    await pilot.pause()


def shot(app, name):
    SHOTS.mkdir(parents=True, exist_ok=True)
    app.save_screenshot(filename=name, path=str(SHOTS))


def test_select_op7_preview_commit_undo(dataset_path, run_ids, h):
    async def go():
        app = app_for(dataset_path, h)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.pause()
            assert app.execution.run_id == run_ids["exec"] and app.marks == [0, h.N_EXEC]
            shot(app, "advise_main.svg")
            await select_10_20(pilot)
            assert app.marks == [10, 20]
            await pilot.press("7")
            await pilot.pause()
            assert app.op.number == 7 and app.param == "ac"
            pv = app.preview
            assert pv is not None and len(pv.selection) == 10
            np.testing.assert_allclose(pv.after_actions[:, 0], h.exec_actions()[10:20, 0] * RAMP)
            shot(app, "advise_preview.svg")
            await pilot.press("c")
            await pilot.pause()
            assert "committed" in app.message
            with Dataset.open(dataset_path, create=False) as ds:
                (rec,) = ds.advice_list()
                assert (rec.op_number, rec.parameter, rec.seg_start, rec.seg_end) == (7, "ac", 10, 20)
                pts = ds.advice_points(rec.id)
                np.testing.assert_allclose(pts["actions"][:, 0], h.exec_actions()[10:20, 0] * RAMP)
                np.testing.assert_allclose(pts["actions"][:, 1], -0.1)
                assert -rec.id in set(ds.training_set()[2].tolist())
            await pilot.press("u")
            await pilot.pause()
            assert "undone" in app.message
            with Dataset.open(dataset_path, create=False) as ds:
                assert ds.advice(rec.id).retracted
                assert -rec.id not in set(ds.training_set()[2].tolist())
    asyncio.run(go())


def test_several_advice_and_parameters(dataset_path, h):
    async def go():
        app = app_for(dataset_path, h)
        async with app.run_test(size=SIZE) as pilot:
            await select_10_20(pilot)
            await pilot.press("7", "7", "c")          # 7 twice: ac -> de
            await pilot.press("2", "p", "c")          # start turning: cw -> ccw
            await pilot.press("l")
            await pilot.pause()
            assert "left as is" in app.message
            with Dataset.open(dataset_path, create=False) as ds:
                recs = ds.advice_list()
                assert [(r.op_number, r.parameter) for r in recs] == [(7, "de"), (2, "ccw")]
                np.testing.assert_allclose(ds.advice_points(recs[1].id)["actions"][:, 1], 0.75)
            assert app.query_one("#history").option_count == 2
    asyncio.run(go())


def test_invalid_selections_give_a_message_and_change_nothing(dataset_path, h):
    before = h.file_hash(dataset_path)

    async def go():
        app = app_for(dataset_path, h)
        async with app.run_test(size=SIZE) as pilot:
            await select_10_20(pilot)
            await pilot.press("7")
            # reversed: end marker before the start marker
            await pilot.press("right_square_bracket", "home", "c")
            await pilot.pause()
            assert "reversed" in app.message and "not committed" in app.message
            assert app.preview is None
            shot(app, "advise_invalid.svg")
            # empty: end marker on the start marker
            await pilot.press("shift+right")
            await pilot.press("c")
            await pilot.pause()
            assert app.marks == [10, 10] and "empty" in app.message
            # out of range, typed: refused, markers unchanged
            await pilot.press("s")
            await pilot.pause()
            inp = app.screen.query_one("#prompt")
            inp.value = "30:99"
            await pilot.press("enter")
            await pilot.pause()
            assert "out of range" in app.message and app.marks == [10, 10]
            # commit without an operator
            app.op = None
            await pilot.press("c")
            await pilot.pause()
            assert "pick an operator" in app.message
    asyncio.run(go())
    assert h.file_hash(dataset_path) == before


def test_typed_segment_and_mouse(dataset_path, h):
    async def go():
        app = app_for(dataset_path, h)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("s")
            await pilot.pause()
            app.screen.query_one("#prompt").value = "5:25"
            await pilot.press("enter")
            await pilot.pause()
            assert app.marks == [5, 25]
            tl = app.query_one("#tl_v", TimelineView)
            width = tl.content_size.width
            await pilot.press("left_square_bracket")
            # border 1 cell; click the middle column of the chart: point ~ n/2
            await pilot.click("#tl_v", offset=(1 + width // 2, 2))
            await pilot.pause()
            assert abs(app.marks[0] - h.N_EXEC // 2) <= 1
            await pilot.click("#path", offset=(5, 5))
            await pilot.pause()
            assert 0 <= app.marks[0] <= h.N_EXEC
    asyncio.run(go())


def test_op0_goal_prompt(dataset_path, h):
    async def go():
        app = app_for(dataset_path, h)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("0")
            await pilot.pause()
            assert app.op.number == 0 and app.param is None and app.preview is not None
            await pilot.press("p")
            await pilot.pause()
            app.screen.query_one("#prompt").value = "1,2"
            await pilot.press("enter")
            await pilot.pause()
            assert "goal" in app.message and app.param is None
            await pilot.press("p")
            await pilot.pause()
            app.screen.query_one("#prompt").value = "1.0,-0.5,0.3"
            await pilot.press("enter")
            await pilot.pause()
            assert app.param == (1.0, -0.5, 0.3)
            await pilot.press("c")
            await pilot.pause()
        with Dataset.open(dataset_path, create=False) as ds:
            (rec,) = ds.advice_list()
            assert rec.op_number == 0 and rec.parameter == [1.0, -0.5, 0.3]
    asyncio.run(go())


def test_next_execution_with_a_fake_executor(dataset_path, run_ids, h):
    calls = []

    def executor():
        # a fake robot: copy the execution as a new run (in the worker thread, own connection)
        with Dataset.open(dataset_path, create=False) as ds:
            info, pts = ds.run(run_ids["exec"]), ds.points(run_ids["exec"])
            rec = ds.begin_run("execution", "policy", (1.0, -1.0, 0.0), info.start_pose, "rmp200")
            rec.append_many([(pts.t_s[k], pts.observations[k], pts.actions[k] * 0.5, pts.poses[k])
                             for k in range(20)])
            rec.finish()
        calls.append(rec.run_id)
        return rec.run_id

    async def go():
        app = app_for(dataset_path, h, executor=executor)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.press("n")
            await app.workers.wait_for_complete()
            await pilot.pause()
            assert calls and app.execution.run_id == calls[0]
            assert len(app.execution) == 20 and app.marks == [0, 20]
            assert "executed" in app.message
        no_exec = app_for(dataset_path, h)
        async with no_exec.run_test(size=SIZE) as pilot:
            await pilot.press("n")
            await pilot.pause()
            assert "no practice loop" in no_exec.message
    asyncio.run(go())
