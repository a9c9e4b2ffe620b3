"""The practice loop of the paper's section IV-B, without the robot and without the UI.

A practice set of goals is drawn uniformly within the paper's bounds; each cycle draws the
next goal *without replacement*, re-derives the policy from the dataset's current D (advice
given so far included; Sigma^-1 re-tuned), and hands both to an injected ``execute``
function that runs the policy to the goal and records the execution into the dataset. The
advising app sits between cycles (``aopi practice``).

``execute(request) -> run id`` is the one seam to the robot: the CLI passes a function that
runs :func:`aopi_hw.control.episode.run_episode` on the emulator or a real robot; tests pass a fake.
It is called in whatever thread calls :meth:`PracticeLoop.next_execution`; the loop opens its
own :class:`~aopi_hw.store.dataset.Dataset` connection there (SQLite connections stay in their
thread), and ``request.dataset`` is that connection.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from aopi_hw.advise.core import AdviceError
from aopi_hw.learning.observation import PAPER_GOAL_BOUNDS, sample_goals
from aopi_hw.store.dataset import Dataset
from aopi_hw.store.records import JSONDict

if TYPE_CHECKING:
    from aopi_hw.control.loop import ControlLoop, TickRecord
    from aopi_hw.learning.derive import DerivedPolicy
    from aopi_hw.learning.policy import Predictor

__all__ = ["ExecutionRequest", "PracticeExhausted", "PracticeLoop", "PracticeStep",
           "practice_goals"]

log = logging.getLogger(__name__)

Goal3 = tuple[float, float, float]


class PracticeExhausted(AdviceError):
    """Every goal of the practice set has been executed."""


def practice_goals(seed: int, n: int,
                   bounds: Sequence[tuple[float, float]] = PAPER_GOAL_BOUNDS) -> np.ndarray:
    """A practice set of ``n`` goals (n, 3) drawn uniformly within ``bounds`` (m, m, rad)."""
    return sample_goals(np.random.default_rng(seed), n, bounds)


@dataclass(frozen=True)
class ExecutionRequest:
    """What ``execute`` gets: run ``policy`` to ``goal`` and record into ``dataset``.

    ``index``: 0-based practice cycle. ``policy_info``: the derivation (JSON-able, for the
    run's meta). ``on_loop``: call it with the running control loop so :meth:`PracticeLoop.stop`
    can reach it (``run_episode(..., on_loop=request.on_loop)``). ``on_tick``: None, or call
    it with every tick record (``run_episode(..., on_tick=request.on_tick)``): the advising
    app draws the live path from it.
    """

    index: int
    goal: Goal3
    policy: Predictor
    policy_info: JSONDict
    dataset: Dataset
    on_loop: Callable[[ControlLoop], None]
    on_tick: Callable[[TickRecord], None] | None = None


@dataclass(frozen=True)
class PracticeStep:
    """One completed practice cycle: which goal, and the run it produced."""

    index: int
    goal: Goal3
    run_id: int


Executor = Callable[[ExecutionRequest], int]


class Derived(Protocol):
    """What ``derive(dataset)`` returns (:class:`~aopi_hw.learning.derive.DerivedPolicy`):
    the policy, and optionally ``describe()``, the derivation for the run's meta."""

    @property
    def policy(self) -> Predictor: ...


def _default_derive(ds: Dataset) -> DerivedPolicy:
    from aopi_hw.learning.derive import derive_policy

    return derive_policy(ds)


class PracticeLoop:
    """Practice cycles over a dataset file (see the module doc).

    ``goals``: the practice set (k, 3); ``runs``: how many cycles (<= k; default k). The order
    is a permutation drawn from ``seed``, i.e. goals are drawn without replacement.
    ``derive(dataset)`` returns an object with ``.policy`` (and optionally ``.describe()``);
    the default re-derives with :func:`aopi_hw.learning.derive.derive_policy`.

    The loop is callable: ``loop()`` runs the next cycle and returns its run id, which is the
    executor the advising app takes.
    """

    def __init__(self, dataset_path: str | Path, goals: np.ndarray, execute: Executor, *,
                 runs: int | None = None, seed: int = 0,
                 derive: Callable[[Dataset], Derived] = _default_derive) -> None:
        g = np.asarray(goals, dtype=float).reshape(-1, 3)
        if g.shape[0] == 0:
            raise AdviceError("the practice set holds no goals")
        n = g.shape[0] if runs is None else int(runs)
        if not 1 <= n <= g.shape[0]:
            raise AdviceError(f"runs must be within 1..{g.shape[0]} (the practice set's size), "
                              f"got {runs}")
        self.dataset_path = Path(dataset_path)
        self.goals = g
        self.order = [int(i) for i in np.random.default_rng(seed).permutation(g.shape[0])[:n]]
        self._execute = execute
        self._derive = derive
        self.steps: list[PracticeStep] = []
        #: called with every tick of a running execution (set by the advising app)
        self.on_tick: Callable[[TickRecord], None] | None = None
        self._loop: ControlLoop | None = None
        self._lock = threading.Lock()

    @property
    def runs(self) -> int:
        """Cycles in total."""
        return len(self.order)

    @property
    def remaining(self) -> int:
        """Cycles not yet run."""
        return self.runs - len(self.steps)

    def next_goal(self) -> Goal3 | None:
        """The goal the next cycle will use (None when exhausted)."""
        if not self.remaining:
            return None
        g = self.goals[self.order[len(self.steps)]]
        return (float(g[0]), float(g[1]), float(g[2]))

    def next_execution(self) -> PracticeStep:
        """Re-derive the policy, execute it to the next goal; the cycle's :class:`PracticeStep`."""
        goal = self.next_goal()
        if goal is None:
            raise PracticeExhausted(
                f"the practice set is done: all {self.runs} goals were executed")
        index = len(self.steps)
        with Dataset.open(self.dataset_path, create=False) as ds:
            derived = self._derive(ds)
            info = derived.describe() if hasattr(derived, "describe") else {}
            req = ExecutionRequest(index, goal, derived.policy, info, ds, self._set_loop,
                                   self.on_tick)
            try:
                run_id = int(self._execute(req))
            finally:
                self._set_loop(None)
        step = PracticeStep(index, goal, run_id)
        self.steps.append(step)
        log.info("practice %d/%d: goal %s -> run %d", index + 1, self.runs, goal, run_id)
        return step

    def __call__(self) -> int:
        return self.next_execution().run_id

    def _set_loop(self, loop: ControlLoop | None) -> None:
        with self._lock:
            self._loop = loop

    def stop(self) -> None:
        """Ask a running execution to stop (zero command, run ends as aborted). Thread-safe."""
        with self._lock:
            loop = self._loop
        if loop is not None and hasattr(loop, "request_stop"):
            loop.request_stop("advisor")
