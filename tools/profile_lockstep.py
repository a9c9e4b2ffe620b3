"""Where a simulated second of a lockstep policy execution goes, by component.

    python -m tools.profile_lockstep [--out FILE]

Records 9 synthetic demonstrations (``aopi teach --sim --synthetic``), then runs three
``aopi run --sim`` executions with cProfile switched on only inside ``ControlLoop.run``, and
sums each function's own time (tottime) by the source file's component: emulator, codec,
link / python-can, driver, policy, recording, loop. Prints (and writes to ``--out``) each
component's milliseconds per simulated second and its share. The profiler slows everything
several times: compare shares and versions measured the same way, not absolute speeds (those
are tools/bench_emulator.py's). docs/emulator.md, "Lockstep speed", holds a before/after.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import io
import os
import pstats
import sys
import tempfile
from collections.abc import Sequence
from typing import Any

from tools.benchio import emit

GOALS = ("2.0,-1.5,-0.8", "2.5,0.5,0.3", "1.5,-0.5,-1.0")


def component(filename: str, function: str) -> str:
    """The component a profiled function belongs to (by its source file)."""
    if filename == "~":  # a builtin: by its name
        if "sqlite" in function:
            return "recording (SQLite, JSON)"
        return "policy query (numpy)" if "numpy" in function else "other (builtins)"
    rules = (("virtual_rmp", "emulator (dynamics, firmware, frames)"),
             ("_codec_gen", "codec (pack, decode)"), ("rmp_can/codec", "codec (pack, decode)"),
             ("rmp_can/messages", "codec (pack, decode)"),
             ("rmp_can/link", "link / python-can"), ("/can/", "link / python-can"),
             ("rmp_can/status", "driver (drain, status assembly, odometry)"),
             ("rmp_can/driver", "driver (drain, status assembly, odometry)"),
             ("rmp_can/odometry", "driver (drain, status assembly, odometry)"),
             ("aopi_hw/learning/policy", "policy query (numpy)"), ("numpy", "policy query (numpy)"),
             ("aopi_hw/store/", "recording (SQLite, JSON)"), ("sqlite", "recording (SQLite, JSON)"),
             ("json", "recording (SQLite, JSON)"),
             ("aopi_hw/", "loop tick, safety, observation, episode"))
    for needle, name in rules:
        if needle in filename:
            return name
    return "other (builtins)"


def profile() -> dict[str, Any]:
    import aopi_hw.control.loop as loop_mod
    from aopi_hw.cli import main

    prof = cProfile.Profile()
    original = loop_mod.ControlLoop.run
    sim_s = [0.0]

    def run(self: Any, *args: Any, **kwargs: Any) -> Any:
        prof.enable()
        try:
            result = original(self, *args, **kwargs)
        finally:
            prof.disable()
        sim_s[0] += float(getattr(result, "duration_s", 0.0))
        return result

    with tempfile.TemporaryDirectory() as tmp:
        ds = os.path.join(tmp, "D.db")
        with contextlib.redirect_stdout(io.StringIO()):
            if main(["teach", "--sim", "--synthetic", "--demos", "9", "--seed", "1",
                     "--dataset", ds]) != 0:
                raise SystemExit("aopi teach failed")
            loop_mod.ControlLoop.run = run  # type: ignore[method-assign]
            try:
                for goal in GOALS:
                    main(["run", "--sim", "--goal", goal, "--dataset", ds, "--quiet", "--json"])
            finally:
                loop_mod.ControlLoop.run = original  # type: ignore[method-assign]
    groups: dict[str, float] = {}
    stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
    for (filename, _line, function), (_cc, _nc, tottime, _ct, _callers) in stats.items():
        key = component(filename, function)
        groups[key] = groups.get(key, 0.0) + tottime
    total = sum(groups.values())
    return {"benchmark": "lockstep execution profile (cProfile tottime by component)",
            "simulated_s": round(sim_s[0], 2), "profiled_s": round(total, 3),
            "ms_per_sim_s": {k: round(1e3 * v / sim_s[0], 2)
                             for k, v in sorted(groups.items(), key=lambda kv: -kv[1])},
            "share_pct": {k: round(100 * v / total, 1)
                          for k, v in sorted(groups.items(), key=lambda kv: -kv[1])},
            "total_ms_per_sim_s": round(1e3 * total / sim_s[0], 2)}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="write the JSON here too")
    args = ap.parse_args(argv)
    emit(profile(), args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
