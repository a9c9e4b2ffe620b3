"""A scripted host on the far side of an rmp_can.link pair, for the emulator's tests."""

from __future__ import annotations

import can
import pytest

from rmp_can import codec, ids
from rmp_can.link import make_link_pair
from rmp_can.messages import Command
from virtual_rmp.node import VirtualRMP


class Host:
    """Drives a VirtualRMP in lockstep over a link and decodes what it sends."""

    def __init__(self, **kwargs) -> None:
        self.a, self.b = make_link_pair("test")
        self.node = VirtualRMP(self.b, **kwargs)
        self.profile = self.node.profile
        self.latest: dict[int, object] = {}
        self.frames: list[can.Message] = []
        self.bad = 0

    def send(self, cmd: Command) -> None:
        self.a.send(can.Message(arbitration_id=ids.COMMAND, data=codec.encode(cmd, self.profile),
                                is_extended_id=False))

    def send_raw(self, can_id: int, data: bytes) -> None:
        self.a.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def velocity(self, linear_mps: float, yaw_rate_radps: float = 0.0) -> None:
        self.send(codec.make_velocity_command(linear_mps, yaw_rate_radps, self.profile))

    def drain(self) -> list[can.Message]:
        out = []
        while (m := self.a.recv(0)) is not None:
            out.append(m)
            if m.is_error_frame:
                continue
            try:
                self.latest[m.arbitration_id] = codec.decode_message(m, self.profile)
            except codec.CodecError:
                self.bad += 1
        self.frames.extend(out)
        return out

    def run(self, duration_s: float, linear_mps: float | None = None,
            yaw_rate_radps: float = 0.0, period_s: float = 0.05, each=None) -> None:
        """Advance ``duration_s`` in 10 ms steps, commanding every ``period_s`` unless
        ``linear_mps`` is None; ``each(host)`` after every step."""
        end = self.node.now_s + duration_s
        next_cmd = self.node.now_s
        while self.node.now_s < end - 1e-9:
            if linear_mps is not None and self.node.now_s >= next_cmd - 1e-9:
                self.velocity(linear_mps, yaw_rate_radps)
                next_cmd += period_s
            self.node.step(self.node.now_s + 0.01)
            self.drain()
            if each is not None:
                each(self)

    def close(self) -> None:
        self.node.close()
        self.a.shutdown()
        self.b.shutdown()


@pytest.fixture
def host_factory():
    made: list[Host] = []

    def make(**kwargs) -> Host:
        h = Host(**kwargs)
        made.append(h)
        return h

    yield make
    for h in made:
        h.close()


@pytest.fixture
def host(host_factory) -> Host:
    return host_factory()


@pytest.fixture
def pty_host():
    """``make(faults) -> (node, read_frames)``: the emulator serving RMP USB on a pty;
    ``read_frames(until_s)`` steps it to ``until_s`` and returns the channel-A frames a host
    deframes (``(can_id, payload)``; packets failing the checksum are not among them)."""
    import os
    import select
    import time

    from rmp_can import usbframe
    from virtual_rmp.serve import PtyPort

    opened = []

    def make(faults):
        port = PtyPort()
        node = VirtualRMP(port, faults=faults)
        fd = os.open(port.slave_name, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        opened.append((node, port, fd))
        deframer = usbframe.USBDeframer("rmp_to_host")

        def read_frames(until_s):
            out = []
            while node.now_s < until_s - 1e-9:
                node.step(node.now_s + 0.01)
                deadline = time.monotonic() + 0.5
                got = b""
                while time.monotonic() < deadline:
                    if not select.select([fd], [], [], 0.02)[0]:
                        if got:
                            break
                        continue
                    got += os.read(fd, 65536)
                out += [(f.can_id, f.data) for f in deframer.feed(got)
                        if f.channel == usbframe.CHANNEL_A]
            return out

        return node, read_frames

    yield make
    for node, port, fd in opened:
        os.close(fd)
        node.close()
        port.close()
