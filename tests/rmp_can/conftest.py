"""Fixtures for the driver, USB-plugin and CLI tests: status-cycle builders and ptys."""

from __future__ import annotations

import os
import threading
import tty
from collections.abc import Callable, Iterator

import can
import pytest

from rmp_can import codec
from rmp_can.messages import (
    Attitude,
    BodyDisplacement,
    CommandEcho,
    CUStatus,
    Header,
    MotorTorque,
    Power,
    UIHeartbeat,
    WheelDisplacement,
    WheelSpeeds,
)
from rmp_can.units import RMP200
from rmp_can.usbframe import CHANNEL_A, CHANNEL_B, build_rmp_packet


def build_cycle(servo: int, *, fore_aft_counts: int = 0, yaw_counts: int = 0,
                left_counts: int = 0, right_counts: int = 0, left_mps: float = 0.0,
                right_mps: float = 0.0, yaw_rate_radps: float = 0.0, pitch_rad: float = 0.0,
                mode: str = "tractor", gain: str = "light", status_word_1: int = 0x0080,
                status_word_2: int = 0, echo: tuple[int, int] = (0, 0),
                with_ui: bool = True, profile=RMP200) -> list[tuple[int, bytes]]:
    """One status cycle (0x400..0x407, 0x688, 0x680) in the captured order, as (id, payload)."""
    kd, ky = profile.displacement_counts_per_m, profile.yaw_counts_per_rad
    msgs = [Header(2032, (0x0504, 0x0D35, servo * 2 & 0xFFFF)),
            Attitude(pitch_rad, 0.0, 0.0, 0.0)]
    if with_ui:
        msgs.append(UIHeartbeat((0, 0, 0x018A, 0)))
    msgs += [CUStatus(0x0005, status_word_1, status_word_2, 0x3E57),
             WheelSpeeds(left_mps, right_mps, yaw_rate_radps, servo & 0xFFFF),
             WheelDisplacement(left_counts / kd, right_counts / kd),
             BodyDisplacement(fore_aft_counts / kd, yaw_counts / ky),
             MotorTorque(0.0, 0.0), Power(mode, gain, 9.325, 78.0), CommandEcho(*echo)]
    return [codec.encode_frame(m, profile) for m in msgs]


def to_messages(frames: list[tuple[int, bytes]]) -> list[can.Message]:
    return [can.Message(arbitration_id=i, data=d, is_extended_id=False) for i, d in frames]


def usb_bytes(frames: list[tuple[int, bytes]], *, with_b: bool = True) -> bytes:
    """RMP->host USB stream of the frames, each followed by its channel-B copy."""
    out = bytearray()
    for i, d in frames:
        out += build_rmp_packet(i, d, CHANNEL_A)
        if with_b:
            out += build_rmp_packet(i, d, CHANNEL_B)
    return bytes(out)


@pytest.fixture
def cycle() -> Callable[..., list[tuple[int, bytes]]]:
    return build_cycle


@pytest.fixture
def pty_pair() -> Iterator[tuple[int, str]]:
    """A raw pseudo-terminal: (master fd, slave path). The slave fd stays open (so the master
    never sees EIO) and is closed with the master at the end."""
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    try:
        yield master, path
    finally:
        for fd in (master, slave):
            try:
                os.close(fd)
            except OSError:
                pass


class CyclePlayer:
    """A thread writing status cycles (USB framing, A and B copies) into a pty master every
    ``period_s`` until stopped: the far side of the USB link for CLI and logger tests."""

    def __init__(self, master_fd: int, period_s: float = 0.01, **cycle_kwargs) -> None:
        self.master_fd = master_fd
        self.period_s = period_s
        self.kwargs = cycle_kwargs
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        servo = 100
        while not self._stop.is_set():
            try:
                os.write(self.master_fd, usb_bytes(build_cycle(servo, **self.kwargs)))
            except OSError:
                return
            servo += 1
            self.sent += 1
            self._stop.wait(self.period_s)

    def __enter__(self) -> CyclePlayer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)


@pytest.fixture
def cycle_player() -> type[CyclePlayer]:
    return CyclePlayer


@pytest.fixture
def usb_stream() -> Callable[..., bytes]:
    return usb_bytes


@pytest.fixture
def as_messages() -> Callable[[list[tuple[int, bytes]]], list[can.Message]]:
    return to_messages


@pytest.fixture(autouse=True)
def _no_user_can_config(monkeypatch, tmp_path):
    """Keep the user's ~/.canrc and CAN_* variables out of the tests."""
    monkeypatch.setenv("HOME", str(tmp_path))
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
