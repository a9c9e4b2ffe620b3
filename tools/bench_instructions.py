"""Benchmark: machine-independent cost of the lockstep cases, in CPU instructions.

Runs ``tools/bench_emulator.py --count CASE --count-s S`` under valgrind (callgrind, collect
everything, no output file) at two simulated durations; the difference in instructions
divided by the simulated seconds between them is the case's cost per simulated second, with
start-up (imports, the policy) cancelled out and none of the machine's noise (other load,
frequency, a neighbour on the host). ``PYTHONHASHSEED=0`` makes dict layouts, and so the
counts, repeat exactly.

    python -m tools.bench_instructions [--cases alone,pair,execution] [--from-s 1 --to-s 3]

JSON out: per case ``M instructions per simulated s`` and ``k instructions per 10 ms status
cycle``. Needs ``valgrind`` on PATH (Debian: ``apt install valgrind``). Under valgrind numpy
may take its generic (non-SIMD) loops, so the policy's share is overstated here; the
Python-level parts (emulator, driver, loop) are what this measures well. Instructions are not
cycles (a mispredicted branch or a cache miss costs cycles, not instructions): confirm a gain
by wall time too (tools/bench_emulator.py).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Sequence

from tools.benchio import emit

HERE = os.path.dirname(os.path.abspath(__file__))
CASES = ("alone", "pair", "execution")


def instructions(case: str, sim_s: float) -> int:
    """Instructions of one untimed run of ``case`` for ``sim_s`` simulated seconds."""
    env = dict(os.environ, PYTHONHASHSEED="0", OPENBLAS_NUM_THREADS="1")
    cmd = ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", sys.executable,
           os.path.join(HERE, "bench_emulator.py"), "--count", case, "--count-s", str(sim_s)]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    m = re.search(r"Collected : (\d+)", r.stderr)
    if r.returncode != 0 or m is None:
        raise SystemExit(f"valgrind run of {case} failed (exit {r.returncode}):\n"
                         f"{r.stderr[-2000:]}")
    return int(m.group(1))


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES),
                    help="comma-separated: " + ", ".join(CASES))
    ap.add_argument("--from-s", type=float, default=1.0)
    ap.add_argument("--to-s", type=float, default=3.0)
    ap.add_argument("--out", help="write the JSON here too")
    args = ap.parse_args(argv)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    bad = [c for c in cases if c not in CASES]
    if bad or not cases:
        print(f"bench_instructions: unknown case(s) {bad}; choose from {', '.join(CASES)}",
              file=sys.stderr)
        return 2
    if not 0 < args.from_s < args.to_s:
        print("bench_instructions: need 0 < --from-s < --to-s", file=sys.stderr)
        return 2
    if shutil.which("valgrind") is None:
        print("bench_instructions: valgrind is not installed (apt install valgrind)",
              file=sys.stderr)
        return 2
    span = args.to_s - args.from_s
    result: dict[str, object] = {"benchmark": "lockstep cost in instructions (valgrind)",
                                 "from_s": args.from_s, "to_s": args.to_s}
    for case in cases:
        per_s = (instructions(case, args.to_s) - instructions(case, args.from_s)) / span
        result[f"{case}_minstr_per_sim_s"] = round(per_s / 1e6, 2)
        result[f"{case}_kinstr_per_cycle"] = round(per_s / 100 / 1e3, 1)
    emit(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
