"""Benchmark: lockstep speed of the emulator, in simulated seconds per wall second.

Cases (each best of ``--repeat`` runs of ``--sim-s`` simulated seconds, balance mode,
commanding 0.5 m/s and 0.2 rad/s at 20 Hz):

- ``emulator_alone``: VirtualRMP on an ``rmp_can.link`` end whose peer is closed (every
  status frame is still encoded by the codec and built as a ``can.Message``, then dropped);
- ``driver_link``: RMPDriver + VirtualRMP over ``rmp_can.link`` (the lockstep pair);
- ``driver_virtual``: the same over python-can's ``virtual`` interface (deep-copies frames).

    python tools/bench_emulator.py [--sim-s 20] [--repeat 3] [--out FILE]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Sequence

import can

from rmp_can import codec
from rmp_can.clock import FakeClock
from rmp_can.link import make_link_pair
from virtual_rmp.node import VirtualRMP

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from benchio import emit  # noqa: E402  (tools/ is not a package)


def bench_emulator_alone(sim_s: float) -> float:
    a, b = make_link_pair("bench")
    a.shutdown()                                   # nobody listens: frames are dropped
    node = VirtualRMP(b)
    cmd = codec.encode(codec.make_velocity_command(0.5, 0.2))
    msg = can.Message(arbitration_id=0x413, data=cmd, is_extended_id=False)
    cycles = int(round(sim_s * 100))
    t0 = time.perf_counter()
    for i in range(cycles):
        if i % 5 == 0:
            b._deliver(msg)                        # as if the host had sent it
        node.step(node.now_s + 0.01)
    wall = time.perf_counter() - t0
    node.close()
    b.shutdown()
    return sim_s / wall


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
    t0 = time.perf_counter()
    for i in range(cycles):
        if i % 5 == 0:
            driver.send_velocity(0.5, 0.2)
        node.step(clock.t + 0.01)
        clock.t = node.now_s
        driver.poll()
    wall = time.perf_counter() - t0
    state = driver.poll()
    assert state.cycles > 0.95 * cycles, "the driver did not see the emulator's cycles"
    driver.close()
    node.close()
    d_bus.shutdown()
    r_bus.shutdown()
    return sim_s / wall


def best(fn, repeat: int, *args) -> float:
    return max(fn(*args) for _ in range(repeat))


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-s", type=float, default=20.0, help="simulated seconds per run")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", help="write the JSON here too")
    args = ap.parse_args(argv)
    result = {
        "benchmark": "virtual_rmp lockstep speed (simulated s per wall s)",
        "sim_s": args.sim_s, "repeat": args.repeat,
        "python": sys.version.split()[0], "machine": platform.machine(),
        "python_can": can.__version__,
        "emulator_alone_x": round(best(bench_emulator_alone, args.repeat, args.sim_s), 1),
    }
    try:
        result["driver_link_x"] = round(best(bench_pair, args.repeat, args.sim_s, "link"), 1)
        result["driver_virtual_x"] = round(best(bench_pair, args.repeat, args.sim_s,
                                                "virtual"), 1)
    except ImportError as exc:                   # the driver is a separate piece of work
        result["driver_error"] = str(exc)
    result["target_pair_x"] = 300
    emit(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
