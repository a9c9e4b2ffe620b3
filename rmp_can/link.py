"""A light in-process python-can bus pair for lockstep simulation.

python-can's ``virtual`` interface deep-copies each message (~7 us a frame here), which caps
a lockstep driver+emulator pair near 50x real time at 1,000 status frames per simulated
second. :func:`make_link_pair` gives two :class:`LinkBus` ends joined by deques. It is a real
``can.BusABC`` (filters, ``recv``, blocking receive, context manager): a message sent with
``send`` is received, as the same object, on the other end, and anything that uses the
python-can API on a link end (``recv``, a ``can.Notifier``, a logger) gets ``can.Message``
objects.

Two additions make the lockstep pair cheap, for peers that know they are on a link:

- :meth:`LinkBus.send_frames` hands over a whole batch of standard 11-bit data frames
  (``(can_id, payload)`` pairs, one timestamp: e.g. one status cycle) as one deque entry;
  no ``can.Message`` is built unless the receiver asks for one;
- :meth:`LinkBus.drain` takes everything waiting at once: batch frames as plain
  ``(can_id, payload, timestamp)`` tuples, anything sent with ``send`` as its message
  (:meth:`LinkBus.drain_frames`: the ``(can_id, payload)`` pairs as sent, for a receiver
  that stamps frames with its own clock).

``recv`` on the far side of ``send_frames`` builds the ``can.Message`` then (same ID, data,
timestamp, DLC; standard ID, data frame), so the two ways of receiving see the same frames
in the same order, filters applied alike.

Senders must not mutate a message or a payload after sending it (nothing in this project
does).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Sequence
from typing import Any

import can

#: What :meth:`LinkBus.drain` returns per frame: a batch frame as ``(can_id, payload,
#: timestamp_s)``, or a message that was sent with ``send``.
Drained = tuple[int, bytes, float] | can.Message
_Batch = tuple[float, Sequence[tuple[int, bytes]]]


class LinkBus(can.BusABC):
    """One end of an in-process point-to-point link (create with :func:`make_link_pair`)."""

    def __init__(self, channel: str = "link", *, can_filters: Any = None,
                 receive_own_messages: bool = False, **kwargs: Any) -> None:
        self.channel_info = f"in-process link {channel!r}"
        # entries: a can.Message, or a batch (timestamp_s, [(can_id, payload), ...])
        self._rx: deque[can.Message | _Batch] = deque()
        # the batch being read frame by frame by recv(), and the position in it
        self._batch: Sequence[tuple[int, bytes]] = ()
        self._batch_t = 0.0
        self._batch_pos = 0
        self._peer: LinkBus | None = None
        self._cond = threading.Condition()
        self._waiting = False
        self._own = receive_own_messages
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    # --- sending ----------------------------------------------------------------------------

    def _deliver(self, item: can.Message | _Batch) -> None:
        self._rx.append(item)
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

    def send_frames(self, frames: Sequence[tuple[int, bytes]], timestamp_s: float) -> None:
        """Send standard 11-bit data frames ``[(can_id, payload), ...]`` stamped
        ``timestamp_s`` (s) as one batch; the sequence must not change afterwards."""
        if self._is_shutdown:
            raise can.CanOperationError("link bus is shut down")
        if not frames:
            return
        item = (float(timestamp_s), frames)
        peer = self._peer
        if peer is not None and not peer._is_shutdown:
            peer._deliver(item)
        if self._own:
            self._deliver(item)

    # --- receiving --------------------------------------------------------------------------

    def _id_matches(self, can_id: int) -> bool:
        """``BusABC._matches_filters`` for a standard 11-bit data frame of ``can_id``."""
        for f in self._filters or ():
            if "extended" in f and f["extended"]:
                continue
            if (f["can_id"] ^ can_id) & f["can_mask"] == 0:
                return True
        return self._filters is None

    def _next(self) -> can.Message | None:
        """The next waiting message (batch frames built as can.Message), unfiltered."""
        while True:
            batch = self._batch
            pos = self._batch_pos
            if pos < len(batch):
                self._batch_pos = pos + 1
                can_id, data = batch[pos]
                # positional: timestamp, arbitration_id, is_extended_id, is_remote_frame,
                # is_error_frame, channel, dlc, data
                return can.Message(self._batch_t, can_id, False, False, False, None,
                                   len(data), data)
            if not self._rx:
                return None
            item = self._rx.popleft()
            if type(item) is tuple:
                self._batch_t, self._batch = item
                self._batch_pos = 0
                continue
            return item  # type: ignore[return-value]

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # Filter here (returning already_filtered=True) so that a non-matching message
        # does not end a non-blocking recv(0) early, as BusABC.recv would.
        match = self._matches_filters
        while True:
            msg = self._next()
            if msg is None:
                break
            if match(msg):
                return msg, True
        if timeout is not None and timeout <= 0:
            return None, True
        with self._cond:
            self._waiting = True
            try:
                if not self._rx:
                    self._cond.wait(timeout)
            finally:
                self._waiting = False
        while True:
            msg = self._next()
            if msg is None:
                return None, True
            if match(msg):
                return msg, True

    def drain(self, max_frames: int | None = None) -> list[Drained]:
        """Everything waiting (at most ``max_frames``), filtered, without blocking: frames
        sent with :meth:`send_frames` as ``(can_id, payload, timestamp_s)`` tuples, messages
        sent with ``send`` as themselves, in the order they were sent."""
        return self._drain(max_frames, True)

    def drain_frames(self, max_frames: int | None = None
                     ) -> list[tuple[int, bytes] | can.Message]:
        """As :meth:`drain`, for a receiver that stamps frames itself (the driver: its own
        clock): batch frames as the ``(can_id, payload)`` pairs they were sent as (not
        copied), messages sent with ``send`` as themselves."""
        return self._drain(max_frames, False)

    def _drain(self, max_frames: int | None, stamped: bool) -> list[Any]:
        limit = max_frames if max_frames is not None else 1 << 62
        out: list[Any] = []
        filtered = self._filters is not None
        match = self._matches_filters
        rx = self._rx
        while len(out) < limit:
            batch, pos = self._batch, self._batch_pos
            if pos < len(batch):
                t = self._batch_t
                end = min(len(batch), pos + limit - len(out))
                self._batch_pos = end
                part = batch[pos:end] if pos or end < len(batch) else batch
                if filtered:
                    part = [f for f in part if self._id_matches(f[0])]
                if stamped:
                    out += [(i, d, t) for i, d in part]
                else:
                    out += part
                continue
            if not rx:
                break
            item = rx.popleft()
            if type(item) is tuple:
                t, frames = item
                if not filtered and len(out) + len(frames) <= limit:  # the usual: all of it
                    if stamped:
                        out += [(i, d, t) for i, d in frames]
                    else:
                        out += frames
                else:                          # read it frame by frame (the branch above)
                    self._batch_t, self._batch = item
                    self._batch_pos = 0
            elif not filtered or match(item):  # type: ignore[arg-type]
                out.append(item)
        return out

    def waiting(self) -> bool:
        """Whether anything waits to be received on this end (cheaper than :attr:`pending`:
        a lockstep peer asks every emulator step)."""
        return bool(self._rx) or self._batch_pos < len(self._batch)

    @property
    def pending(self) -> int:
        """Frames waiting to be received on this end."""
        n = len(self._batch) - self._batch_pos
        for item in self._rx:
            n += len(item[1]) if type(item) is tuple else 1
        return n

    def shutdown(self) -> None:
        super().shutdown()
        with self._cond:
            self._cond.notify_all()


def make_link_pair(name: str = "link") -> tuple[LinkBus, LinkBus]:
    """Two joined bus ends: what one sends, the other receives."""
    a, b = LinkBus(f"{name}.a"), LinkBus(f"{name}.b")
    a._peer, b._peer = b, a
    return a, b
