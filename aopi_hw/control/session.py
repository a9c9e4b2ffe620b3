"""A robot session: the driver, the clock the loop runs on, and (in simulation) the ground
truth a person standing next to the robot would see.

- :func:`open_sim`: the emulated RMP in this process. Lockstep by default: the loop's clock
  is the emulator's, and "sleeping" to a deadline advances the emulator to it, so a run is
  fast and bit-for-bit repeatable from a seed. ``realtime=True`` runs the emulator in a
  thread from the monotonic clock over python-can's ``virtual`` bus instead.
- :func:`open_robot`: a real robot over any python-can bus (or the ``rmp_usb`` plugin), on
  the monotonic clock with a short spin before each deadline.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from aopi_hw.control.loop import Driver, Located
from rmp_can.clock import Clock, MonotonicClock
from rmp_can.limits import MotionLimits

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    import argparse

    import can

    from aopi_hw.control.arming import Keys
    from virtual_rmp.node import VirtualRMP

Pose = tuple[float, float, float]
_sim_channels = itertools.count()


class Steppable(Protocol):
    """What the lockstep clock drives: the emulator's time line."""

    @property
    def now_s(self) -> float: ...

    def step(self, until_s: float) -> object: ...


class SessionDriver(Driver, Protocol):
    """The driver a session holds: the loop's :class:`~aopi_hw.control.loop.Driver` plus what the
    commands use between runs (:class:`rmp_can.driver.RMPDriver` is the implementation)."""

    def reset_integrators(self, mask: int = ..., *, software_fallback: bool = ...,
                          settle_s: float = ...) -> object: ...

    def clear_faults(self) -> None: ...

    def close(self) -> None: ...


class LockstepClock:
    """The emulator's time line as the loop's clock: ``sleep_until`` steps the emulator to
    the deadline, and time does not move while the loop works (the loop is infinitely fast
    in simulation; real-time figures come from the benchmarks). The emulator integrates in
    whole 1 ms steps, so the clock keeps its own time and never runs behind a deadline."""

    def __init__(self, node: Steppable) -> None:
        self.node = node
        self.t = float(node.now_s)

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline_s: float) -> None:
        if deadline_s > self.t:
            self.node.step(deadline_s)
            self.t = deadline_s


@dataclass
class Session:
    """What an episode needs; close it (or use ``with``) to release buses and threads."""

    driver: SessionDriver
    clock: Clock
    model: str
    simulated: bool
    lockstep: bool
    ground_truth: Callable[[], Pose] | None = None
    node: VirtualRMP | None = None
    limits: MotionLimits = field(default_factory=MotionLimits)
    #: the operator's console keys (arming, the stop key) on an armed robot; None in sim
    keys: Keys | None = None
    #: the raw CAN log this session writes (``--can-log``), recorded in each run's meta
    can_log: str | None = None
    _closers: list[Callable[[], None]] = field(default_factory=list)

    def close(self) -> None:
        while self._closers:
            fn = self._closers.pop()
            try:
                fn()
            except Exception:  # closing must go on for the rest
                log.exception("error while closing the session")

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def track_m(self) -> float:
        from rmp_can.units import get_profile
        return get_profile(self.model).track_m


def _tap(bus: can.BusABC, can_log: str | None,
         now: Callable[[], float] | None = None) -> can.BusABC:
    """``bus``, or ``bus`` with its raw traffic logged by python-can's ``can.Logger``.
    ``now`` stamps sent frames (lockstep: the emulator's time line, as received frames)."""
    if not can_log:
        return bus
    from rmp_can.tap import logging_bus
    return logging_bus(bus, can_log, now=now)


#: Staleness window of the in-process real-time emulator. It shares this process (and its
#: GIL) with the loop, so when the process is descheduled the *robot* stalls too, and on
#: wake-up the loop may poll before the emulator thread has caught up: an artefact of
#: emulating in-process, not of a robot, whose frames queue in the adapter while the host
#: is descheduled. The lockstep emulator and real robots keep the driver's 0.1 s.
REALTIME_SIM_STALE_AFTER_S = 0.3


def open_sim(*, seed: int = 0, model: str = "rmp200", mode: str = "balance",
             realtime: bool = False,
             faults: Any = None,  # Any: a virtual_rmp.faults.FaultConfig, not importable here
             stale_after_s: float | None = None, warmup_s: float = 0.05,
             can_log: str | None = None, limits: MotionLimits | None = None,
             **node_kwargs: Any) -> Session:  # Any: VirtualRMP's keywords, passed on unchanged
    """An emulated robot at the origin, ready (a status cycle already received).
    ``can_log``: also write the raw CAN traffic to this file (.log, .blf, .asc).
    ``limits``: the session's motion limits (driver, safety layer, teacher)."""
    limits = limits or MotionLimits()
    from rmp_can.driver import RMPDriver
    from virtual_rmp.node import VirtualRMP

    if realtime:
        import can

        from virtual_rmp.node import RealTimeRunner
        chan = f"aopi-sim-{next(_sim_channels)}"
        far = can.Bus(interface="virtual", channel=chan, receive_own_messages=False)
        near = can.Bus(interface="virtual", channel=chan, receive_own_messages=False)
        node = VirtualRMP(far, profile=model, seed=seed, mode=mode, faults=faults, **node_kwargs)
        clock: Clock = MonotonicClock(spin_s=0.001)
        runner = RealTimeRunner(node)
        tapped = _tap(near, can_log)
        driver = RMPDriver(tapped, profile=model, clock=clock, limits=limits,
                           stale_after_s=stale_after_s or REALTIME_SIM_STALE_AFTER_S)
        s = Session(driver, clock, model, simulated=True, lockstep=False, node=node,
                    ground_truth=lambda: _pose(node.ground_truth), limits=limits,
                    can_log=can_log)
        s._closers += [far.shutdown, near.shutdown, tapped.shutdown, node.close, runner.stop,
                       driver.close]
        runner.start()
        clock.sleep_until(clock.now() + max(warmup_s, 0.05))
        driver.poll()
        return s
    from rmp_can.link import make_link_pair
    near, far = make_link_pair("aopi-sim")
    node = VirtualRMP(far, profile=model, seed=seed, mode=mode, faults=faults, **node_kwargs)
    clock = LockstepClock(node)
    tapped = _tap(near, can_log, now=clock.now)
    driver = RMPDriver(tapped, profile=model, clock=clock, limits=limits,
                       stale_after_s=stale_after_s or 0.1)
    s = Session(driver, clock, model, simulated=True, lockstep=True, node=node,
                ground_truth=lambda: _pose(node.ground_truth), limits=limits, can_log=can_log)
    s._closers += [far.shutdown, near.shutdown, tapped.shutdown, node.close, driver.close]
    clock.sleep_until(clock.now() + warmup_s)
    driver.poll()
    return s


def _pose(gt: Located) -> Pose:
    """The emulator's ground truth (:class:`virtual_rmp.dynamics.GroundTruth`) as a pose."""
    return (float(gt.x_m), float(gt.y_m), float(gt.theta_rad))


def open_robot(bus_args: argparse.Namespace | Mapping[str, object], *, model: str = "rmp200",
               stale_after_s: float = 0.1,
               spin_s: float = 0.001, status_timeout_s: float = 2.0,
               can_log: str | None = None, limits: MotionLimits | None = None) -> Session:
    """A real robot over the buses the options name (see :mod:`rmp_can.bus`)."""
    from rmp_can.bus import open_buses
    from rmp_can.driver import RMPDriver
    from rmp_can.tap import logging_bus

    buses = open_buses(bus_args)
    if can_log:  # log what the first (read) bus carries, commands included
        buses[0] = logging_bus(buses[0], can_log, owns_bus=True)
    clock = MonotonicClock(spin_s=spin_s)
    limits = limits or MotionLimits()
    driver = RMPDriver(buses if len(buses) > 1 else buses[0], profile=model, clock=clock,
                       stale_after_s=stale_after_s, owns_bus=True, limits=limits)
    s = Session(driver, clock, model, simulated=False, lockstep=False, limits=limits,
                can_log=can_log)
    s._closers.append(driver.close)
    try:
        driver.wait_for_cycle(status_timeout_s)
    except Exception:
        s.close()
        raise
    return s
