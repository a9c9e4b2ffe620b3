"""The benchmarks' own logic: transport failures are counted, not fatal (bench_loop), and
bench_emulator's cases check that nothing was skipped. Timing itself is never asserted."""

from __future__ import annotations

import math
from pathlib import Path

import can

from tools import bench_emulator, bench_instructions, bench_loop, profile_lockstep

ROOT = Path(__file__).resolve().parents[2]


class FlakyLink:
    """Wraps a link end: every ``every``-th send fails as a starved pty's write timeout
    (both ways in: ``send`` and the driver's ``send_frames``)."""

    def __init__(self, bus, every: int) -> None:
        self.bus, self.every, self.sends = bus, every, 0
        real_send, real_frames = bus.send, bus.send_frames

        def fail_now() -> None:
            self.sends += 1
            if self.sends % every == 0:
                raise can.CanOperationError("Write timeout")

        def send(msg, timeout=None):
            fail_now()
            real_send(msg, timeout)

        def send_frames(frames, timestamp_s):
            fail_now()
            real_frames(frames, timestamp_s)

        bus.send = send
        bus.send_frames = send_frames


def test_bench_loop_counts_transport_write_timeouts_and_finishes():
    bench = bench_loop
    from aopi_hw.control.loop import ControlLoop, TerminationRules
    from aopi_hw.control.session import open_sim
    from aopi_hw.control.sources import ConstantSource

    with open_sim(seed=3) as sim:
        flaky = FlakyLink(sim.driver.buses[0], every=7)
        drv = bench.TimedDriver(sim.driver)
        rules = TerminationRules(timeout_s=3.0, start_grace_s=math.inf)
        loop = ControlLoop(drv, ConstantSource(0.3, 0.0, 10.0), (3.0, 0.0, 0.0),
                           clock=sim.clock, termination=rules, track_m=sim.track_m)
        res = loop.run()
    assert res.reason == "timeout" and res.ticks >= 90         # ran to its end
    report = drv.report()
    assert report["send"] == flaky.sends // 7 > 10 and report["poll"] == 0
    assert "Write timeout" in report["last"]
    assert len(drv.sense_to_command) == res.ticks


def test_bench_emulator_cases_run_and_check_their_work():
    bench = bench_emulator
    wall_x, cpu_x = bench.bench_emulator_alone(0.2)
    assert wall_x > 0 and cpu_x > 0
    for transport in ("link", "virtual"):
        assert min(bench.bench_pair(0.2, transport)) > 0
    (wall_x, cpu_x), ms = bench.bench_execution(0.5, bench.make_policy(300), breakdown=True)
    parts = {k: v for k, v in ms.items() if k != "total"}
    assert set(parts) == {"emulator_dynamics_firmware", "status_encode", "link_send",
                          "driver_poll", "policy_query", "recording", "loop_tick_rest"}
    assert all(v >= 0 for k, v in parts.items() if k != "loop_tick_rest")
    assert bench.reference_mloops_per_s(10_000) > 0


def test_bench_instructions_refuses_bad_options(capsys):
    bench = bench_instructions
    assert bench.main(["--cases", "nope"]) == 2
    assert "unknown case" in capsys.readouterr().err
    assert bench.main(["--from-s", "3", "--to-s", "1"]) == 2


def test_profile_lockstep_assigns_every_part_of_the_path():
    prof = profile_lockstep
    assert prof.component("/x/virtual_rmp/dynamics.py", "_block").startswith("emulator")
    assert prof.component("/x/rmp_can/_codec_gen.py", "pack_cycle").startswith("codec")
    assert prof.component("/x/rmp_can/status.py", "accept").startswith("driver")
    assert prof.component("/x/can/message.py", "__init__").startswith("link")
    assert prof.component("/x/aopi_hw/learning/policy.py", "predict").startswith("policy")
    assert prof.component("/x/aopi_hw/store/runs.py", "append").startswith("recording")
    assert prof.component("~", "<method 'execute' of 'sqlite3.Connection' objects>") \
        .startswith("recording")
    assert prof.component("/x/aopi_hw/control/loop.py", "_tick").startswith("loop")
