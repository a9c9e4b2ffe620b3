"""Bus selection the python-can way: options, CAN_* environment, ~/.canrc, errors."""

from __future__ import annotations

import argparse

import can
import pytest

from rmp_can.bus import DEFAULT_BITRATE, _resolve, add_bus_arguments, bus_kwargs, open_buses
from rmp_can.errors import ConfigurationError, TransportError
from rmp_can.usb_bus import RMPUSBBus


def parse(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_bus_arguments(p)
    return p.parse_args(list(argv))


def close_all(buses):
    for b in buses:
        b.shutdown()


def test_options_parse_into_kwargs_and_channels():
    ns = parse("-i", "socketcan", "-c", "can0,can1", "--channel", "can2", "--bitrate", "250000",
               "--bus-config", "receive_own_messages=True", "--bus-config", "baudrate=460800")
    given, channels = bus_kwargs(ns)
    assert channels == ["can0", "can1", "can2"]
    assert given == {"interface": "socketcan", "bitrate": 250000,
                     "receive_own_messages": True, "baudrate": 460800}
    assert bus_kwargs(parse()) == ({}, [])
    with pytest.raises(ConfigurationError):
        bus_kwargs(parse("--bus-config", "novalue"))


def test_bitrate_defaults_to_500k_unless_configured(monkeypatch):
    assert _resolve({"interface": "virtual"}, "x")["bitrate"] == DEFAULT_BITRATE
    monkeypatch.setenv("CAN_BITRATE", "125000")
    assert _resolve({"interface": "virtual"}, "x")["bitrate"] == 125000
    assert _resolve({"interface": "virtual", "bitrate": 1000000}, "x")["bitrate"] == 1000000


def test_open_from_options_and_from_a_mapping():
    buses = open_buses(parse("-i", "rmp_usb", "-c", "loop://", "--bus-config",
                             "keep_channel_b=True"))
    try:
        assert len(buses) == 1 and isinstance(buses[0], RMPUSBBus) and buses[0].keep_channel_b
    finally:
        close_all(buses)
    buses = open_buses({"interface": "rmp_usb", "channel": ["loop://", "loop://"]})
    try:
        assert len(buses) == 2 and all(isinstance(b, RMPUSBBus) for b in buses)
    finally:
        close_all(buses)


def test_environment_supplies_omitted_options(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "rmp_usb")
    monkeypatch.setenv("CAN_CHANNEL", "loop://,loop://")
    monkeypatch.setenv("CAN_CONFIG", '{"keep_channel_b": true}')
    buses = open_buses(parse())
    try:
        assert len(buses) == 2 and all(b.keep_channel_b for b in buses)
    finally:
        close_all(buses)


def test_canrc_supplies_omitted_options(tmp_path):
    (tmp_path / ".canrc").write_text("[default]\ninterface = rmp_usb\nchannel = loop://\n")
    buses = open_buses(parse())
    try:
        assert isinstance(buses[0], RMPUSBBus) and buses[0].channel == "loop://"
    finally:
        close_all(buses)


def test_errors_are_the_packages_errors_with_the_cause(tmp_path):
    with pytest.raises(ConfigurationError, match="no CAN interface given"):
        open_buses(parse())
    with pytest.raises(ConfigurationError) as info:
        open_buses(parse("-i", "warp-drive", "-c", "x"))
    assert isinstance(info.value.__cause__, can.CanInterfaceNotImplementedError)
    with pytest.raises(TransportError) as info:
        open_buses(parse("-i", "rmp_usb", "-c", str(tmp_path / "ttyNONE")))
    assert isinstance(info.value.__cause__, can.CanInitializationError)
    with pytest.raises(TransportError):  # the first bus opened is shut down again
        open_buses(parse("-i", "rmp_usb", "-c", "loop://", "-c", str(tmp_path / "ttyNONE")))


@pytest.mark.socketcan
def test_socketcan_two_channels_open(vcan0):
    buses = open_buses({"interface": "socketcan", "channel": "vcan0,vcan0"})
    try:
        assert len(buses) == 2
    finally:
        close_all(buses)
