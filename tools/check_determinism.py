"""Run the determinism tests (tests/determinism) under several CPU kernels; all must pass.

Each configuration is a fresh ``pytest tests/determinism`` subprocess with one environment
change that makes this machine compute like another CPU:

- none: the kernels this CPU selects;
- ``OPENBLAS_CORETYPE`` = Prescott, Sandybridge, Haswell, Zen: OpenBLAS's kernels for those
  CPUs (SSE3 only, AVX, AVX2 + FMA, AVX2 for AMD) in numpy's and scipy's OpenBLAS;
- ``NPY_DISABLE_CPU_FEATURES``: numpy's SIMD loops of the AVX2/FMA3 level off (numpy 2.4
  groups them as ``X86_V3``; older numpy names ``AVX2 FMA3``: the spelling is taken from
  this numpy's dispatch list, and the AVX-512 levels it dispatches are switched off too);
- ``GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA``: glibc's libm (exp, log, pow, sin, ...)
  without its FMA variants, as on a CPU without FMA. Included only when the tunable is
  honoured here (glibc >= 2.26; checked by the libm exp bits it changes).

Prints a table of which passed; exits 1 if any failed. ``--out FILE`` writes the JSON.

Usage: ``python -m tools.check_determinism [--out FILE] [--tests PATH] [-k EXPR]``
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any

from tools.benchio import emit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TESTS = "tests/determinism"
CORETYPES = ("Prescott", "Sandybridge", "Haswell", "Zen")
GLIBC_NO_FMA = "glibc.cpu.hwcaps=-AVX2,-FMA"
#: libm exp over these arguments differs with and without glibc's FMA variant (measured;
#: used to tell whether the tunable takes effect).
_PROBE = ("import hashlib, numpy as np; x = np.linspace(-250.0, 0.0, 2_000_001); "
          "print(hashlib.sha256(np.exp(x).tobytes()).hexdigest())")


def numpy_simd_off() -> str:
    """The NPY_DISABLE_CPU_FEATURES value that turns off numpy's AVX2/FMA3 (and higher)
    loops, in this numpy's spelling."""
    out = subprocess.run([sys.executable, "-c",
                          "from numpy._core._multiarray_umath import __cpu_dispatch__ as d; "
                          "print(' '.join(d))"], capture_output=True, text=True, cwd=ROOT)
    dispatch = out.stdout.split()
    if "X86_V3" in dispatch:  # numpy >= 2.4: levels, not features
        return " ".join(f for f in dispatch if f.startswith(("X86_V3", "X86_V4", "AVX512")))
    return " ".join(["AVX2", "FMA3"] + [f for f in dispatch if f.startswith("AVX512")])


def glibc_tunable_works() -> bool:
    """True when GLIBC_TUNABLES switches libm's FMA variants off here (exp changes bits)."""
    def probe(env: dict[str, str]) -> str:
        return subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                              env=env, cwd=ROOT).stdout.strip()
    base = dict(os.environ)
    base.pop("GLIBC_TUNABLES", None)
    plain = probe(base)
    return bool(plain) and probe({**base, "GLIBC_TUNABLES": GLIBC_NO_FMA}) != plain


def configurations() -> list[tuple[str, dict[str, str]]]:
    """(name, environment changes) of every configuration run here."""
    configs: list[tuple[str, dict[str, str]]] = [("none", {})]
    configs += [(f"OPENBLAS_CORETYPE={c}", {"OPENBLAS_CORETYPE": c}) for c in CORETYPES]
    off = numpy_simd_off()
    configs.append((f"NPY_DISABLE_CPU_FEATURES={off}", {"NPY_DISABLE_CPU_FEATURES": off}))
    if glibc_tunable_works():
        configs.append((f"GLIBC_TUNABLES={GLIBC_NO_FMA}", {"GLIBC_TUNABLES": GLIBC_NO_FMA}))
    return configs


_CLEAN = ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES", "NPY_ENABLE_CPU_FEATURES",
          "GLIBC_TUNABLES")


def run_one(name: str, changes: dict[str, str], tests: str, k: str | None) -> dict[str, Any]:
    env = {key: v for key, v in os.environ.items() if key not in _CLEAN}
    env.update(changes)
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", tests]
    if k:
        cmd += ["-k", k]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
    return {"config": name, "env": changes, "passed": proc.returncode == 0,
            "returncode": proc.returncode, "summary": lines[-1] if lines else "",
            "seconds": round(time.perf_counter() - t0, 1),
            "output": "" if proc.returncode == 0 else (proc.stdout + proc.stderr)[-4000:]}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="write the JSON result here too")
    ap.add_argument("--tests", default=TESTS, help=f"what pytest runs (default {TESTS})")
    ap.add_argument("-k", help="pytest -k expression")
    args = ap.parse_args(argv)
    results = []
    for name, changes in configurations():
        r = run_one(name, changes, args.tests, args.k)
        results.append(r)
        print(f"{'PASS' if r['passed'] else 'FAIL'}  {name:<52} {r['seconds']:>6.1f} s  "
              f"{r['summary']}", file=sys.stderr, flush=True)
    failed = [r["config"] for r in results if not r["passed"]]
    for r in results:
        if not r["passed"]:
            print(f"--- {r['config']}\n{r['output']}", file=sys.stderr)
    width = max(len(r["config"]) for r in results)
    table = "\n".join(f"{r['config']:<{width}}  {'pass' if r['passed'] else 'FAIL'}"
                      for r in results)
    print(table, file=sys.stderr)
    emit({"check": "determinism", "tests": args.tests, "python": sys.version.split()[0],
          "results": results, "failed": failed, "ok": not failed}, args.out)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
