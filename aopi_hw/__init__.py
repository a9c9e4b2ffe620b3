"""A-OPI (Advice-Operator Policy Improvement) on a Segway RMP: the learning core, the
control loop, the dataset and the operator's tools.

The package is four floors, each importing only the floors below it (``make lint`` checks
it with import-linter):

- :mod:`aopi_hw.learning`: pure array code -- the paper's 3-D observation, the LWL policy
  of eq. (1), the cross-validated bandwidths, the nine advice-operators and the one
  derivation of a policy from a dataset (:func:`aopi_hw.learning.derive.derive_policy`);
- :mod:`aopi_hw.store`: the SQLite dataset D (runs, points, advice; recovery and exports)
  and the vocabulary of how a run ended;
- :mod:`aopi_hw.control`: the 30 Hz control loop, its safety layer, arming, the action
  sources and one episode from start to stored record;
- the apps: :mod:`aopi_hw.advise` (the advising terminal), :mod:`aopi_hw.teleop`
  (joystick teleoperation), :mod:`aopi_hw.experiment` (the paper's test protocol and
  comparison) and :mod:`aopi_hw.cli` (the ``aopi`` command).

:mod:`aopi_hw.errors` is the one exception hierarchy every floor raises.
See ``docs/learning.md`` for the mathematics.
"""

__version__ = "0.1.0"
