"""Bus selection the python-can way: one helper adds the options to every CLI, one opens.

Options omitted on the command line come from python-can's own configuration, in its order:
``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE`` / ``CAN_CONFIG`` (JSON) environment
variables, then ``~/can.conf``, ``/etc/can.conf``, ``~/.can``, ``~/.canrc``
(``[default]`` section). Any interface python-can knows works, plus ``rmp_usb``
(:mod:`rmp_can.usb_bus`, registered by entry point).

The RMP has two redundant CAN buses (A and B); hosts write every command to both. Give two
channels (``-c can0 -c can1`` or ``-c can0,can1``) to open both; the driver then reads the
first and writes to all.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import Any

import can
from can.util import cast_from_string

from rmp_can.argtypes import int_range
from rmp_can.errors import ConfigurationError, TransportError

DEFAULT_BITRATE = 500000  # bit/s; the RMP's CAN rate (docs/protocol.md §1)
_NO_INTERFACE = ("no CAN interface given: pass --interface/-i (e.g. -i socketcan -c can0, or "
                 "-i rmp_usb -c /dev/segway_rmp), set CAN_INTERFACE, or add a [default] "
                 "section to ~/.canrc")


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--interface/-i``, ``--channel/-c`` (repeatable, or a comma list), ``--bitrate``
    and ``--bus-config KEY=VALUE`` to ``parser``."""
    g = parser.add_argument_group(
        "bus", "where the RMP is; omitted options come from CAN_INTERFACE/CAN_CHANNEL/"
               "CAN_CONFIG or ~/.canrc")
    g.add_argument("-i", "--interface", default=None,
                   help="python-can interface: socketcan, pcan, kvaser, slcan, rmp_usb, ...")
    g.add_argument("-c", "--channel", action="append", default=None, metavar="CHANNEL",
                   help="channel (can0, /dev/segway_rmp, PCAN_USBBUS1, ...); repeat or give a "
                        "comma list for the RMP's two redundant buses")
    g.add_argument("--bitrate", type=int_range(1000, 10_000_000), default=None,
                   help=f"CAN bitrate in bit/s (default {DEFAULT_BITRATE}; ignored by rmp_usb)")
    g.add_argument("--bus-config", action="append", default=None, metavar="KEY=VALUE",
                   help="extra keyword argument for the python-can bus (repeatable), "
                        "e.g. --bus-config baudrate=460800 --bus-config keep_channel_b=True")


def _split_channels(channel: Any) -> list[Any]:
    if channel is None:
        return []
    items = channel if isinstance(channel, (list, tuple)) else [channel]
    out: list[Any] = []
    for item in items:
        if isinstance(item, str):
            out += [c.strip() for c in item.split(",") if c.strip()]
        elif item is not None:
            out.append(item)
    return out


def _parse_bus_config(items: list[str] | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigurationError(f"--bus-config expects KEY=VALUE, got {item!r}")
        out[key.strip()] = cast_from_string(value.strip())
    return out


def bus_kwargs(args_or_kwargs: argparse.Namespace | Mapping[str, Any]) -> tuple[dict[str, Any],
                                                                              list[Any]]:
    """Split CLI arguments (or a plain mapping) into (common bus kwargs, channels).

    Exposed for tests and for callers that open buses their own way."""
    if isinstance(args_or_kwargs, argparse.Namespace):
        src: dict[str, Any] = vars(args_or_kwargs)
        given: dict[str, Any] = _parse_bus_config(src.get("bus_config"))
        for key in ("interface", "bitrate"):
            if src.get(key) is not None:
                given[key] = src[key]
        return given, _split_channels(src.get("channel"))
    given = {k: v for k, v in dict(args_or_kwargs).items() if v is not None}
    return given, _split_channels(given.pop("channel", None))


def _resolve(given: dict[str, Any], channel: Any) -> dict[str, Any]:
    cfg = dict(given)
    if channel is not None:
        cfg["channel"] = channel
    try:
        resolved = dict(can.util.load_config(config=cfg))
    except can.CanInterfaceNotImplementedError as exc:
        if cfg.get("interface") is None and '"None"' in str(exc):  # nothing configured anywhere
            raise ConfigurationError(_NO_INTERFACE) from exc
        raise ConfigurationError(
            f"{exc}; known interfaces: {', '.join(sorted(can.VALID_INTERFACES))}") from exc
    except (ValueError, TypeError) as exc:  # bad CAN_CONFIG JSON, port, state, ...
        raise ConfigurationError(f"invalid bus configuration: {exc}") from exc
    if not resolved.get("interface"):
        raise ConfigurationError(_NO_INTERFACE)
    resolved.setdefault("bitrate", DEFAULT_BITRATE)
    return resolved


def _open_one(cfg: dict[str, Any]) -> can.BusABC:
    where = f"{cfg.get('interface')} channel {cfg.get('channel')!r}"
    try:
        return can.Bus(ignore_config=True, **cfg)
    except can.CanInterfaceNotImplementedError as exc:
        raise ConfigurationError(f"cannot use {where}: {exc}") from exc
    except (can.CanError, OSError) as exc:
        raise TransportError(f"cannot open {where}: {exc}") from exc
    except (ValueError, TypeError) as exc:
        raise ConfigurationError(f"cannot open {where}: {exc}") from exc


def resolve_bus_configs(args_or_kwargs: argparse.Namespace | Mapping[str, Any]
                        ) -> list[dict[str, Any]]:
    """The python-can configuration of each bus the options name (CLI options first, then
    python-can's own configuration: ``CAN_*`` variables and config files, via
    ``can.util.load_config``), without opening anything. Raises :class:`ConfigurationError`
    when no interface is configured anywhere, or the options are invalid."""
    given, channels = bus_kwargs(args_or_kwargs)
    if channels:
        return [_resolve(given, ch) for ch in channels]
    first = _resolve(given, None)
    split = _split_channels(first.get("channel"))
    return [first] if len(split) <= 1 else [{**first, "channel": ch} for ch in split]


def open_buses(args_or_kwargs: argparse.Namespace | Mapping[str, Any]) -> list[can.BusABC]:
    """Open one bus per configured channel with ``can.Bus``.

    ``args_or_kwargs``: the namespace from a parser given :func:`add_bus_arguments`, or a
    mapping such as ``{"interface": "socketcan", "channel": ["can0", "can1"]}`` (other keys are
    passed to the bus). Without a channel, python-can's configuration decides (a
    ``CAN_CHANNEL`` of ``can0,can1`` opens both). The bitrate defaults to 500000 bit/s unless
    given or configured.

    Raises :class:`ConfigurationError` for bad options and :class:`TransportError` when a bus
    cannot be opened (cause kept); buses already opened are shut down first.
    """
    configs = resolve_bus_configs(args_or_kwargs)
    buses: list[can.BusABC] = []
    try:
        for cfg in configs:
            buses.append(_open_one(cfg))
    except BaseException:
        for bus in buses:
            bus.shutdown()
        raise
    return buses
