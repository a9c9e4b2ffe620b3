"""The pty rig's fake USB cable, in a process of its own.

The cable is the robot's side of the wire: it must never pause because the host's loop
does. As a thread of the host's interpreter it did (a host thread holding the GIL while
descheduled stalls every other thread), so it runs here, in its own process, SCHED_FIFO
where permitted (:mod:`tests.faultlab.rt`), and the rig talks to it through
:class:`CableProcess`: one JSON object per line on its stdin (``garbage``, ``unplug``,
``plug``, ``tamper``: fire and forget, so the control loop that triggers a fault never
waits; ``rest_since``, ``down`` and ``snapshot`` answer one JSON line on stdout).
Timestamps are ``time.monotonic()``, one clock for every process on the machine.

    python -m tests.faultlab.cable EMULATOR_LINK HOST_LINK [--tamper KIND]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import subprocess
import sys
import threading
import time
import tty
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rmp_can import codec, ids, usbframe
from rmp_can.errors import CodecError
from tests.faultlab.judge import rest_after
from tests.faultlab.records import Received
from tests.faultlab.rt import promote_process, promote_thread
from tests.faultlab.tamper import FrameTamper

ROOT = Path(__file__).resolve().parents[2]   # the repository root


class CableRelay:
    """A fake USB cable between the driver and the emulator's pty (a thread of the cable
    process; :class:`CableProcess` is its handle in the rig).

    The driver opens :attr:`path` (a symlink to this relay's own pty). Bytes are forwarded
    both ways; host->RMP packets are decoded into :attr:`received` (the commands the robot
    got, timestamped on arrival), RMP->host channel-A 0x402 frames into :attr:`speeds`
    (the speeds the robot reports, before tampering) and the newest servo counter. Failure
    injection: :meth:`garbage` (bytes toward the driver), :meth:`unplug` / :meth:`plug`,
    and :attr:`tamper` (once begun, the status packets are rebuilt through it).
    """

    def __init__(self, emulator_link: str, path: str, tamper: FrameTamper | None = None) -> None:
        self.emulator_link, self.path = emulator_link, path
        self.tamper = tamper
        self.received: list[Received] = []
        self.speeds: list[tuple[float, float, float]] = []
        self.stream: list[tuple[float, int]] = []   # (passed on, servo counter) per cycle
        self.undelivered = 0
        self.overflows: list[tuple[float, int]] = []   # (when, bytes lost): port full
        self.to_host_bytes = 0
        self.written: list[tuple[float, int]] = []     # (when, bytes written to the host so far)
        self._servo: int | None = None
        self._servo_t = 0.0
        self._emu_fd: int | None = None
        self._host_fd: int | None = None
        self._host_slave: int | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.down = threading.Event()     # unplugged
        self._from_host = usbframe.USBDeframer("host_to_rmp")
        self._from_emu = usbframe.USBDeframer("rmp_to_host")
        self.plug()
        self._thread = threading.Thread(target=self._run, name="cable-relay", daemon=True)
        self._thread.start()

    def plug(self) -> None:
        """Plug the host side in (a new pty behind :attr:`path`)."""
        with self._lock:
            m, s = os.openpty()
            tty.setraw(s)
            os.set_blocking(m, False)
            if os.path.islink(self.path):
                os.unlink(self.path)
            os.symlink(os.ttyname(s), self.path)
            self._host_fd, self._host_slave = m, s
            self._from_host.reset()
            self.down.clear()

    def unplug(self) -> None:
        """Pull the host side out: the driver's reads and writes fail (EIO)."""
        with self._lock:
            self.down.set()
            for fd in (self._host_fd, self._host_slave):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self._host_fd = self._host_slave = None
            if os.path.islink(self.path):
                os.unlink(self.path)

    def garbage(self, data: bytes) -> None:
        """Write ``data`` toward the driver, between packets."""
        with self._lock:
            if self._host_fd is not None:
                try:
                    os.write(self._host_fd, data)
                except OSError:
                    pass

    def _open_emulator(self) -> None:
        try:
            fd = os.open(self.emulator_link, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError:
            return
        tty.setraw(fd)
        self._emu_fd = fd
        self._from_emu.reset()

    def _close_emulator(self) -> None:
        if self._emu_fd is not None:
            try:
                os.close(self._emu_fd)
            except OSError:
                pass
        self._emu_fd = None

    def _to_host(self, data: bytes) -> None:
        with self._lock:
            if self._host_fd is not None and data:
                try:
                    n = os.write(self._host_fd, data)
                except OSError:
                    n = 0
                # the host's port buffer is full (the host has not read for a long while):
                # what does not fit is lost, as on a real adapter
                now = time.monotonic()
                if n < len(data):
                    self.overflows.append((now, len(data) - n))
                self.to_host_bytes += n
                self.written.append((now, self.to_host_bytes))

    def _run(self) -> None:
        promote_thread()                         # the cable is part of the robot's side
        while not self._stop.is_set():
            if self._emu_fd is None:
                self._open_emulator()
            with self._lock:
                fds = [fd for fd in (self._emu_fd, self._host_fd) if fd is not None]
            if not fds:
                time.sleep(0.005)
                continue
            try:
                r, _, _ = select.select(fds, [], [], 0.005)
            except (OSError, ValueError):
                continue
            for fd in r:
                try:
                    data = os.read(fd, 65536)
                except BlockingIOError:
                    continue
                except OSError:
                    data = b""
                now = time.monotonic()
                if fd == self._emu_fd:
                    if not data:                    # the emulator went away
                        self._close_emulator()
                        time.sleep(0.01)
                        continue
                    out, servos = self._on_emulator(data, now)
                    self._to_host(out)
                    # the cable's own clock: when the cycle was passed on to the host (this
                    # thread shares the interpreter with the host's loop in this rig)
                    done = time.monotonic()
                    self.stream += [(done, sv) for sv in servos]
                elif fd == self._host_fd and data:
                    self._on_host(data, now)

    def _on_emulator(self, data: bytes, now: float) -> tuple[bytes, list[int]]:
        """Record the truth; return the bytes to forward (rebuilt once a tamper began) and
        the servo-frame counters of the cycles in them."""
        tamper = self.tamper
        rebuild = tamper is not None and math.isfinite(tamper.start_s)
        out = bytearray()
        servos: list[int] = []
        for f in self._from_emu.feed(data):
            is_a = f.channel == usbframe.CHANNEL_A
            if is_a and f.can_id == ids.WHEEL_SPEEDS:
                ws: Any
                try:
                    ws = codec.decode(f.can_id, f.data)
                except CodecError:
                    ws = None
                if ws is not None:
                    self._servo, self._servo_t = ws.servo_frames, now
                    servos.append(ws.servo_frames)
                    v = 0.5 * (ws.left_wheel_mps + ws.right_wheel_mps)
                    self.speeds.append((now, v, ws.yaw_rate_radps))
            if tamper is not None:
                payload = tamper.apply(f.can_id, f.data, now, learn=is_a)
                if rebuild and payload is not None:
                    out += usbframe.build_rmp_packet(f.can_id, payload, f.channel)
        return (bytes(out) if rebuild else data), servos

    def _on_host(self, data: bytes, now: float) -> None:
        frames = self._from_host.feed(data)
        emu = self._emu_fd
        if emu is not None:
            try:
                os.write(emu, data)
            except OSError:
                emu = None
        for f in frames:
            if f.can_id != ids.COMMAND:
                continue
            if emu is None:                         # the robot is not there to get it
                self.undelivered += 1
                continue
            cmd: Any = codec.decode(f.can_id, f.data, strict=False)
            self.received.append(Received(now, (cmd.velocity_counts, cmd.turn_counts),
                                          self._servo, max(0.0, now - self._servo_t)))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.unplug()
        self._close_emulator()




def _serve(relay: CableRelay) -> None:
    """Apply the rig's commands from stdin until it closes or says ``close``."""
    for line in sys.stdin:
        req = json.loads(line)
        op = req.get("op")
        reply: Any = None
        if op == "garbage":
            relay.garbage(os.urandom(int(req["n"])))
        elif op == "unplug":
            relay.unplug()
        elif op == "plug":
            relay.plug()
        elif op == "tamper":
            assert relay.tamper is not None
            d = req.get("duration_s")
            relay.tamper.begin(time.monotonic(), math.inf if d is None else float(d))
        elif op == "rest_since":
            reply = {"t": rest_after(list(relay.speeds), float(req["t"]))}
        elif op == "down":
            reply = {"down": relay.down.is_set()}
        elif op == "snapshot":
            t = relay.tamper
            reply = {"received": [[r.t_s, list(r.counts), r.servo_now, r.since_cycle_s]
                                  for r in list(relay.received)],
                     "speeds": list(relay.speeds), "stream": list(relay.stream),
                     "overflows": list(relay.overflows), "written": list(relay.written),
                     "undelivered": relay.undelivered,
                     "tamper_onset_s": None if t is None else t.onset_s}
        elif op == "close":
            return
        if reply is not None:
            sys.stdout.write(json.dumps(reply) + "\n")
            sys.stdout.flush()


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="tests.faultlab.cable", description=__doc__.splitlines()[0])
    ap.add_argument("emulator_link")
    ap.add_argument("host_link")
    ap.add_argument("--tamper", default=None)
    args = ap.parse_args(argv)
    tamper = FrameTamper(args.tamper, usb=True) if args.tamper else None
    relay = CableRelay(args.emulator_link, args.host_link, tamper)
    try:
        print("ready", flush=True)
        _serve(relay)
    finally:
        relay.close()
    return 0


@dataclass
class Snapshot:
    """What the cable saw (see :class:`CableRelay`)."""

    received: list[Received]
    speeds: list[tuple[float, float, float]]
    stream: list[tuple[float, int]]
    overflows: list[tuple[float, int]]
    written: list[tuple[float, int]]
    undelivered: int
    tamper_onset_s: float | None


class CableProcess:
    """The rig's handle on a cable process (same operations as :class:`CableRelay`)."""

    def __init__(self, emulator_link: str, path: str, tamper: str | None = None,
                 timeout_s: float = 30.0) -> None:
        cmd = [sys.executable, "-m", "tests.faultlab.cable", emulator_link, path]
        if tamper:
            cmd += ["--tamper", tamper]
        self.tamper_kind = tamper
        self._lock = threading.Lock()
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, cwd=str(ROOT))
        line = self._readline(timeout_s)
        if not line.startswith("ready"):
            self.close()
            raise RuntimeError("the cable process did not start")
        promote_process(self.proc.pid)

    def _readline(self, timeout_s: float) -> str:
        out = self.proc.stdout
        assert out is not None
        r, _, _ = select.select([out], [], [], timeout_s)
        if not r:
            raise RuntimeError("the cable process did not answer")
        return out.readline()

    def _send(self, **req: Any) -> None:
        inp = self.proc.stdin
        assert inp is not None
        inp.write(json.dumps(req) + "\n")
        inp.flush()

    def _ask(self, **req: Any) -> Any:
        with self._lock:
            self._send(**req)
            return json.loads(self._readline(10.0))

    def garbage(self, n: int) -> None:
        with self._lock:
            self._send(op="garbage", n=n)

    def unplug(self) -> None:
        with self._lock:
            self._send(op="unplug")

    def plug(self) -> None:
        with self._lock:
            self._send(op="plug")

    def begin_tamper(self, duration_s: float | None) -> None:
        with self._lock:
            self._send(op="tamper", duration_s=None if duration_s is None
                       or not math.isfinite(duration_s) else duration_s)

    @property
    def down(self) -> bool:
        return bool(self._ask(op="down")["down"])

    def rest_since(self, t_s: float) -> float | None:
        """When the robot (by its own reports) was first at rest at or after ``t_s``."""
        t = self._ask(op="rest_since", t=t_s)["t"]
        return None if t is None else float(t)

    def snapshot(self) -> Snapshot:
        d = self._ask(op="snapshot")
        return Snapshot([Received(t, (c[0], c[1]), sv, since) for t, c, sv, since in d["received"]],
                        [tuple(x) for x in d["speeds"]], [tuple(x) for x in d["stream"]],
                        [tuple(x) for x in d["overflows"]], [tuple(x) for x in d["written"]],
                        int(d["undelivered"]),
                        d["tamper_onset_s"])

    def close(self) -> None:
        p = self.proc
        if p.poll() is None:
            try:
                with self._lock:
                    self._send(op="close")
                p.wait(5)
            except (OSError, ValueError, subprocess.TimeoutExpired):
                p.kill()
                p.wait(5)
        for f in (p.stdin, p.stdout):
            if f is not None:
                f.close()


if __name__ == "__main__":
    sys.exit(main())
