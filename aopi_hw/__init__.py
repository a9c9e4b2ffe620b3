"""A-OPI (Advice-Operator Policy Improvement) learning core and robot tools.

The learning core is pure array code: :mod:`aopi_hw.observation` (the paper's 3-D
observation), :mod:`aopi_hw.policy` (locally weighted learning, eq. (1)),
:mod:`aopi_hw.tuning` (cross-validated bandwidths), :mod:`aopi_hw.operators` (the nine
advice-operators of Fig. 3) and :mod:`aopi_hw.dataset` (the SQLite store of D).
See ``docs/learning.md`` for the mathematics.
"""

__version__ = "0.1.0"
