"""Real-time setup: each step applied or refused, logged, never fatal (run in a subprocess so
the test process keeps its scheduling and memory as they are)."""

import json
import subprocess
import sys

CODE = """
import json
from aopi_hw.control.rt import apply_realtime
steps = apply_realtime(priority={prio}, lock_memory=False, cpus={cpus})
print(json.dumps([[s.name, s.applied, s.detail] for s in steps]))
"""


def run(prio, cpus):
    out = subprocess.run([sys.executable, "-c", CODE.format(prio=prio, cpus=cpus)],
                         capture_output=True, text=True, timeout=60, check=True)
    return {name: (applied, detail) for name, applied, detail in json.loads(out.stdout)}


def test_impossible_requests_are_refused_not_fatal():
    steps = run(1000, {4096})
    assert steps["sched_fifo"][0] is False and "refused" in steps["sched_fifo"][1]
    assert steps["cpu_affinity"][0] is False
    assert steps["gc_freeze"][0] is True


def test_possible_requests_report_either_way():
    steps = run(10, None)
    assert set(steps) == {"gc_freeze", "sched_fifo"}
    assert isinstance(steps["sched_fifo"][0], bool)
