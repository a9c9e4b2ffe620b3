"""End to end on the emulated RMP: real js_event records through a FIFO, the real joystick
backend, the teleop source, the control loop (lockstep), the driver, the emulator and the
dataset. The stored demonstration has exactly the recorded ticks, its observations are the
driver's odometry against the goal, and that odometry tracks the emulator's ground truth."""

import numpy as np

from aopi_hw.cli.teach import TELEOP_RULES
from aopi_hw.control.episode import run_episode
from aopi_hw.control.session import open_sim
from aopi_hw.learning.observation import observe_batch
from aopi_hw.store.dataset import Dataset
from aopi_hw.teleop.mapping import load_preset
from aopi_hw.teleop.source import TeleopSource

GOAL = (1.5, 0.3, 0.4)
START, SAVE = 5, 200
N_RECORDED = SAVE - START + 1   # the start-press tick through the save tick


class Scripted:
    """Runs the pad script for a tick, then asks the real teleop source."""

    def __init__(self, inner, script):
        self.inner, self.script = inner, script
        self.name, self.kind = inner.name, inner.kind

    def start(self, goal, t_s):
        self.inner.start(goal, t_s)

    def act(self, tick):
        if tick.index in self.script:
            self.script[tick.index]()
        return self.inner.act(tick)


def test_pad_drives_the_emulated_robot_and_the_demo_is_stored(tmp_path, js_script):
    s = js_script
    start, save = START, SAVE
    script = {
        start: lambda: (s.button(7, True), s.button(7, False)),   # start recording
        10: lambda: s.button(4, True),                              # deadman
        12: lambda: s.axis(1, -0.9),                                # forward
        60: lambda: s.axis(0, -0.35),                               # and left a little
        110: lambda: s.axis(0, 0.0),
        140: lambda: s.axis(1, 0.0),
        180: lambda: s.button(4, False),
        save: lambda: s.button(3, True),                            # Y: save
    }
    with open_sim(seed=3) as sim, Dataset.open(tmp_path / "d.db") as ds:
        dev = js_script.open(sim.clock)
        js_script.init_state()
        src = TeleopSource(dev, load_preset("xbox"), clock=sim.clock)
        ep = run_episode(sim, Scripted(src, script), GOAL, dataset=ds, teacher="human",
                         rules=TELEOP_RULES,
                         record_if=lambda r: bool((r.extra or {}).get("recording")))
        src.close()
        assert ep.status == "complete" and ep.result.reason == "source_done:save"
        pts = ds.points(ep.run_id)
        # recorded from the tick after the start press up to and including the save tick
        assert len(pts.idx) == N_RECORDED, len(pts.idx)
        np.testing.assert_allclose(pts.observations, observe_batch(pts.poses, GOAL), atol=1e-12)
        truth = np.array([e["true_pose"] for e in pts.extra])
        assert np.max(np.abs(pts.poses[:, :2] - truth[:, :2])) < 0.05   # odometry tracks truth
        assert pts.poses[-1, 0] > 1.0 and pts.poses[-1, 1] > 0.05       # it drove forward-left
        # the learning target is the encoder action, and it follows the stick with lag
        np.testing.assert_allclose(pts.actions, pts.measured)
        assert np.max(pts.actions[:, 0]) > 0.3 and np.max(pts.actions[:, 1]) > 0.1
        assert sim.node.ground_truth.linear_mps < 0.05                   # and it stopped
