"""The dataset D in one SQLite file, and how a run ended.

- :mod:`~aopi_hw.store.dataset`: :class:`~aopi_hw.store.dataset.Dataset`, the store of runs,
  points and advice (:mod:`~aopi_hw.store.records` its rows, :mod:`~aopi_hw.store.schema`
  its tables), made of :mod:`~aopi_hw.store.connection` (opening, checks, transactions),
  :mod:`~aopi_hw.store.runs` (recording and reading runs, recovery after a crash),
  :mod:`~aopi_hw.store.edits` (relabelling and discarding) and :mod:`~aopi_hw.store.advice`
  (advice and the training set);
- :mod:`~aopi_hw.store.files`: what a path holds before and while SQLite opens it;
  :mod:`~aopi_hw.store.salvage`: recovering what a damaged file still holds;
- :mod:`~aopi_hw.store.ending`: the vocabulary of a run's status and end reason;
- :mod:`~aopi_hw.store.export`: runs out in CSV, NumPy and ROS 2 bags (MCAP).
"""
