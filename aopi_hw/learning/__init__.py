"""The learning core: pure array code, no I/O, no bus, no emulator, no UI.

- :mod:`~aopi_hw.learning.observation`: the paper's 3-D observation of a goal;
- :mod:`~aopi_hw.learning.policy`: locally weighted learning, eq. (1);
- :mod:`~aopi_hw.learning.tuning`: cross-validated bandwidths Sigma^-1;
- :mod:`~aopi_hw.learning.operators`: the nine advice-operators of Fig. 3;
- :mod:`~aopi_hw.learning.derive`: the one derivation of a policy from a dataset's D, used
  by every command that runs, previews or evaluates a policy.
"""
