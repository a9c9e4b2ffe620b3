"""A light in-process python-can bus pair for lockstep simulation.

python-can's ``virtual`` interface deep-copies each message (~7 us a frame here), which caps
a lockstep driver+emulator pair near 150x real time at 800 status frames per simulated
second. :func:`make_link_pair` gives two :class:`LinkBus` ends joined by deques: a message
sent on one end is received, as the same object, on the other. It is a real
``can.BusABC`` (filters, ``recv``, context manager), so the driver and the emulator use it
exactly as any other bus; every frame still goes through the codec on both sides.

Senders must not mutate a message after sending it (nothing in this project does).
"""

from __future__ import annotations

import threading
from collections import deque
from typing import Any

import can


class LinkBus(can.BusABC):
    """One end of an in-process point-to-point link (create with :func:`make_link_pair`)."""

    def __init__(self, channel: str = "link", *, can_filters: Any = None,
                 receive_own_messages: bool = False, **kwargs: Any) -> None:
        self.channel_info = f"in-process link {channel!r}"
        self._rx: deque[can.Message] = deque()
        self._peer: LinkBus | None = None
        self._cond = threading.Condition()
        self._waiting = False
        self._own = receive_own_messages
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    def _deliver(self, msg: can.Message) -> None:
        self._rx.append(msg)
        if self._waiting:
            with self._cond:
                self._cond.notify_all()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._is_shutdown:
            raise can.CanOperationError("link bus is shut down")
        peer = self._peer
        if peer is not None and not peer._is_shutdown:
            peer._deliver(msg)
        if self._own:
            self._deliver(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # Filter here (returning already_filtered=True) so that a non-matching message
        # does not end a non-blocking recv(0) early, as BusABC.recv would.
        rx = self._rx
        match = self._matches_filters
        while rx:
            msg = rx.popleft()
            if match(msg):
                return msg, True
        if timeout is not None and timeout <= 0:
            return None, True
        with self._cond:
            self._waiting = True
            try:
                if not rx:
                    self._cond.wait(timeout)
            finally:
                self._waiting = False
        while rx:
            msg = rx.popleft()
            if match(msg):
                return msg, True
        return None, True

    @property
    def pending(self) -> int:
        """Messages waiting to be received on this end."""
        return len(self._rx)

    def shutdown(self) -> None:
        super().shutdown()
        with self._cond:
            self._cond.notify_all()


def make_link_pair(name: str = "link") -> tuple[LinkBus, LinkBus]:
    """Two joined bus ends: what one sends, the other receives."""
    a, b = LinkBus(f"{name}.a"), LinkBus(f"{name}.b")
    a._peer, b._peer = b, a
    return a, b
