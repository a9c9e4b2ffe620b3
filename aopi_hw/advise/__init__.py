"""Advising: the advisor corrects an execution with advice-operators (the paper's section III).

- :mod:`aopi_hw.advise.core`: the UI-free model (load, select, preview, commit, undo) that the
  Textual app and the scripted CLI share;
- :mod:`aopi_hw.advise.practice`: the practice loop of section IV-B with an injected executor;
- :mod:`aopi_hw.advise.plot`: pure braille/Rich rendering of paths and speed timelines;
- :mod:`aopi_hw.advise.app`: the Textual app (imported on demand; needs ``textual``).
"""

from aopi_hw.advise.core import (
    AdviceError,
    Advising,
    Decision,
    Execution,
    Preview,
    Selection,
    describe_advice,
    latest_execution_id,
    parse_param,
    resolve_operator,
)
from aopi_hw.advise.practice import (
    ExecutionRequest,
    PracticeExhausted,
    PracticeLoop,
    PracticeStep,
    practice_goals,
)

__all__ = [
    "AdviceError",
    "Advising",
    "Decision",
    "Execution",
    "ExecutionRequest",
    "PracticeExhausted",
    "PracticeLoop",
    "PracticeStep",
    "Preview",
    "Selection",
    "describe_advice",
    "latest_execution_id",
    "parse_param",
    "practice_goals",
    "resolve_operator",
]
