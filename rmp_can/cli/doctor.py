"""``rmp-can doctor``: check this machine for what driving an RMP needs, and say what to fix.

Checks: python-can, SocketCAN (AF_CAN), CAN interfaces (up, bitrate 500000, restart-ms,
txqueuelen; via ``ip -details -json link``), RMP USB devices (FTDI 0403:e729) and their
permissions and latency timer, the udev rule and the real-time limits (rtprio, memlock).
Each check prints OK, WARN or FAIL with the fix; the exit status is 1 if any check FAILs.

With bus options (``-i rmp_usb -c /tmp/rmp``, ``-i socketcan -c can0``, or python-can's
configuration through ``--connection``), it also opens that connection and waits for one
complete status cycle: any transport python-can or the ``rmp_usb`` plugin opens, a
pseudo-terminal to ``virtual-rmp`` included. A working given connection is enough for the
final "RMP connection" check.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import resource
import shutil
import socket
import subprocess
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rmp_can.argtypes import positive_seconds
from rmp_can.bus import DEFAULT_BITRATE, add_bus_arguments
from rmp_can.usb_bus import RMP_USB_PID, RMP_USB_VID

OK, WARN, FAIL = "OK", "WARN", "FAIL"
UDEV_RULE = "99-segway-rmp.rules"
UDEV_DIRS = ("/etc/udev/rules.d", "/lib/udev/rules.d", "/usr/lib/udev/rules.d")
SYMLINK = "/dev/segway_rmp"
MIN_MEMLOCK_BYTES = 64 * 1024 * 1024
MIN_TXQUEUELEN = 100


@dataclass(frozen=True)
class Check:
    level: str
    name: str
    detail: str
    fix: str = ""


@dataclass(frozen=True)
class SerialPort:
    device: str
    vid: int | None
    pid: int | None
    description: str = ""


class SystemProbe:
    """The seam to the machine: everything doctor reads goes through here (tests pass a fake)."""

    def python_can_version(self) -> str:
        import can
        return can.__version__

    def af_can(self) -> str | None:
        """None if a CAN_RAW socket can be opened, else the reason."""
        if not hasattr(socket, "AF_CAN"):
            return "this Python/OS has no socket.AF_CAN"
        try:
            socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        except OSError as exc:
            return str(exc)
        return None

    def ip_links(self) -> list[dict[str, Any]] | None:
        """``ip -details -json link`` as parsed JSON, or None without iproute2."""
        ip = shutil.which("ip")
        if ip is None:
            return None
        try:
            out = subprocess.run([ip, "-details", "-json", "link"], capture_output=True,
                                 text=True, timeout=5, check=True).stdout
            links: list[dict[str, Any]] = json.loads(out or "[]")
            return links
        except (OSError, subprocess.SubprocessError, ValueError):
            return None

    def serial_ports(self) -> list[SerialPort]:
        try:
            from serial.tools import list_ports
            return [SerialPort(p.device, p.vid, p.pid, p.description or "")
                    for p in list_ports.comports()]
        except Exception:  # noqa: BLE001 - a broken sysfs must not break doctor
            return []

    def access_rw(self, path: str) -> bool:
        return os.access(path, os.R_OK | os.W_OK)

    def exists(self, path: str) -> bool:
        return os.path.exists(path)

    def read_text(self, path: str) -> str | None:
        try:
            with open(path, encoding="utf-8", errors="replace") as fh:
                return fh.read()
        except OSError:
            return None

    def glob(self, pattern: str) -> list[str]:
        return sorted(glob.glob(pattern))

    def rlimit(self, which: int) -> tuple[int, int]:
        return resource.getrlimit(which)

    def is_root(self) -> bool:
        return os.geteuid() == 0


def check_python_can(p: SystemProbe) -> list[Check]:
    v = p.python_can_version()
    major_minor = tuple(int(x) for x in v.split(".")[:2] if x.isdigit())
    if major_minor < (4, 2):
        return [Check(WARN, "python-can", f"version {v}", "pip install 'python-can>=4.2'")]
    return [Check(OK, "python-can", f"version {v}")]


def check_af_can(p: SystemProbe) -> list[Check]:
    reason = p.af_can()
    if reason is None:
        return [Check(OK, "SocketCAN", "AF_CAN sockets work")]
    return [Check(WARN, "SocketCAN", f"not available ({reason}); fine when using USB",
                  "for a CAN adapter: sudo modprobe can can_raw (and the adapter's module, "
                  "e.g. peak_usb, kvaser_usb, gs_usb)")]


def _can_links(links: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [link for link in links if link.get("link_type") == "can"
            or link.get("linkinfo", {}).get("info_kind") in ("can", "vcan")]


def check_can_interfaces(p: SystemProbe) -> tuple[list[Check], int]:
    links = p.ip_links()
    if links is None:
        return [Check(WARN, "CAN interfaces", "cannot list them (no `ip` from iproute2)",
                      "sudo apt install iproute2")], 0
    cans = _can_links(links)
    if not cans:
        return [Check(OK, "CAN interfaces", "none (fine when using USB)")], 0
    out: list[Check] = []
    usable = 0
    for link in cans:
        name = link.get("ifname", "?")
        info = link.get("linkinfo", {})
        kind = info.get("info_kind", "can")
        data = info.get("info_data", {}) or {}
        up = "UP" in link.get("flags", []) or link.get("operstate") in ("UP", "UNKNOWN")
        setup = (f"sudo ip link set {name} down; sudo ip link set {name} up type can bitrate "
                 f"{DEFAULT_BITRATE} restart-ms 100; sudo ip link set {name} txqueuelen 1000")
        if not up:
            out.append(Check(WARN, f"CAN {name}", "interface is down", setup))
            continue
        usable += 1
        if kind == "vcan":
            out.append(Check(OK, f"CAN {name}", "virtual CAN, up"))
            continue
        problems = []
        bitrate = (data.get("bittiming") or {}).get("bitrate")
        if bitrate != DEFAULT_BITRATE:
            problems.append(f"bitrate {bitrate}, the RMP runs at {DEFAULT_BITRATE}")
        if not data.get("restart_ms"):
            problems.append("restart-ms is 0 (a bus-off will not recover by itself)")
        txq = link.get("txqlen", 0) or 0
        if txq < MIN_TXQUEUELEN:
            problems.append(f"txqueuelen {txq} (commands may be dropped)")
        state = data.get("state")
        if state and state not in ("ERROR-ACTIVE",):
            problems.append(f"controller state {state}")
        if problems:
            out.append(Check(WARN, f"CAN {name}", "; ".join(problems), setup))
        else:
            out.append(Check(OK, f"CAN {name}", f"up, {bitrate} bit/s, restart-ms "
                                                f"{data.get('restart_ms')}, txqueuelen {txq}"))
    return out, usable


def check_usb(p: SystemProbe) -> tuple[list[Check], int]:
    ports = [s for s in p.serial_ports() if s.vid == RMP_USB_VID and s.pid == RMP_USB_PID]
    if not ports:
        return [Check(OK, "RMP USB", "no RMP USB device connected (fine when using CAN)",
                      )], 0
    out: list[Check] = []
    usable = 0
    for port in ports:
        if not p.access_rw(port.device):
            out.append(Check(FAIL, f"RMP USB {port.device}", "no read/write permission",
                             "sudo usermod -aG dialout $USER (then log out and in), or install "
                             f"deploy/{UDEV_RULE}"))
            continue
        usable += 1
        base = os.path.basename(port.device)
        latency = p.read_text(f"/sys/bus/usb-serial/devices/{base}/latency_timer")
        if latency is not None and latency.strip().isdigit() and int(latency) > 2:
            out.append(Check(WARN, f"RMP USB {port.device}",
                             f"FTDI latency timer {latency.strip()} ms (status arrives in bursts)",
                             f"echo 1 | sudo tee /sys/bus/usb-serial/devices/{base}/latency_timer"
                             f" (the udev rule does this)"))
        else:
            out.append(Check(OK, f"RMP USB {port.device}", "present, read/write allowed"))
    if not p.exists(SYMLINK):
        out.append(Check(WARN, "RMP USB symlink", f"{SYMLINK} missing",
                         f"install deploy/{UDEV_RULE} (see docs/robot_bringup.md)"))
    return out, usable


def check_udev(p: SystemProbe) -> list[Check]:
    for d in UDEV_DIRS:
        for path in p.glob(f"{d}/*.rules"):
            text = p.read_text(path) or ""
            if "e729" in text.lower() and "0403" in text:
                return [Check(OK, "udev rule", f"{path}")]
    return [Check(WARN, "udev rule", "no rule for the RMP (0403:e729) installed",
                  f"sudo cp deploy/{UDEV_RULE} /etc/udev/rules.d/ && sudo udevadm control "
                  "--reload && sudo udevadm trigger")]


def _limit_text(v: int) -> str:
    return "unlimited" if v == resource.RLIM_INFINITY else str(v)


def check_rt_limits(p: SystemProbe) -> list[Check]:
    fix = ("sudo cp deploy/limits.d-aopi.conf /etc/security/limits.d/aopi.conf, "
           "sudo groupadd -f realtime && sudo usermod -aG realtime $USER, then log in again")
    if p.is_root():
        return [Check(OK, "real-time limits", "running as root")]
    out = []
    soft, _ = p.rlimit(resource.RLIMIT_RTPRIO)
    if soft == resource.RLIM_INFINITY or soft > 0:
        out.append(Check(OK, "rtprio limit", _limit_text(soft)))
    else:
        out.append(Check(WARN, "rtprio limit", "0: the control loop cannot use SCHED_FIFO", fix))
    soft, _ = p.rlimit(resource.RLIMIT_MEMLOCK)
    if soft == resource.RLIM_INFINITY or soft >= MIN_MEMLOCK_BYTES:
        out.append(Check(OK, "memlock limit", _limit_text(soft)))
    else:
        out.append(Check(WARN, "memlock limit",
                         f"{soft} bytes: mlockall() for a jitter-free loop will fail", fix))
    return out


def _describe(args: argparse.Namespace) -> str:
    chans = ",".join(str(c) for c in (args.channel or [])) or "(configured channel)"
    return f"{args.interface or '(configured interface)'} {chans}"


def check_connection(args: argparse.Namespace, timeout_s: float, model: str = "rmp200"
                     ) -> list[Check]:
    """Open the bus the options name and wait ``timeout_s`` for one complete status cycle."""
    from rmp_can.driver import RMPDriver
    from rmp_can.errors import RMPError

    where = _describe(args)
    name = f"connection {where}"
    try:
        with RMPDriver.open(args, profile=model) as driver:
            state = driver.wait_for_cycle(timeout_s)
    except RMPError as exc:
        return [Check(FAIL, name, str(exc),
                      "check the device path or interface, that the RMP is powered (USB: "
                      "connected before power-on), and the bitrate (500000)")]
    detail = (f"status cycle received: mode {state.mode}, motors "
              f"{'enabled' if state.motors_enabled else 'off'}, powerbase "
              f"{state.base_battery_v:.1f} V, build {state.build_id}")
    checks = [Check(OK, name, detail)]
    if state.faults:
        checks.append(Check(WARN, f"{name} faults", ", ".join(state.faults),
                            "see rmp-can status for the status words"))
    return checks


def run_checks(probe: SystemProbe, connection: list[Check] | None = None) -> list[Check]:
    """All checks, in order; a final FAIL when neither CAN nor USB can reach an RMP (a
    ``connection`` check that received a status cycle counts as reaching one)."""
    checks: list[Check] = []
    checks += check_python_can(probe)
    checks += check_af_can(probe)
    can_checks, can_usable = check_can_interfaces(probe)
    usb_checks, usb_usable = check_usb(probe)
    checks += can_checks + usb_checks
    checks += check_udev(probe)
    checks += check_rt_limits(probe)
    reached = False
    if connection is not None:
        checks += connection
        reached = any(c.level == OK and c.name.startswith("connection ") for c in connection)
    if not can_usable and not usb_usable and not reached:
        checks.append(Check(FAIL, "RMP connection",
                            "no usable CAN interface and no accessible RMP USB device",
                            "connect the RMP by USB (before powering it on) or bring a CAN "
                            "interface up; see docs/robot_bringup.md"))
    return checks


def format_check(c: Check) -> str:
    line = f"{c.level:<4}  {c.name}: {c.detail}"
    return line + (f"\n      fix: {c.fix}" if c.fix and c.level != OK else "")


def add_parser(sub: Any) -> None:
    p = sub.add_parser("doctor", help="check this machine's setup for the RMP",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
    p.add_argument("--connection", action="store_true",
                   help="check the connection python-can's configuration names (CAN_INTERFACE, "
                        "~/.canrc) even without -i/-c")
    p.add_argument("--timeout", type=positive_seconds, default=2.0, metavar="S",
                   help="with a connection: seconds to wait for a status cycle (default 2)")
    p.add_argument("--model", default="rmp200", help="RMP model profile (default rmp200)")
    p.set_defaults(func=run, probe_factory=SystemProbe)


def run(args: argparse.Namespace) -> int:
    factory: Callable[[], SystemProbe] = getattr(args, "probe_factory", SystemProbe)
    connection = None
    if getattr(args, "interface", None) or getattr(args, "channel", None) or \
            getattr(args, "connection", False):
        connection = check_connection(args, args.timeout, args.model)
    checks = run_checks(factory(), connection)
    for c in checks:
        print(format_check(c))
    fails = sum(c.level == FAIL for c in checks)
    warns = sum(c.level == WARN for c in checks)
    print(f"\n{len(checks)} checks: {fails} FAIL, {warns} WARN")
    return 1 if fails else 0
