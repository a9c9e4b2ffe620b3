"""A pass-through bus that shows every frame, both directions, to python-can listeners.

``TapBus(bus, [can.Logger("run.blf")])`` records a session's raw CAN traffic in a standard
format (candump ``.log``, ``.blf``, ``.asc``, ...) without the driver knowing: it is just
another ``can.BusABC``. Received frames keep ``is_rx=True``; sent frames are shown with
``is_rx=False`` and, if they carry no timestamp, the wall-clock time they were sent.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import Any

import can


class TapBus(can.BusABC):
    """Wraps ``bus``; every received and sent message is passed to each listener."""

    def __init__(self, bus: can.BusABC, listeners: Iterable[Callable[[can.Message], Any]],
                 *, owns_bus: bool = False, now: Callable[[], float] | None = None,
                 **kwargs: Any) -> None:
        self.inner = bus
        # stamps sent frames that carry no timestamp; defaults to the wall clock. A lockstep
        # simulation passes its own clock so sent and received frames share one time line.
        self._now = now or time.time
        self.listeners = list(listeners)
        self.owns_bus = owns_bus
        self.channel_info = f"tap({getattr(bus, 'channel_info', bus)})"
        # BusABC keeps no channel (that is each backend's own attribute): the tap names its
        # inner bus in channel_info
        super().__init__(channel=self.channel_info, **kwargs)

    def _show(self, msg: can.Message) -> None:
        for listener in self.listeners:
            listener(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self.inner.recv(timeout)
        if msg is not None:
            self._show(msg)
        return msg, True  # the inner bus applied its own filters

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        if not msg.timestamp:
            msg.timestamp = self._now()
        msg.is_rx = False
        self._show(msg)

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        for listener in self.listeners:
            stop = getattr(listener, "stop", None)
            if stop is not None:
                stop()
        if self.owns_bus:
            self.inner.shutdown()


def logging_bus(bus: can.BusABC, path: str, *, owns_bus: bool = False,
                now: Callable[[], float] | None = None) -> TapBus:
    """``bus`` with its traffic written to ``path`` by ``can.Logger`` (format by suffix);
    ``now`` stamps sent frames without a timestamp (default: the wall clock)."""
    return TapBus(bus, [can.Logger(path)], owns_bus=owns_bus, now=now)
