"""``rmp_usb``: the Segway RMP's USB port as a python-can interface (plugin).

The RMP's FTDI bridge (VID 0x0403, PID 0xE729) carries one CAN frame per 18-byte packet
(:mod:`rmp_can.usbframe`, docs/protocol.md §8). This bus speaks that framing over pyserial,
so every python-can tool works on it::

    can_logger -i rmp_usb -c /dev/segway_rmp -f run.log
    python -c "import can; print(can.Bus(interface='rmp_usb', channel='/dev/ttyUSB0').recv(1))"

``channel`` is a device path (``/dev/ttyUSB0``, ``/dev/segway_rmp``, a pty slave) or any
pyserial URL (``loop://``, ``rfc2217://host:port``, ``socket://host:port``).

Behaviour:

- Each status message arrives twice, tagged channel A (0xAA) and channel B (0xBB); the B copy is
  dropped unless ``keep_channel_b=True``. ``msg.channel`` is ``"A"`` or ``"B"``.
- The stream is resynchronised on garbage; checksum failures and skipped bytes are counted in
  :attr:`RMPUSBBus.stats`, never raised.
- Filters are applied inside the bus, so a filtered-out frame does not end a ``recv(0)``.
- ``send`` writes exactly one host->RMP packet (18 bytes) per message.
- The port is opened exclusively (pyserial's ``exclusive=True``: an ``flock`` on the device):
  two clients on one port would each get only some of the frames, so a second client is
  refused with a message naming the cause. ``exclusive=False`` allows it anyway.
- Serial failures surface as ``can.CanInitializationError`` (opening) or
  ``can.CanOperationError`` (reading/writing), the python-can convention; the cause is kept.
"""

from __future__ import annotations

import logging
import os
import select
import time
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any

import can
import serial

from rmp_can.errors import CodecError
from rmp_can.usbframe import CHANNEL_B, USBDeframer, build_host_packet

log = logging.getLogger(__name__)

#: FTDI vendor id and the RMP's product id (docs/protocol.md §1).
RMP_USB_VID = 0x0403
RMP_USB_PID = 0xE729
DEFAULT_BAUDRATE = 460800
#: Largest single blocking read slice; bounds how late a shutdown is noticed (s).
DEFAULT_READ_TIMEOUT_S = 0.005
_READ_CHUNK = 4096


@dataclass
class USBBusStats:
    """Counters of one :class:`RMPUSBBus` (all since open).

    ``packets``: valid packets; ``checksum_errors``: packet-shaped runs with a bad checksum;
    ``garbage_bytes``: bytes skipped to resynchronise; ``channel_b_dropped``: B duplicates
    dropped; ``filtered``: frames rejected by the bus filters; ``bytes_read``/``bytes_written``.
    """

    packets: int = 0
    checksum_errors: int = 0
    garbage_bytes: int = 0
    channel_b_dropped: int = 0
    filtered: int = 0
    bytes_read: int = 0
    bytes_written: int = 0

    def to_dict(self) -> dict[str, int]:
        return asdict(self)


class RMPUSBBus(can.BusABC):
    """python-can bus over the RMP's USB serial port (see the module docstring).

    :param channel: device path or pyserial URL.
    :param baudrate: serial rate (default 460800, what the RMP's FTDI bridge runs at).
    :param keep_channel_b: deliver channel-B duplicates too (default: drop them).
    :param read_timeout_s: longest single blocking read (s); ``recv(timeout)`` loops over these.
    :param write_timeout_s: serial write timeout (s).
    :param exclusive: lock the port so that no second client can open it (default True).
    :param can_filters: python-can filters.
    :param kwargs: other python-can options (``bitrate``, ``single_handle``, ...) are accepted
        and ignored: the USB bridge has no CAN settings of its own.
    """

    def __init__(self, channel: str | None = None, *, baudrate: int = DEFAULT_BAUDRATE,
                 keep_channel_b: bool = False,
                 read_timeout_s: float = DEFAULT_READ_TIMEOUT_S,
                 write_timeout_s: float = 0.1,
                 exclusive: bool = True,
                 can_filters: can.typechecking.CanFilters | None = None,
                 **kwargs: Any) -> None:
        if not channel:
            raise can.CanInitializationError(
                "rmp_usb needs a channel: a serial device such as /dev/ttyUSB0 or "
                "/dev/segway_rmp, or a pyserial URL such as loop://")
        ignored = {k: v for k, v in kwargs.items() if k not in ("bitrate", "single_handle")}
        if ignored:
            log.debug("rmp_usb ignores options %s", ignored)
        self.channel = str(channel)
        self.channel_info = f"Segway RMP USB on {self.channel}"
        self.keep_channel_b = bool(keep_channel_b)
        self._deframer = USBDeframer("rmp_to_host")
        self._pending: deque[can.Message] = deque()
        self._counts = USBBusStats()
        try:
            self._serial = serial.serial_for_url(
                self.channel, baudrate=int(baudrate), timeout=float(read_timeout_s),
                write_timeout=float(write_timeout_s), exclusive=bool(exclusive))
        except (serial.SerialException, OSError, ValueError) as exc:
            if "exclusively lock" in str(exc):
                raise can.CanInitializationError(
                    f"RMP USB port {self.channel!r} is already in use by another program "
                    "(two clients on one port would steal each other's frames); close the "
                    "other one first") from exc
            raise can.CanInitializationError(
                f"cannot open RMP USB port {self.channel!r}: {exc}") from exc
        self._write_timeout_s = float(write_timeout_s)
        # a real device or pty: write to its descriptor ourselves (see _write_fd)
        self._fd: int | None = None
        if isinstance(self._serial, serial.Serial) and type(self._serial).__module__ == \
                "serial.serialposix":
            try:
                self._fd = self._serial.fileno()
            except (serial.SerialException, OSError, AttributeError):
                self._fd = None
        super().__init__(channel=self.channel, can_filters=can_filters, **kwargs)

    # --- receiving ------------------------------------------------------------------------

    @property
    def stats(self) -> USBBusStats:
        """A snapshot of the counters (deframer counts merged in)."""
        d = self._deframer.stats
        s = self._counts
        return USBBusStats(d.packets, d.checksum_errors, d.garbage_bytes, s.channel_b_dropped,
                           s.filtered, s.bytes_read, s.bytes_written)

    def _ingest(self, data: bytes) -> None:
        self._counts.bytes_read += len(data)
        now = time.time()
        keep_b = self.keep_channel_b
        match = self._matches_filters
        for frame in self._deframer.feed(data):
            is_b = frame.channel == CHANNEL_B
            if is_b and not keep_b:
                self._counts.channel_b_dropped += 1
                continue
            msg = can.Message(timestamp=now, arbitration_id=frame.can_id, is_extended_id=False,
                              data=frame.data, dlc=8, channel="B" if is_b else "A",
                              is_rx=True)
            if match(msg):
                self._pending.append(msg)
            else:
                self._counts.filtered += 1

    def _read(self, blocking: bool) -> None:
        ser = self._serial
        try:
            waiting = ser.in_waiting
            if waiting:
                data = ser.read(min(waiting, _READ_CHUNK))
            elif blocking:
                data = ser.read(1)  # waits up to read_timeout_s
                if data:
                    more = ser.in_waiting
                    if more:
                        data += ser.read(min(more, _READ_CHUNK))
            else:
                return
        except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
            # TypeError/AttributeError: pyserial's way of failing on a port closed under it
            raise can.CanOperationError(f"reading {self.channel!r} failed: {exc}") from exc
        if data:
            self._ingest(data)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        pending = self._pending
        if pending:
            return pending.popleft(), True
        if timeout is not None and timeout <= 0:
            self._read(blocking=False)
            return (pending.popleft() if pending else None), True
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            self._read(blocking=True)
            if pending:
                return pending.popleft(), True
            if deadline is not None and time.monotonic() >= deadline:
                return None, True

    # --- sending --------------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Write one host->RMP packet for ``msg`` (11-bit id, 8 data bytes)."""
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            raise can.CanOperationError(
                "the RMP USB port carries only 11-bit data frames with 8 bytes")
        try:
            packet = build_host_packet(msg.arbitration_id, bytes(msg.data))
        except CodecError as exc:
            raise can.CanOperationError(f"cannot frame {msg}: {exc}") from exc
        ser = self._serial
        fd = self._fd
        try:
            if fd is not None:
                self._write_fd(fd, packet, self._write_timeout_s if timeout is None else timeout)
                written: int | None = len(packet)
            else:  # a pyserial URL transport (loop://, socket://): its own write
                if timeout is not None and timeout != ser.write_timeout:
                    ser.write_timeout = timeout
                written = ser.write(packet)
            # no flush(): tcdrain would block the control loop until the FTDI drained the URB
        except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
            raise can.CanOperationError(f"writing {self.channel!r} failed: {exc}") from exc
        if written is not None and written != len(packet):
            raise can.CanOperationError(
                f"short write on {self.channel!r}: {written} of {len(packet)} bytes")
        self._counts.bytes_written += len(packet)

    def _write_fd(self, fd: int, packet: bytes, timeout_s: float) -> None:
        # pyserial's own write() waits for the port to be writable again *after* writing all
        # the bytes and raises "Write timeout" if that takes longer than the timeout (a busy
        # machine, a slow reader on a pty): a packet that went out would end the run as a
        # transport error. Here only bytes still unsent when the timeout passes are an error.
        view = memoryview(packet)
        deadline = time.monotonic() + max(float(timeout_s), 0.0)
        while view:
            try:
                n = os.write(fd, view)
            except (BlockingIOError, InterruptedError):
                n = 0
            view = view[n:]
            if not view:
                return
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([], [fd], [], left)[1]:
                raise can.CanOperationError(
                    f"writing {self.channel!r} timed out: {len(view)} of {len(packet)} bytes "
                    f"not accepted within {timeout_s:g} s (is the RMP reading its port?)")

    # --- lifecycle ------------------------------------------------------------------------

    def shutdown(self) -> None:
        """Close the serial port; safe to call more than once."""
        if self._is_shutdown:
            return
        super().shutdown()
        try:
            self._serial.close()
        except (serial.SerialException, OSError) as exc:
            log.debug("closing %s: %s", self.channel, exc)

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        """RMP USB bridges plugged into this machine (FTDI 0403:e729)."""
        try:
            from serial.tools import list_ports
            ports = list_ports.comports()
        except Exception as exc:  # noqa: BLE001 - detection must never break can.detect_*
            log.debug("listing serial ports failed: %s", exc)
            return []
        return [{"interface": "rmp_usb", "channel": p.device} for p in ports
                if p.vid == RMP_USB_VID and p.pid == RMP_USB_PID]
