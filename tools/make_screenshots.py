"""Regenerate the advising terminal's screenshots in docs/screenshots/ (SVG, headless).

    .venv/bin/python -m tools.make_screenshots [--out docs/screenshots]

On the emulated RMP 200 (lockstep, seed 1): 3 synthetic demonstrations and one policy
execution are recorded into a temporary dataset, then the app is driven with Textual's
Pilot through the scenes the docs show:

- advise_main.svg      the execution as loaded (120x36)
- advise_preview.svg   a segment near the end selected, operator 7 (de), the preview
- advise_zoom.svg      the same, zoomed on the goal region
- advise_invalid.svg   a reversed selection refused with a message
- advise_small.svg     an 80x24 terminal: below the minimum size, the app says so
- advise_practice.svg  the practice loop (aopi practice --sim), after one execution

The tests never write here (they save their screenshots in their own temporary
directories); run this after changing the app, and commit the SVGs.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SIZE = (120, 36)


def record(db: Path) -> None:
    import contextlib
    import io

    from aopi_hw.cli import main

    with contextlib.redirect_stdout(io.StringIO()):
        _record(db, main)


def _record(db: Path, main) -> None:
    if main(["teach", "--sim", "--synthetic", "--demos", "3", "--seed", "1", "--dataset",
             str(db), "--json"]) != 0:
        raise SystemExit("recording the demonstrations failed")
    if main(["run", "--sim", "--goal", "2.0,-1.0,-0.5", "--dataset", str(db), "--json"]) != 0:
        raise SystemExit("executing the policy failed")


async def _settle(app, pilot) -> None:
    await pilot.pause()
    await app.workers.wait_for_complete()
    await pilot.pause()


async def advise_scenes(db: Path, out: Path) -> list[Path]:
    from aopi_hw.advise.app import AdviseApp

    written = []
    app = AdviseApp(db, advisor="docs")
    async with app.run_test(size=SIZE) as pilot:
        await _settle(app, pilot)
        written.append(Path(app.save_screenshot(filename="advise_main.svg", path=str(out))))
        n = len(app.execution)
        start = max(0, n - 120)
        await pilot.press("left_square_bracket")
        for _ in range(start // 100):
            await pilot.press("pagedown")
        for _ in range((start % 100) // 10):
            await pilot.press("shift+right")
        await pilot.press("7", "p")
        await _settle(app, pilot)
        written.append(Path(app.save_screenshot(filename="advise_preview.svg", path=str(out))))
        await pilot.press("z", "z")
        await _settle(app, pilot)
        written.append(Path(app.save_screenshot(filename="advise_zoom.svg", path=str(out))))
        await pilot.press("z", "right_square_bracket", "home", "c")
        await _settle(app, pilot)
        written.append(Path(app.save_screenshot(filename="advise_invalid.svg", path=str(out))))
        await pilot.resize_terminal(80, 24)
        await pilot.pause()
        written.append(Path(app.save_screenshot(filename="advise_small.svg", path=str(out))))
    return written


async def practice_scene(db: Path, out: Path) -> Path:
    from aopi_hw.advise.app import AdviseApp
    from aopi_hw.cli import build_parser
    from aopi_hw.cli.practice import build_loop

    args = build_parser().parse_args(["practice", "--sim", "--dataset", str(db), "--runs", "2",
                                      "--seed", "4"])
    loop = build_loop(args)
    app = AdviseApp(db, executor=loop, execute_on_start=True, advisor="docs")
    async with app.run_test(size=SIZE) as pilot:
        await _settle(app, pilot)
        await pilot.press("right_square_bracket", "end", "shift+left", "shift+left", "7", "p")
        await _settle(app, pilot)
        return Path(app.save_screenshot(filename="advise_practice.svg", path=str(out)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "screenshots")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="aopi-shots-") as tmp:
        db = Path(tmp) / "D.db"
        record(db)
        written = asyncio.run(advise_scenes(db, args.out))
        written.append(asyncio.run(practice_scene(db, args.out)))
    for p in written:
        print(f"wrote {p} ({p.stat().st_size} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
