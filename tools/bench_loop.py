"""Benchmark the 30 Hz control loop (JSON out).

1. real time: the ControlLoop (absolute deadlines, 1 ms spin) drives the emulated RMP over
   python-can's ``virtual`` bus, the emulator stepping in its own thread from the monotonic
   clock, for ``--duration`` seconds; the policy source is a real LWL policy (3,000 points).
   Reported: wake-up lateness p50/p99/max, missed ticks, and sense-to-command latency —
   from the moment ``poll()`` has folded the newest status cycle to the moment the command
   frame has been handed to the bus (the loop's own share of the latency; the RMP's status
   period adds up to 10 ms before it and the bus after it).
2. the same work in a naive loop, ``time.sleep(period)`` after each tick, in the same run:
   its lateness against the 30 Hz grid it was meant to keep.
3. lockstep: simulated seconds per wall second of a whole policy execution.

    python -m tools.bench_loop --duration 600 --out out/bench_loop.json
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from rmp_can.errors import TransportError
from tools.benchio import emit, make_policy

PERIOD_S = 1.0 / 30.0


def _pct(xs: list[float]) -> dict[str, float | None]:
    if not xs:
        return {"p50_ms": None, "p99_ms": None, "max_ms": None}
    a = np.asarray(xs) * 1e3
    return {"p50_ms": round(float(np.percentile(a, 50)), 4),
            "p99_ms": round(float(np.percentile(a, 99)), 4), "max_ms": round(float(a.max()), 4)}



class TimedDriver:
    """The real driver, with poll-return and send-return times noted (perf_counter).

    A transport error (e.g. the 0.1 s pty write timeout when the far side is starved of CPU
    on a loaded machine) is counted and the run goes on, as the benchmark measures timing,
    not the link: a failed send leaves the last command on the wire (the RMP's 0.4 s watchdog
    is the backstop), a failed poll returns the last state (which then goes stale).
    """

    def __init__(self, driver: Any) -> None:
        self.d = driver
        self.sense_to_command: list[float] = []
        self._t_poll: float | None = None
        self.transport_errors = {"send": 0, "poll": 0}
        self.last_transport_error: str | None = None

    def _failed(self, where: str, exc: Exception) -> None:
        self.transport_errors[where] += 1
        self.last_transport_error = f"{where}: {exc}"

    def poll(self) -> Any:
        try:
            st = self.d.poll()
        except TransportError as exc:
            self._failed("poll", exc)
            st = self.d.state
        self._t_poll = time.perf_counter()
        return st

    def send_velocity(self, v: float, w: float) -> Any:
        try:
            out = self.d.send_velocity(v, w)
        except TransportError as exc:
            self._failed("send", exc)
            out = None
        if self._t_poll is not None:
            self.sense_to_command.append(time.perf_counter() - self._t_poll)
            self._t_poll = None
        return out

    def stop(self) -> Any:
        try:
            return self.d.stop()
        except TransportError as exc:
            self._failed("send", exc)
            return None

    @property
    def commanded(self) -> tuple[float, float]:
        return self.d.commanded  # type: ignore[no-any-return]

    def report(self) -> dict[str, Any]:
        return {**self.transport_errors, "last": self.last_transport_error}


class EmulatorProcess:
    """``virtual-rmp --pty-link`` in its own process; the loop talks to it over ``rmp_usb``
    as it would to a robot on USB (no shared GIL with the emulator)."""

    def __init__(self, tmpdir: str) -> None:
        import subprocess
        self.link = os.path.join(tmpdir, "rmp")
        self.proc = subprocess.Popen([sys.executable, "-m", "virtual_rmp.cli", "--pty-link",
                                      self.link, "--seed", "1"], stdout=subprocess.PIPE,
                                     stdin=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        if not line.startswith("ready"):
            self.close()
            raise RuntimeError(f"virtual-rmp did not start: {line!r}")

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(10)


def _session(transport: str, tmpdir: str) -> tuple[Any, Any]:
    from aopi_hw.control.session import open_robot, open_sim
    if transport == "virtual":
        return open_sim(seed=1, realtime=True), None
    emu = EmulatorProcess(tmpdir)
    return open_robot({"interface": "rmp_usb", "channel": emu.link}), emu


def bench_realtime(duration_s: float, rt: bool, transport: str = "virtual") -> dict[str, Any]:
    import tempfile

    from aopi_hw.control.loop import ControlLoop, TerminationRules
    from aopi_hw.control.sources import PolicySource

    steps = []
    if rt:
        from aopi_hw.control.rt import apply_realtime
        steps = [s.__dict__ if hasattr(s, "__dict__") else {"name": s.name, "applied": s.applied,
                                                              "detail": s.detail}
                 for s in apply_realtime(priority=50, cpus=None)]
    policy = make_policy()
    tmp = tempfile.TemporaryDirectory()
    sim, emu = _session(transport, tmp.name)
    with sim:
        drv = TimedDriver(sim.driver)
        rules = TerminationRules(timeout_s=duration_s, start_grace_s=math.inf)
        loop = ControlLoop(drv, PolicySource(policy), (3.0, -2.0, -1.0), clock=sim.clock,
                           termination=rules, overrun_limit=math.inf, track_m=sim.track_m)
        res = loop.run()
        lat = loop.health.lateness_s
    if emu is not None:
        emu.close()
    tmp.cleanup()
    out = {"transport": transport, "duration_s": duration_s, "ticks": res.ticks,
           "missed_ticks": res.health["missed_ticks"],
           "overruns": res.health["overruns"], "stale_ticks": res.health["stale_ticks"],
           "lateness": _pct([max(0.0, x) for x in lat]),
           "work": _pct(loop.health.work_s),
           "sense_to_command": _pct(drv.sense_to_command), "end": res.reason,
           "transport_errors": drv.report()}
    if steps:
        out["realtime_setup"] = [{"name": s["name"], "applied": s["applied"]} for s in steps]
    return out


def bench_naive(duration_s: float) -> dict[str, Any]:
    """The same tick work followed by ``time.sleep(period)``: lateness against the grid."""
    from aopi_hw.control.session import open_sim
    from aopi_hw.learning.observation import observe

    policy = make_policy()
    lat = []
    with open_sim(seed=1, realtime=True) as sim:
        drv = TimedDriver(sim.driver)
        t0 = time.monotonic()
        k = 0
        while True:
            now = time.monotonic()
            lat.append(now - (t0 + k * PERIOD_S))
            st = drv.poll()
            a = policy.predict(observe((st.x_m, st.y_m, st.theta_rad), (3.0, -2.0, -1.0)))
            drv.send_velocity(float(a[0]), float(a[1]))
            if now - t0 >= duration_s:
                break
            k += 1
            time.sleep(PERIOD_S)
        drv.stop()
    return {"duration_s": duration_s, "ticks": len(lat), "lateness": _pct(lat),
            "drift_after_run_ms": round(lat[-1] * 1e3, 3), "transport_errors": drv.report()}


def bench_lockstep(seconds: float) -> dict[str, Any]:
    from aopi_hw.control.loop import ControlLoop, TerminationRules
    from aopi_hw.control.session import open_sim
    from aopi_hw.control.sources import PolicySource

    policy = make_policy()
    with open_sim(seed=2) as sim:
        rules = TerminationRules(timeout_s=seconds, start_grace_s=math.inf)
        loop = ControlLoop(sim.driver, PolicySource(policy), (3.0, -2.0, -1.0), clock=sim.clock,
                           termination=rules, track_m=sim.track_m)
        t = time.perf_counter()
        res = loop.run()
        wall = time.perf_counter() - t
    return {"simulated_s": res.duration_s, "wall_s": round(wall, 4),
            "speed_x_real_time": round(res.duration_s / wall, 1)}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="real-time run length, s")
    ap.add_argument("--naive-duration", type=float, default=None,
                    help="naive loop run length (default: a tenth of --duration, >= 10 s)")
    ap.add_argument("--lockstep-seconds", type=float, default=120.0)
    ap.add_argument("--rt", action="store_true", help="apply the optional real-time setup")
    ap.add_argument("--transport", choices=("virtual", "pty", "both"), default="both",
                    help="virtual: emulator thread in this process on python-can's virtual bus; "
                         "pty: emulator process, driver on rmp_usb (as a robot on USB)")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    naive_s = args.naive_duration or max(10.0, args.duration / 10)
    result = {"benchmark": "control_loop", "python": platform.python_version(),
              "cpus": os.cpu_count(), "period_s": PERIOD_S,
              "loop": [bench_realtime(args.duration, args.rt, t)
                       for t in (("virtual", "pty") if args.transport == "both"
                                 else (args.transport,))],
              "naive_sleep_loop": bench_naive(naive_s),
              "lockstep": bench_lockstep(args.lockstep_seconds)}
    emit(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
