"""The advising terminal's size limits, zoom, markers, title, busy preview and live path
(headless, App.run_test + Pilot).

MIN_SIZE is measured here: at it every pane shows its content; one column or one row less
and some pane cannot (checked with the "too small" message taken away), so the app shows the
message there instead of empty boxes."""

from __future__ import annotations

import asyncio
import threading

import numpy as np
import pytest
from rich.console import Console

from aopi_hw.advise.app import (
    COMPACT_BELOW,
    MIN_SIZE,
    AdviseApp,
    PathView,
    TimelineView,
)
from aopi_hw.advise.plot import actions_table


def app_for(path, h, **kw):
    return AdviseApp(path, advisor="tester", sigma_inv=h.SIGMA_INV, **kw)


async def settle(app, pilot):
    await pilot.pause()
    await app.workers.wait_for_complete()
    await pilot.pause()


def preview_table_width() -> int:
    """Columns the preview's table needs for typical values (signs, two decimals)."""
    a = np.array([[-0.25, -0.35]] * 3)
    t = actions_table(np.arange(1348, 1351), np.zeros(3), a, a * 1.5, a, a * 1.2)  # 45 s runs
    return Console(width=400).measure(t).maximum


def problems(app) -> list[str]:
    """What does not show its content at the current size."""
    out = []
    path = app.query_one(PathView).content_size
    if path.width < 30 or path.height < 6:
        out.append(f"path {path}")
    for tl in app.query(TimelineView):
        c = tl.content_size
        if c.height < 4 or c.width < 24:  # label, 2 chart rows, markers
            out.append(f"timeline {tl.id} {c}")
    ops = app.query_one("#ops").content_size
    if ops.height < 9 or ops.width < len("7 transl. [ac/de]celeration"):
        out.append(f"operators {ops}")
    pv = app.query_one("#preview").content_size
    if pv.width < preview_table_width() or pv.height < 8:
        out.append(f"preview {pv}")
    if not app.screen.has_class("compact"):
        if app.query_one("#marks").content_size.height < 2:
            out.append("marks")
        if app.query_one("#history").content_size.width < 20:
            out.append("history")
    if app.query_one("#status").content_size.height < 1:
        out.append("status")
    return out


def test_min_size_is_the_smallest_that_shows_everything(dataset_path, h):
    w, hgt = MIN_SIZE

    async def go():
        app = app_for(dataset_path, h)
        async with app.run_test(size=MIN_SIZE) as pilot:
            await settle(app, pilot)
            assert not app.too_small and problems(app) == []
            for size in ((w - 1, hgt), (w, hgt - 1)):
                await pilot.resize_terminal(*size)
                await pilot.pause()
                assert app.too_small
                msg = app.query_one("#toosmall")
                assert msg.display and f"needs at least {w}x{hgt}" in str(msg.render())
                assert not app.query_one("#top").display
                app.screen.remove_class("too-small")   # what it would draw instead
                await pilot.pause()
                assert problems(app), f"{size} would be usable too: MIN_SIZE is not the minimum"
            await pilot.resize_terminal(*COMPACT_BELOW)   # the full layout from here on
            await pilot.pause()
            assert not app.too_small and not app.screen.has_class("compact")
            assert problems(app) == []
            for size in ((COMPACT_BELOW[0] - 1, 40), (130, COMPACT_BELOW[1] - 1)):
                app.screen.remove_class("compact")          # the full layout is too big here
                await pilot.resize_terminal(*size)
                await pilot.pause()
                app.screen.remove_class("compact")
                await pilot.pause()
                assert problems(app), f"the full layout fits {size}: COMPACT_BELOW is too big"
    asyncio.run(go())


def test_compact_layout_between_min_and_comfortable(dataset_path, h):
    async def go():
        app = app_for(dataset_path, h)
        async with app.run_test(size=(MIN_SIZE[0], COMPACT_BELOW[1] - 1)) as pilot:
            await settle(app, pilot)
            assert app.screen.has_class("compact") and not app.too_small
            assert not app.query_one("#history").display
            await pilot.press("left_square_bracket", "shift+right", "5", "c")
            await settle(app, pilot)
            assert "committed" in app.message
            assert "1 advice in D" in str(app.query_one("#preview").border_subtitle)
            await pilot.press("u")          # no list: undoes the latest advice of the run
            await settle(app, pilot)
            assert "undone" in app.message
            assert str(app.query_one(PathView).border_subtitle).startswith("[ 10")
    asyncio.run(go())


def test_zoom_cycles_and_fits_the_selection(dataset_path, h):
    async def go():
        app = app_for(dataset_path, h)
        async with app.run_test(size=(120, 36)) as pilot:
            await settle(app, pilot)
            path = app.query_one(PathView)
            whole = path._transform.scale
            await pilot.press("left_square_bracket", "shift+right")           # [10, 40)
            await pilot.press("right_square_bracket", "home", "shift+right", "right", "right",
                              "right", "right", "right")                        # [10, 15)
            await pilot.press("z")
            await settle(app, pilot)
            assert path.zoom == "selection" and "zoom selection" in str(path.border_title)
            assert path._transform.scale > 1.8 * whole   # five points (0.5 m at least) fill it
            await pilot.press("z")
            await settle(app, pilot)
            assert path.zoom == "goal"
            await pilot.press("z")
            await settle(app, pilot)
            assert path.zoom == "run" and path._transform.scale == pytest.approx(whole)
    asyncio.run(go())


def test_title_says_how_the_run_ended(dataset_path, h):
    async def go():
        app = app_for(dataset_path, h)
        async with app.run_test(size=(120, 36)) as pilot:
            await settle(app, pilot)
            t = app.sub_title
            assert f"run {app.execution.run_id} (execution" in t
            assert "e_xy" in t and "e_θ" in t and "ended" in t
            assert ("success" in t) or ("failure" in t)
    asyncio.run(go())


def test_busy_indicator_while_the_preview_re_derives(dataset_path, h, monkeypatch):
    import aopi_hw.advise.app as app_mod

    release = threading.Event()
    started = threading.Event()
    real = app_mod.compute_preview

    def slow(req, cancelled=None):   # a long selection on a big D, held until released
        started.set()
        release.wait(10)
        return real(req, cancelled)

    monkeypatch.setattr(app_mod, "compute_preview", slow)

    async def go():
        app = app_for(dataset_path, h)
        async with app.run_test(size=(120, 36)) as pilot:
            await pilot.press("7")
            await pilot.pause()
            assert started.wait(5)
            await pilot.pause()
            assert app.preview_busy and app.preview is None
            assert app.query_one("#preview").loading
            await pilot.press("right")          # the UI still answers while it works
            await pilot.pause()
            assert app.marks == [1, h.N_EXEC]  # the key was handled, not blocked by the work
            release.set()
            await settle(app, pilot)
            assert not app.preview_busy and app.preview is not None
    asyncio.run(go())


def test_markers_never_hide_start_final_or_goal():
    from aopi_hw.advise.plot import path_view

    t = np.linspace(0, 2 * np.pi, 200)           # a loop back to where it started
    poses = np.column_stack([np.sin(t), 1 - np.cos(t), t])
    for zoom in ("run", "selection", "goal"):
        text, _ = path_view(poses, np.full(200, 0.3), (0.0, 0.0, 0.0), 40, 12,
                            selection=(0, 200), markers=(0, 200), zoom=zoom)
        s = text.plain
        for ch in "SFG[]":
            assert s.count(ch) == 1, (zoom, ch, s)


def test_selected_segment_is_drawn_thick_and_only_when_it_is_a_part():
    from aopi_hw.advise.plot import SELECTION_STYLE, path_view

    poses = np.column_stack([np.linspace(0, 2, 60), np.zeros(60), np.zeros(60)])
    part, _ = path_view(poses, np.full(60, 0.3), (2.0, 1.0, 0.0), 40, 12, selection=(20, 40))
    whole, _ = path_view(poses, np.full(60, 0.3), (2.0, 1.0, 0.0), 40, 12, selection=(0, 60))
    assert any(sp.style == SELECTION_STYLE for sp in part.spans)
    assert not any(sp.style == SELECTION_STYLE for sp in whole.spans)
    # thick: drawing the selection sets more dots than the same path unselected
    def dots(text):
        return sum((ord(c) - 0x2800).bit_count() for c in text.plain if 0x2800 <= ord(c) <= 0x28FF)

    none, _ = path_view(poses, np.full(60, 0.3), (2.0, 1.0, 0.0), 40, 12, selection=None)
    assert dots(part) > dots(none) and dots(whole) == dots(none)


class LiveRobot:
    """A fake executor that reports ticks as a robot driving would, then waits to be let go."""

    def __init__(self, dataset_path):
        self.dataset_path = dataset_path
        self.on_tick = None
        self.ticked = threading.Event()
        self.release = threading.Event()

    def next_goal(self):
        return (1.0, -0.5, 0.0)

    def __call__(self):
        from types import SimpleNamespace

        from aopi_hw.learning.observation import observe_batch
        from aopi_hw.store.dataset import Dataset

        s = np.linspace(0, 1, 30)
        poses = np.column_stack([s, -0.5 * s, np.zeros(30)])
        for p in poses:
            self.on_tick(SimpleNamespace(pose=tuple(p), measured=(0.3, 0.0)))
        self.ticked.set()
        self.release.wait(10)
        with Dataset.open(self.dataset_path, create=False) as ds:
            rec = ds.begin_run("execution", "policy", self.next_goal(), poses[0], "rmp200")
            z = observe_batch(poses, self.next_goal())
            rec.append_many([(k / 30, z[k], (0.3, 0.0), poses[k]) for k in range(30)])
            rec.finish()
        return rec.run_id


def test_live_path_while_a_practice_execution_drives(dataset_path, h):
    robot = LiveRobot(dataset_path)

    async def go():
        app = app_for(dataset_path, h, executor=robot)
        assert robot.on_tick is not None          # the app subscribed to the ticks
        async with app.run_test(size=(120, 36)) as pilot:
            await pilot.press("n")
            assert await asyncio.to_thread(robot.ticked.wait, 5)
            await pilot.pause(0.6)                # the live view redraws on its timer
            path = app.query_one(PathView)
            assert path.live is not None and len(path.live[0]) == 30
            drawn = path.render()
            text = "".join(seg.text for seg in app.console.render(drawn))
            assert "live: 30 ticks" in text and "S" in text and "G" in text
            robot.release.set()
            await settle(app, pilot)
            assert path.live is None and len(app.execution) == 30
    asyncio.run(go())
