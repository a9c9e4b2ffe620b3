"""Where the emulated RMP attaches, besides any python-can bus (:class:`~virtual_rmp.node.CanPort`):

- :class:`PtyPort`: the RMP's USB protocol (docs/protocol.md §8) on a pseudo-terminal. Every
  status frame goes out twice, as 18-byte packets tagged 0xAA then 0xBB
  (``rmp_can.usbframe.build_rmp_packet``); host packets are parsed with
  ``USBDeframer("host_to_rmp")``. ``link_path`` makes a symlink to the pty slave so that
  ``can.Bus(interface="rmp_usb", channel=PATH)`` connects from another process.
- :class:`SocketcandPort`: a socketcand-protocol TCP endpoint on the loopback interface only,
  speaking the subset python-can's ``socketcand`` client uses (``< hi >``, ``< open CH >``,
  ``< rawmode >``, ``< frame ID SEC.USEC DATA >`` out, ``< send ID DLC B0 B1 ... >`` in,
  ``< error ... >`` for bus-off).

Both are non-blocking :class:`~virtual_rmp.node.Port` s polled by ``VirtualRMP.step``.
"""

from __future__ import annotations

import errno
import ipaddress
import logging
import os
import select
import socket
import time
import tty
from collections.abc import Callable

from rmp_can import usbframe
from rmp_can.errors import ConfigurationError

log = logging.getLogger(__name__)


class PtyPort:
    """The RMP USB protocol on a pseudo-terminal (one end kept by the emulator).

    ``link_path``: create a symlink there to the slave device (replacing a stale symlink,
    never a regular file). The slave is held open so the pty survives clients coming and
    going; output that no client reads is dropped once the tty buffer is full, as a serial
    port with nobody listening would.
    """

    carries_ui_heartbeat = False
    #: USB packets always carry 8 data bytes (a frame cannot be made short)
    fixed_length = True

    def __init__(self, link_path: str | None = None) -> None:
        if link_path:
            check_link_path(link_path)  # before the pty exists: nothing to undo on refusal
        self._closed = False
        self.link_path: str | None = None
        self.master_fd, self.slave_fd = os.openpty()
        tty.setraw(self.slave_fd)
        os.set_blocking(self.master_fd, False)
        self.slave_name = os.ttyname(self.slave_fd)
        self.deframer = usbframe.USBDeframer("host_to_rmp")
        self.dropped_bytes = 0
        if link_path:
            try:
                if os.path.islink(link_path):
                    os.unlink(link_path)
                os.symlink(self.slave_name, link_path)
            except OSError as exc:
                self.close()
                raise ConfigurationError(
                    f"cannot make the link {link_path}: {exc.strerror}") from None
            self.link_path = link_path

    @property
    def path(self) -> str:
        """What a client opens: the symlink if one was made, else the slave device."""
        return self.link_path or self.slave_name

    def poll(self) -> list[tuple[int, bytes]]:
        out: list[tuple[int, bytes]] = []
        while True:
            try:
                chunk = os.read(self.master_fd, 4096)
            except BlockingIOError:
                break
            except OSError as exc:          # EIO: no slave open (cannot happen while we hold it)
                if exc.errno == errno.EIO:
                    break
                raise
            if not chunk:
                break
            out.extend((f.can_id, f.data) for f in self.deframer.feed(chunk))
        return out

    def _write(self, data: bytes) -> None:
        try:
            n = os.write(self.master_fd, data)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            if exc.errno not in (errno.EIO, errno.EAGAIN):
                raise
            n = 0
        if n < len(data):
            # a partial packet would desynchronise the reader for one packet; the deframer
            # copes, and a full buffer means nobody is reading anyway
            self.dropped_bytes += len(data) - n

    def send_frame(self, can_id: int, data: bytes, t_s: float, corrupt: bool = False) -> None:
        a = usbframe.build_rmp_packet(can_id, data, usbframe.CHANNEL_A)
        b = usbframe.build_rmp_packet(can_id, data, usbframe.CHANNEL_B)
        if corrupt:                      # a wrong checksum byte on both copies
            a = a[:17] + bytes(((a[17] + 1) & 0xFF,))
            b = b[:17] + bytes(((b[17] + 1) & 0xFF,))
        self._write(a + b)

    def send_error(self, t_s: float) -> None:
        # USB has no error frames: a bus-off RMP sends line noise (bytes that fail the checksum)
        self._write(bytes((usbframe.START, usbframe.STATUS_MARK, usbframe.CHANNEL_A))
                    + bytes(14) + b"\x00")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for fd in (self.master_fd, self.slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass
        if self.link_path and os.path.islink(self.link_path):
            try:
                os.unlink(self.link_path)
            except OSError:
                pass


def check_link_path(link_path: str) -> None:
    """Refuse a ``--pty-link`` that cannot be a new symlink: a directory, a file that is not
    a symlink, a missing or unwritable parent directory."""
    parent = os.path.dirname(os.path.abspath(link_path))
    if os.path.isdir(link_path) and not os.path.islink(link_path):
        raise ConfigurationError(f"--pty-link {link_path} is a directory: give the path of the "
                                 f"link to make, e.g. {os.path.join(link_path, 'rmp')}")
    if os.path.exists(link_path) and not os.path.islink(link_path):
        raise ConfigurationError(f"{link_path} exists and is not a symlink; refusing to replace it")
    if not os.path.isdir(parent):
        raise ConfigurationError(f"--pty-link {link_path}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigurationError(f"--pty-link {link_path}: directory {parent} is not writable")


def check_loopback(host: str) -> str:
    """Refuse anything but a loopback address (the endpoint has no authentication)."""
    try:
        addr = ipaddress.ip_address(socket.gethostbyname(host) if host == "localhost" else host)
    except ValueError:
        raise ConfigurationError(f"socketcand host must be a loopback IP address such as "
                                 f"127.0.0.1, got {host!r}") from None
    if not addr.is_loopback:
        raise ConfigurationError(f"refusing to serve socketcand on {host}: the endpoint is "
                                 "unauthenticated and binds to loopback only (use 127.0.0.1)")
    return str(addr)


class _Client:
    def __init__(self, sock: socket.socket, now_s: float) -> None:
        self.sock = sock
        self.buf = ""
        self.state = "hi"          # -> "opened" -> "raw"
        self.raw_since_s = now_s
        self.out = bytearray()


class SocketcandPort:
    """A socketcand-protocol endpoint (loopback only) as a :class:`~virtual_rmp.node.Port`.

    ``port=0`` picks a free port (see :attr:`address`). Several clients may connect; every
    one in raw mode receives every status frame; frames any client sends reach the emulator.
    ``raw_settle_s``: after ``< rawmode >`` is acknowledged, frames start this much later,
    because python-can's client reads the acknowledgement with a single ``recv`` and would
    fail if frames arrived glued to it.
    """

    carries_ui_heartbeat = True

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, channel: str = "can0",
                 raw_settle_s: float = 0.2,
                 wall_clock: Callable[[], float] = time.monotonic) -> None:
        host = check_loopback(host)
        self.channel = channel
        self.raw_settle_s = raw_settle_s
        self._now = wall_clock
        family = socket.AF_INET6 if ":" in host else socket.AF_INET   # ::1 passes the check
        self._listener = socket.socket(family, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listener.bind((host, port))
        self._listener.listen(4)
        self._listener.setblocking(False)
        self.address = self._listener.getsockname()
        self._clients: list[_Client] = []
        self._closed = False

    # --- connection handling -------------------------------------------------------------------

    def _accept(self) -> None:
        while True:
            try:
                sock, peer = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            c = _Client(sock, self._now())
            self._clients.append(c)
            log.info("socketcand client %s connected", peer)
            self._queue(c, "< hi >")

    def _queue(self, c: _Client, text: str) -> None:
        c.out += text.encode("ascii")
        self._flush(c)

    def _flush(self, c: _Client) -> None:
        if not c.out:
            return
        try:
            n = c.sock.send(c.out)
            del c.out[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._drop(c)
            return
        if len(c.out) > 1 << 20:          # a client that stopped reading: cut it loose
            self._drop(c)

    def _drop(self, c: _Client) -> None:
        if c in self._clients:
            self._clients.remove(c)
            try:
                c.sock.close()
            except OSError:
                pass
            log.info("socketcand client disconnected")

    def _handle(self, c: _Client, cmd: str, out: list[tuple[int, bytes]]) -> None:
        words = cmd.split()
        if not words:
            return
        op = words[0]
        if op == "open" and c.state == "hi":
            if len(words) >= 2 and words[1] != self.channel:
                log.info("client asked for channel %r, serving %r", words[1], self.channel)
            c.state = "opened"
            self._queue(c, "< ok >")
        elif op == "rawmode" and c.state in ("opened", "raw"):
            c.state = "raw"
            c.raw_since_s = self._now()
            self._queue(c, "< ok >")
        elif op == "send" and c.state == "raw" and len(words) >= 3:
            try:
                can_id = int(words[1], 16)
                dlc = int(words[2], 16)
                data = bytes(int(b, 16) for b in words[3:3 + dlc])
            except ValueError:
                self._queue(c, "< error malformed send >")
                return
            if len(data) != dlc:
                self._queue(c, "< error short send >")
                return
            out.append((can_id, data))
        elif op == "echo":
            self._queue(c, "< echo >")
        else:
            self._queue(c, f"< error unsupported {op} >")

    # --- Port -------------------------------------------------------------------------------

    def poll(self) -> list[tuple[int, bytes]]:
        out: list[tuple[int, bytes]] = []
        if self._closed:
            return out
        self._accept()
        if not self._clients:
            return out
        socks = [c.sock for c in self._clients]
        readable, _, _ = select.select(socks, [], [], 0)
        for c in list(self._clients):
            if c.sock in readable:
                try:
                    chunk = c.sock.recv(65536)
                except (BlockingIOError, InterruptedError):
                    chunk = None
                except OSError:
                    chunk = b""
                if chunk == b"":
                    self._drop(c)
                    continue
                if chunk:
                    c.buf += chunk.decode("ascii", "replace")
                    while True:
                        i = c.buf.find("<")
                        j = c.buf.find(">", i + 1) if i >= 0 else -1
                        if i < 0 or j < 0:
                            if i < 0:
                                c.buf = ""
                            break
                        self._handle(c, c.buf[i + 1:j].strip(), out)
                        c.buf = c.buf[j + 1:]
            self._flush(c)
        return out

    def _broadcast(self, text: str) -> None:
        now = None
        for c in list(self._clients):
            if c.state != "raw":
                continue
            if now is None:
                now = self._now()
            if now - c.raw_since_s < self.raw_settle_s:
                continue
            c.out += text.encode("ascii")
            self._flush(c)

    def send_frame(self, can_id: int, data: bytes, t_s: float, corrupt: bool = False) -> None:
        if not self._clients:
            return
        if corrupt:
            data = data[:7]
        self._broadcast(f"< frame {can_id:03X} {t_s:.6f} {data.hex().upper()} >")

    def send_error(self, t_s: float) -> None:
        if self._clients:
            self._broadcast(f"< error {0x40:08X} {t_s:.6f} >")

    @property
    def clients(self) -> int:
        """Connected clients."""
        return len(self._clients)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for c in list(self._clients):
            self._drop(c)
        self._listener.close()


def parse_hostport(text: str) -> tuple[str, int]:
    """``"127.0.0.1:29536"`` -> ``("127.0.0.1", 29536)``; the host must be loopback."""
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        raise ConfigurationError(f"expected HOST:PORT, got {text!r}")
    if int(port) > 65535:
        raise ConfigurationError(f"port {port} is out of range (0-65535; 0 picks a free port)")
    return check_loopback(host or "127.0.0.1"), int(port)
