"""The dataset store: runs, their points, advice and the points advice synthesised (SQLite).

One file holds everything a teacher produced. ``D`` (the training set) is the points of every
*complete demonstration* run (and of unfinished demonstrations the user chose to keep) plus
the points of every advice record not retracted whose run is not discarded.

:class:`Dataset` is that file, built up in layers, each in its own module:

* :mod:`~aopi_hw.store.connection`: :class:`~aopi_hw.store.connection.DatasetFile`, opening
  (modes "r", "w", "c"), the checks and safety guarantees, locking, transactions, closing;
* :mod:`~aopi_hw.store.runs`: :class:`RunRecorder` and
  :class:`~aopi_hw.store.runs.RunStore`, recording and reading runs and their points, and
  closing the runs a dead process left ``recording``;
* :mod:`~aopi_hw.store.edits`: :class:`~aopi_hw.store.edits.RunEdits`, discarding,
  restoring, relabelling and keeping runs, with their provenance (:class:`RunChange`);
* :mod:`~aopi_hw.store.advice`: :class:`~aopi_hw.store.advice.AdviceStore`, advice, its
  points and D (``training_set``);
* :mod:`~aopi_hw.store.export`: the CSV and NumPy exports (``export_csv``, ``export_npz``)
  and ROS 2 bags.

The schema (``PRAGMA user_version`` 2) and its migrations are in :mod:`aopi_hw.store.schema`;
see ``docs/learning.md``.
"""

from __future__ import annotations

from aopi_hw.store.advice import AdviceStore
from aopi_hw.store.edits import RunEdits
from aopi_hw.store.records import AdviceRecord, RunChange, RunInfo, RunPoints
from aopi_hw.store.runs import RunRecorder
from aopi_hw.store.schema import APPLICATION_ID, MIGRATIONS, SCHEMA_VERSION

__all__ = [
    "APPLICATION_ID",
    "MIGRATIONS",
    "SCHEMA_VERSION",
    "AdviceRecord",
    "Dataset",
    "RunChange",
    "RunInfo",
    "RunPoints",
    "RunRecorder",
]


class Dataset(AdviceStore, RunEdits):
    """An aopi_hw dataset file (see the module doc). Use as a context manager.

    Opening and its modes are :class:`~aopi_hw.store.connection.DatasetFile`'s; the runs
    :class:`~aopi_hw.store.runs.RunStore`'s, their edits
    :class:`~aopi_hw.store.edits.RunEdits`' and advice and D
    :class:`~aopi_hw.store.advice.AdviceStore`'s.
    """
