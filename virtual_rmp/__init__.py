"""virtual_rmp: an emulated first-generation Segway RMP on the far side of a bus.

It speaks the real protocol through ``rmp_can``'s codec and USB framing (never its own copy),
with balancing dynamics, the firmware's modes and watchdog, and fault injection.

- :mod:`virtual_rmp.params`   the documented physical parameter set
- :mod:`virtual_rmp.dynamics` wheeled inverted pendulum + LQR, tractor drive, encoders (pure)
- :mod:`virtual_rmp.firmware` modes, commands, watchdog, configuration, battery, status cycle
- :mod:`virtual_rmp.faults`   fault configuration and injection
- :mod:`virtual_rmp.node`     :class:`VirtualRMP` (lockstep ``step``) and :class:`RealTimeRunner`
- :mod:`virtual_rmp.serve`    pty (RMP USB) and socketcand endpoints
- :mod:`virtual_rmp.cli`      the ``virtual-rmp`` command
"""

from virtual_rmp.faults import FaultConfig, burst  # noqa: F401
from virtual_rmp.node import RealTimeRunner, VirtualRMP  # noqa: F401
from virtual_rmp.params import Realism, RMPParams, params_for  # noqa: F401

__all__ = ["FaultConfig", "burst", "RealTimeRunner", "VirtualRMP", "Realism", "RMPParams",
           "params_for"]
