"""Regenerate the figures and timings the README quotes, on this machine.

    .venv/bin/python -m tools.measure_docs [--skip-experiment] [--out docs/day]

- the main job: ``aopi demo`` (its wall time and success rate) and the reduced comparison
  ``aopi experiment --quick`` (its wall time and the --quick settings from the code);
- "a day with the robot" on the emulated RMP 200 (lockstep, seed 1): 9 synthetic
  demonstrations with a raw CAN log, one policy execution with a raw CAN log, then
  ``aopi show`` (the path plot, written to ``--out``/run_path.png, small) and ``aopi export``
  as CSV, NumPy and a ROS 2 bag, each timed.

Writes ``--out``/timings.json (every figure, the commands, the machine) and prints the
Markdown the README's tables hold.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
GOAL = "2.0,-1.5,-0.8"


def aopi(*argv: str) -> tuple[float, str]:
    """Run one aopi command as a user does (a new process); (wall seconds, its stdout)."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "aopi_hw.cli", *argv], capture_output=True,
                          check=False, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"aopi {' '.join(argv)} exited {proc.returncode}: {proc.stderr[-2000:]}")
    return wall, proc.stdout


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "day")
    ap.add_argument("--skip-experiment", action="store_true",
                    help="do not time aopi experiment --quick (the slowest part)")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    from aopi_hw.cli.experiment import QUICK

    figures: dict[str, Any] = {"machine": {"cpus": os.cpu_count(),
                                           "python": platform.python_version(),
                                           "platform": platform.platform()}}
    with tempfile.TemporaryDirectory(prefix="aopi-docs-") as tmp:
        t = Path(tmp)
        wall, out = aopi("demo", "--json")
        demo = json.loads(out)
        figures["demo"] = {"command": "aopi demo", "wall_s": round(wall, 1),
                           "success_rate": demo["evaluation"]["success_rate"],
                           "n_test_goals": demo["evaluation"]["n_goals"]}
        if not args.skip_experiment:
            wall, out = aopi("experiment", "--quick", "--no-progress", "--json", "--out",
                             str(t / "exp"))
            figures["experiment_quick"] = {"command": "aopi experiment --quick",
                                           "wall_s": round(wall, 1), "settings": QUICK}
        db = str(t / "day.db")
        day: dict[str, Any] = {}
        day["teach"], _ = aopi("teach", "--sim", "--synthetic", "--demos", "9", "--seed", "1",
                               "--dataset", db, "--can-log", str(t / "teach.log"), "--json")
        day["run"], out = aopi("run", "--sim", "--goal", GOAL, "--dataset", db,
                               "--can-log", str(t / "run.log"), "--json")
        run = json.loads(out)
        rid = str(run["run_id"])
        png = args.out / "run_path.png"
        if png.exists():
            png.unlink()
        day["show"], _ = aopi("show", rid, "--dataset", db, "--out", str(png), "--dpi", "64")
        day["export_csv"], _ = aopi("export", "--dataset", db, "--format", "csv", "--out",
                                    str(t / "csv"))
        day["export_npz"], _ = aopi("export", "--dataset", db, "--run", rid, "--format", "npz",
                                    "--out", str(t / "run.npz"))
        day["export_rosbag2"], out = aopi("export", "--dataset", db, "--run", rid, "--format",
                                          "rosbag2", "--out", str(t / "bag"), "--json")
        bag = json.loads(out)
        figures["day"] = {
            "goal": GOAL, "run_id": run["run_id"], "run_ticks": run["ticks"],
            "run_end": run["reason"], "run_success": run["success"],
            "position_error_m": round(run["position_error_m"], 3),
            "heading_error_rad": round(run["heading_error_rad"], 3),
            "wall_s": {k: round(v, 2) for k, v in day.items()},
            "bag_messages": bag["messages"],
            "bag_mcap_bytes": sum(p.stat().st_size for p in (t / "bag").glob("*.mcap")),
            "figure": str(png.relative_to(ROOT)) if png.is_relative_to(ROOT) else str(png),
            "figure_bytes": png.stat().st_size,
        }
    (args.out / "timings.json").write_text(json.dumps(figures, indent=2) + "\n", encoding="utf-8")
    print(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
