"""Injected time. Everything that waits, times out or integrates takes a :class:`Clock`.

- :class:`MonotonicClock`: the real clock (``time.monotonic``), with an optional short spin
  before each deadline for sub-millisecond wake-up.
- :class:`FakeClock`: time moves only when told; ``sleep_until`` jumps there. Tests use it.
"""

from __future__ import annotations

import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    def now(self) -> float:
        """Seconds on a monotonic time line."""

    def sleep_until(self, deadline_s: float) -> None:
        """Return at (or as soon as possible after) ``deadline_s``."""


class MonotonicClock:
    """``time.monotonic`` with absolute-deadline sleeping.

    ``spin_s``: sleep until ``deadline - spin_s``, then busy-wait the rest. The kernel's
    sleep wake-up jitter on a loaded laptop is often 0.1-2 ms; a 1 ms spin removes most of
    it at the cost of ~3 % of one core at 30 Hz. The spin yields the GIL on every turn
    (``time.sleep(0)``): other Python threads (a logger, an in-process emulator) then run
    *before* the deadline instead of preempting the tick's work after it.
    """

    def __init__(self, spin_s: float = 0.0) -> None:
        if spin_s < 0:
            raise ValueError("spin_s must be >= 0")
        self.spin_s = spin_s

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline_s: float) -> None:
        remaining = deadline_s - time.monotonic() - self.spin_s
        if remaining > 0:
            time.sleep(remaining)
        if self.spin_s:
            while time.monotonic() < deadline_s:
                time.sleep(0)


class FakeClock:
    """A clock that only moves when advanced; ``sleep_until`` jumps to the deadline."""

    def __init__(self, start_s: float = 0.0) -> None:
        self.t = float(start_s)

    def now(self) -> float:
        return self.t

    def advance(self, dt_s: float) -> float:
        if dt_s < 0:
            raise ValueError("a clock does not run backwards")
        self.t += dt_s
        return self.t

    def sleep_until(self, deadline_s: float) -> None:
        if deadline_s > self.t:
            self.t = deadline_s
