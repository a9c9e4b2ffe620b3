"""Helpers for the SocketCAN suite: ``virtual-rmp -i socketcan`` as a separate process, the
project's CLIs as separate processes, and sniffers on a vcan channel.

Every test here is ``socketcan``-marked (see ``pytestmark`` in each module) and needs vcan0
(and vcan1 for the two-bus tests): up on a Linux host with ``tools/setup_vcan.sh``, or inside
the QEMU guest of ``tools/vcan_guest.py`` (``make test-vcan``). Wall-clock timeouts here are
hang guards sized for that guest (it runs 10-40x slower than a host); no test judges speed.
"""

from __future__ import annotations

import os
import select
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

BIN = Path(sys.executable).parent
READY_TIMEOUT_S = 180.0     # a cold Python start in the guest takes 10-30 s
CLI_TIMEOUT_S = 600.0


class Emulator:
    """``virtual-rmp -i socketcan -c CHANNEL [args]`` running until :meth:`stop`."""

    def __init__(self, channel: str, *args: str) -> None:
        self.channel = channel
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "virtual_rmp.cli", "-i", "socketcan", "-c", channel, *args],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.ready = self._ready_line()

    def _ready_line(self) -> str:
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline and self.proc.poll() is None:
            r, _, _ = select.select([self.proc.stdout], [], [], 0.2)
            if r:
                line = self.proc.stdout.readline()
                if line.startswith("ready"):
                    return line.strip()
                if not line:
                    break
        self.proc.kill()
        _, err = self.proc.communicate()
        raise RuntimeError(f"virtual-rmp on {self.channel} did not become ready: {err}")

    def stop(self) -> int:
        """SIGTERM (a clean stop) and the exit status; killed if it does not stop."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            f.close()
        return self.proc.returncode


@pytest.fixture
def emulators() -> Iterator:
    """``start(channel, *args) -> Emulator``; all are stopped (and must exit 0) at teardown."""
    started: list[Emulator] = []

    def start(channel: str, *args: str) -> Emulator:
        e = Emulator(channel, *args)
        started.append(e)
        return e

    yield start
    codes = [(e.channel, e.stop()) for e in started]
    assert all(rc == 0 for _, rc in codes), f"virtual-rmp exit status: {codes}"


@pytest.fixture(scope="module")
def robot(vcan0) -> Iterator[Emulator]:
    """One emulated robot on vcan0 for a whole module (a start costs 10-30 s in the guest)."""
    e = Emulator(vcan0)
    yield e
    assert e.stop() == 0


def _run_cli(name: str, *args: str, timeout_s: float = CLI_TIMEOUT_S
             ) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / name), *args], capture_output=True, text=True, check=False,
                          timeout=timeout_s, stdin=subprocess.DEVNULL,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})


@pytest.fixture
def run_cli():
    """``run_cli(name, *args)``: one of the project's console scripts (from this venv) as a
    separate process, run to completion (``subprocess.CompletedProcess``, text)."""
    return _run_cli


class Sniffer:
    """A socketcan bus that keeps only the given ids (kernel filters: the kernel drops the
    rest, so a slow test process cannot fall behind on traffic it does not look at)."""

    def __init__(self, channel: str, *can_ids: int) -> None:
        filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in can_ids]
        self.bus = can.Bus(interface="socketcan", channel=channel, can_filters=filters or None)

    def drain(self, settle_s: float = 0.5) -> list[can.Message]:
        """Everything received so far (waits ``settle_s`` for frames still in flight)."""
        out = []
        deadline = time.monotonic() + settle_s
        while True:
            msg = self.bus.recv(max(0.0, deadline - time.monotonic()))
            if msg is None:
                return out
            out.append(msg)

    def close(self) -> None:
        self.bus.shutdown()


@pytest.fixture
def sniffers() -> Iterator:
    """``open(channel, *ids) -> Sniffer``; closed at teardown."""
    opened: list[Sniffer] = []

    def open_(channel: str, *can_ids: int) -> Sniffer:
        s = Sniffer(channel, *can_ids)
        opened.append(s)
        return s

    yield open_
    for s in opened:
        s.close()
