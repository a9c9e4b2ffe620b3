"""Benchmark: lockstep speed of the emulator, in simulated seconds per wall second.

Cases (balance mode, commanding 0.5 m/s and 0.2 rad/s at 20 Hz, ``--sim-s`` simulated
seconds each; every case runs once per round, ``--repeat`` rounds interleaved so that a
noisy moment hits all cases alike; the figure is the best round):

- ``emulator_alone``: VirtualRMP on an ``rmp_can.link`` end whose peer is closed (every
  status frame is still built and encoded by the codec and handed to the link, then
  dropped);
- ``driver_link``: RMPDriver + VirtualRMP over ``rmp_can.link`` (the lockstep pair; the
  driver polls every 10 ms, i.e. once per status cycle, the hardest case for it);
- ``driver_virtual``: the same over python-can's ``virtual`` interface (deep-copies frames);
- ``execution``: a whole policy execution as the experiment runs it: ``aopi_hw``'s
  lockstep session, the 30 Hz ControlLoop with its safety layer, an LWL policy of 3,000
  points, and the dataset recorder writing every tick to SQLite (``run_episode``).

``*_x`` is simulated seconds per wall second (best round; ``*_x_range`` the worst and best),
``*_cpu_x`` per CPU second of this process (what the code costs, whatever else the machine
runs). ``reference`` is a fixed pure-Python workload (float arithmetic, tuple packing, dict and
attribute access, ``struct`` packing: the mix of the hot paths above) timed in the same
rounds; ``*_per_ref`` divide each speed by it, so a figure measured on a busy or slower
machine can be compared with one measured on a quiet one. ``--breakdown`` adds where each
simulated second of the ``execution`` case goes (ms of wall time per simulated second).

    python -m tools.bench_emulator [--sim-s 20] [--repeat 5] [--breakdown] [--out FILE]

Machine-independent cost: ``--count alone|pair|execution --count-s S`` runs one case
untimed, for instruction counts under valgrind (see docs/emulator.md, "Lockstep speed").
"""

from __future__ import annotations

import os

# One BLAS thread, as in the experiment's dask workers (one thread and one BLAS thread
# each): an idle OpenBLAS pool spins on the other core, which the CPU-time figures
# (*_cpu_x) counted as this process's cost. Before numpy is imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import struct  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from typing import Any  # noqa: E402

import can  # noqa: E402

from rmp_can import codec  # noqa: E402
from rmp_can.clock import FakeClock  # noqa: E402
from rmp_can.link import make_link_pair  # noqa: E402
from tools.benchio import emit, make_policy  # noqa: E402
from virtual_rmp.node import VirtualRMP  # noqa: E402

TARGET_PAIR_X = 250       # issue 26: the pure build, a quiet 2-core machine
TARGET_EXECUTION_X = 150
#: Iterations of the reference loop per measurement (~0.1 s on the workplace machine).
REFERENCE_LOOPS = 200_000


def reference_mloops_per_s(loops: int = REFERENCE_LOOPS) -> float:
    """Millions of iterations per second of a fixed pure-Python loop (the yardstick)."""
    pack = struct.Struct(">hhhH").pack
    d = {0x401: 1.0, 0x402: 2.0}

    class Box:
        __slots__ = ("a", "b")

        def __init__(self) -> None:
            self.a = 0.25
            self.b = 0.5

    box = Box()
    acc = 0.0
    t0 = time.perf_counter()
    for i in range(loops):
        x = box.a * i + box.b
        acc += x * 0.5 - d[0x401 + (i & 1)]
        t = (i & 0x7FFF, -(i & 0x3FFF), i & 0xFF, i & 0xFFFF)
        pack(*t)
        box.a = 0.25 if acc > 0 else 0.125
    wall = time.perf_counter() - t0
    return loops / wall / 1e6


def bench_emulator_alone(sim_s: float) -> float:
    a, b = make_link_pair("bench")
    a.shutdown()                                   # nobody listens: frames are dropped
    node = VirtualRMP(b)
    cmd = codec.encode(codec.make_velocity_command(0.5, 0.2))
    msg = can.Message(arbitration_id=0x413, data=cmd, is_extended_id=False)
    cycles = int(round(sim_s * 100))
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(cycles):
        if i % 5 == 0:
            b._deliver(msg)                        # as if the host had sent it
        node.step(node.now_s + 0.01)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    assert node.cycles == cycles
    node.close()
    b.shutdown()
    return sim_s / wall, sim_s / cpu


def bench_pair(sim_s: float, transport: str) -> float:
    from rmp_can.driver import RMPDriver
    if transport == "link":
        d_bus, r_bus = make_link_pair("bench")
    else:
        ch = f"bench-{time.monotonic_ns()}"
        d_bus = can.Bus(interface="virtual", channel=ch)
        r_bus = can.Bus(interface="virtual", channel=ch)
    clock = FakeClock(0.0)
    node = VirtualRMP(r_bus)
    driver = RMPDriver(d_bus, clock=clock)
    cycles = int(round(sim_s * 100))
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(cycles):
        if i % 5 == 0:
            driver.send_velocity(0.5, 0.2)
        node.step(clock.t + 0.01)
        clock.t = node.now_s
        driver.poll()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    state = driver.poll()
    # nothing skipped: every cycle the emulator sent was assembled by the driver
    assert state.cycles >= cycles - 1, f"the driver saw {state.cycles} of {cycles} cycles"
    assert state.dropped_cycles == 0 and state.bad_frames == 0
    driver.close()
    node.close()
    d_bus.shutdown()
    r_bus.shutdown()
    return sim_s / wall, sim_s / cpu



class _Timer:
    """CPU time of this process spent inside wrapped callables, per bucket (process_time:
    other processes' load does not count)."""

    def __init__(self) -> None:
        self.s: dict[str, float] = {}
        self.calls: dict[str, int] = {}

    def wrap(self, bucket: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        clock = time.process_time
        self.s.setdefault(bucket, 0.0)
        self.calls.setdefault(bucket, 0)

        def timed(*args: Any, **kwargs: Any) -> Any:
            t = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                self.s[bucket] += clock() - t
                self.calls[bucket] += 1
        return timed


def bench_execution(sim_s: float, policy: Any, breakdown: bool = False
                    ) -> tuple[tuple[float, float], dict[str, float] | None]:
    """A policy execution through ``run_episode`` with recording; speed (wall x, CPU x)
    and, with ``breakdown``, ms of CPU time per simulated second by part."""
    from aopi_hw.control.episode import run_episode
    from aopi_hw.control.loop import TerminationRules
    from aopi_hw.control.session import open_sim
    from aopi_hw.control.sources import PolicySource
    from aopi_hw.store.dataset import Dataset

    rules = TerminationRules(timeout_s=sim_s, start_grace_s=math.inf)
    goal = (3.0, -2.0, -1.0)
    timer = _Timer() if breakdown else None
    with tempfile.TemporaryDirectory() as tmp, Dataset(os.path.join(tmp, "bench.db")) as ds:
        with open_sim(seed=2) as sim:
            source = PolicySource(policy)
            on_loop = None
            if timer is not None:
                node, fw, port, drv = sim.node, sim.node.firmware, sim.node.port, sim.driver
                node.step = timer.wrap("emulator", node.step)
                fw.status_frames = timer.wrap("encode", fw.status_frames)
                for name in ("send_frames", "send_frame"):
                    if hasattr(port, name):
                        setattr(port, name, timer.wrap("link_send", getattr(port, name)))
                drv.poll = timer.wrap("driver", drv.poll)
                source.act = timer.wrap("policy", source.act)

                def on_loop(loop: Any) -> None:
                    loop.on_tick = timer.wrap("recording", loop.on_tick)
            t0, c0 = time.perf_counter(), time.process_time()
            ep = run_episode(sim, source, goal, dataset=ds, rules=rules, on_loop=on_loop)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sim_done = ep.result.duration_s
    speeds = (sim_done / wall, sim_done / cpu)
    if timer is None:
        return speeds, None
    s = timer.s
    # nested buckets: encode and link_send run inside the emulator's step
    parts = {"emulator_dynamics_firmware": s["emulator"] - s["encode"] - s["link_send"],
             "status_encode": s["encode"], "link_send": s["link_send"],
             "driver_poll": s["driver"], "policy_query": s["policy"],
             "recording": s["recording"]}
    parts["loop_tick_rest"] = cpu - sum(parts.values())
    ms = {k: round(1e3 * v / sim_done, 3) for k, v in parts.items()}
    ms["total"] = round(1e3 * cpu / sim_done, 3)
    return speeds, ms


def run_for_counting(case: str, sim_s: float) -> int:
    """One case, untimed (the setup runs whatever ``sim_s``): the difference in instructions
    between two ``sim_s`` values, divided by the simulated seconds between them, is the
    case's cost per simulated second with no noise from the machine (docs/emulator.md)."""
    if case == "alone":
        bench_emulator_alone(sim_s) if sim_s > 0 else None
    elif case == "pair":
        bench_pair(sim_s, "link") if sim_s > 0 else None
    else:
        policy = make_policy(fallback="kernel")
        bench_execution(sim_s, policy) if sim_s > 0 else None
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-s", type=float, default=20.0, help="simulated seconds per run")
    ap.add_argument("--repeat", type=int, default=5, help="interleaved rounds")
    ap.add_argument("--breakdown", action="store_true",
                    help="also time the parts of the execution case (a separate run)")
    ap.add_argument("--out", help="write the JSON here too")
    ap.add_argument("--count", choices=("alone", "pair", "execution"),
                    help="only run this case for --count-s simulated seconds, untimed: for "
                         "counting instructions (valgrind --tool=callgrind) without noise")
    ap.add_argument("--count-s", type=float, default=5.0)
    args = ap.parse_args(argv)
    if args.count is not None:
        return run_for_counting(args.count, args.count_s)
    policy = make_policy(fallback="kernel")
    cases: dict[str, Callable[[], Any]] = {
        "reference": reference_mloops_per_s,
        "emulator_alone": lambda: bench_emulator_alone(args.sim_s),
        "driver_link": lambda: bench_pair(args.sim_s, "link"),
        "driver_virtual": lambda: bench_pair(args.sim_s, "virtual"),
        "execution": lambda: bench_execution(args.sim_s, policy)[0],
    }
    rounds: dict[str, list[Any]] = {k: [] for k in cases}
    for _ in range(max(1, args.repeat)):
        for name, fn in cases.items():
            rounds[name].append(fn())
    refs = rounds["reference"]
    result: dict[str, Any] = {
        "benchmark": "virtual_rmp lockstep speed (simulated s per wall s)",
        "sim_s": args.sim_s, "repeat": args.repeat,
        "python": sys.version.split()[0], "machine": platform.machine(),
        "cpus": os.cpu_count(), "python_can": can.__version__,
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "reference_mloops_per_s": round(max(refs), 3),
    }
    for name in ("emulator_alone", "driver_link", "driver_virtual", "execution"):
        wall = [w for w, _ in rounds[name]]
        cpu = [c for _, c in rounds[name]]
        result[f"{name}_x"] = round(max(wall), 1)
        result[f"{name}_x_range"] = [round(min(wall), 1), round(max(wall), 1)]
        # simulated s per CPU s of this process: what the code costs, whatever else runs
        result[f"{name}_cpu_x"] = round(max(cpu), 1)
        # per round, speed / reference of the same round; the median of those
        result[f"{name}_per_ref"] = round(statistics.median(
            x / r for x, r in zip(wall, refs, strict=True)), 2)
    result["target_pair_x"] = TARGET_PAIR_X
    result["target_execution_x"] = TARGET_EXECUTION_X
    if args.breakdown:
        _, ms = bench_execution(args.sim_s, policy, breakdown=True)
        result["execution_breakdown_ms_per_sim_s"] = ms
    emit(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
