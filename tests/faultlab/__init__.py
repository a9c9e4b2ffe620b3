"""faultlab: the reliability fault campaign (test infrastructure, not part of the product).

The whole stack — ``ControlLoop`` -> ``SafetyLayer`` -> ``RMPDriver`` -> transport -> robot —
under each injected fault, judged at the robot's side of the wire. Importable from the
repository root (pytest's ``pythonpath = ["."]``; ``tools/fault_campaign.py`` puts the root
on the path) and deliberately not installed with the distribution: it imports the
emulator, the dataset and the loop together, which no user of the robot stack needs.

Modules: :mod:`~tests.faultlab.records` (what is recorded, the outcomes), :mod:`~tests.faultlab.tamper`
(sensor faults at the robot's side), :mod:`~tests.faultlab.scenarios` (each fault and its designed
outcome), :mod:`~tests.faultlab.lockstep` and :mod:`~tests.faultlab.pty` (the rigs),
:mod:`~tests.faultlab.judge` (the judges), :mod:`~tests.faultlab.report` (the table),
:mod:`~tests.faultlab.cli` (``python -m faultlab``).
"""

from tests.faultlab.campaign import run_scenario, scenario_names
from tests.faultlab.records import (
    DATA_AGE_SLACK_S,
    ONSET_S,
    PTY_ONSET_S,
    STALE_AFTER_S,
    Outcome,
    Result,
)
from tests.faultlab.scenarios import lockstep_specs, pty_specs

__all__ = [
    "DATA_AGE_SLACK_S",
    "ONSET_S",
    "PTY_ONSET_S",
    "STALE_AFTER_S",
    "Outcome",
    "Result",
    "lockstep_specs",
    "pty_specs",
    "run_scenario",
    "scenario_names",
]
