"""How a run ends: a typed reason and a free-text detail, and the status it leaves the run
in; one definition for the loop, the episode, the dataset (its SQL CHECK is generated from
:class:`RunStatus`), the commands and the reports.

``str(RunEnd)`` is the display form (``"source_done:save"``, ``"safety_stop:estop"``);
:meth:`RunEnd.parse` reads it back (for records written before the enum existed). Code
decides on :attr:`RunEnd.reason`, never on string prefixes.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, StrEnum


class EndReason(str, Enum):
    """Why a run ended. Only :attr:`STOPPED` and :attr:`GOAL_REACHED` are a source having
    brought the robot to rest; the strict success rule accepts nothing else."""

    STOPPED = "stopped"                  # the source's command and the wheels stayed at rest
    GOAL_REACHED = "goal_reached"        # at rest within the goal tolerance (teacher rule)
    TIMEOUT = "timeout"                  # the time limit passed while still moving: a failure
    SOURCE_DONE = "source_done"          # the source ended it; detail: save, discard, abort, ...
    SOURCE_ERROR = "source_error"        # the source raised; detail: the exception type
    STOP_REQUESTED = "stop_requested"    # Ctrl-C, SIGTERM, the stop key; detail says which
    OVERRUN = "overrun"                  # sustained control-tick overruns
    SAFETY_STOP = "safety_stop"          # a latched safety stop; detail: the safety fault
    TRANSPORT_ERROR = "transport_error"  # the bus or port failed; detail: the error


class RunStatus(StrEnum):
    """Where a run stands in the dataset. A StrEnum: it is stored, printed and compared as
    its value (``RunStatus.COMPLETE == "complete"``)."""

    RECORDING = "recording"      # being written (or its writer died: see INTERRUPTED)
    COMPLETE = "complete"        # ended normally; a demonstration in this state is in D
    DISCARDED = "discarded"      # set aside by a person (nothing is deleted; restorable)
    ABORTED = "aborted"          # ended by a stop, an error or the teacher's abort
    SAFETY_STOP = "safety_stop"  # ended by a latched safety stop
    INTERRUPTED = "interrupted"  # found still recording after its writer died


#: The statuses a run may be finished with (by its writer, or by recovery).
END_STATUSES = (RunStatus.COMPLETE, RunStatus.DISCARDED, RunStatus.ABORTED,
                RunStatus.SAFETY_STOP)
#: Unfinished statuses whose demonstration points the user may keep in D.
KEEPABLE_STATUSES = (RunStatus.ABORTED, RunStatus.SAFETY_STOP, RunStatus.INTERRUPTED)


#: Reasons that mean "the source brought the robot to rest" (the strict success rule).
AT_REST_REASONS = frozenset({EndReason.STOPPED, EndReason.GOAL_REACHED})


@dataclass(frozen=True, slots=True)
class RunEnd:
    """A run's end: ``reason`` (the enum) and ``detail`` (None or a short text)."""

    reason: EndReason
    detail: str | None = None

    def __str__(self) -> str:
        return self.reason.value if not self.detail else f"{self.reason.value}:{self.detail}"

    @property
    def at_rest(self) -> bool:
        """True when the source itself brought the robot to rest."""
        return self.reason in AT_REST_REASONS

    @classmethod
    def parse(cls, text: str) -> RunEnd:
        """The inverse of ``str()``. Raises ``ValueError`` for an unknown reason."""
        head, sep, detail = text.partition(":")
        return cls(EndReason(head), detail if sep else None)
