"""The campaign: scenario names, and one scenario run by name on its rig."""

from __future__ import annotations

from tests.faultlab.records import Result
from tests.faultlab.scenarios import lockstep_specs, pty_specs


def scenario_names(transport: str | None = None) -> list[str]:
    """Every scenario's name, or those of one rig (``lockstep`` / ``pty``)."""
    out = []
    if transport in (None, "lockstep"):
        out += [s.name for s in lockstep_specs()]
    if transport in (None, "pty"):
        out += [s.name for s in pty_specs()]
    return out


def run_scenario(name: str) -> Result:
    """Run (and judge) one scenario. Raises ``KeyError`` for an unknown name."""
    for s in lockstep_specs():
        if s.name == name:
            from tests.faultlab.lockstep import run_lockstep
            return run_lockstep(s)
    for p in pty_specs():
        if p.name == name:
            from tests.faultlab.pty import run_pty
            return run_pty(p)
    raise KeyError(f"unknown scenario {name!r}; known: {', '.join(scenario_names())}")
