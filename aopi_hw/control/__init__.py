"""The 30 Hz control loop and everything one execution needs around it.

- :mod:`~aopi_hw.control.loop`: the deterministic-timing loop (observe, act, command);
- :mod:`~aopi_hw.control.safety`: limits, watchdogs and the stop latch;
- :mod:`~aopi_hw.control.arming`: when motion may start;
- :mod:`~aopi_hw.control.sources`: where each tick's action comes from (policy, teacher);
- :mod:`~aopi_hw.control.session`: the driver, the clock the loop runs on and (in simulation)
  the emulator's ground truth;
- :mod:`~aopi_hw.control.episode`: one run from start to its stored record;
- :mod:`~aopi_hw.control.rt`: optional real-time setup of the control process.
"""
