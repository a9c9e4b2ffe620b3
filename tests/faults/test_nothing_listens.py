"""Nothing listens unless asked: no network socket is opened by default (the demo, the
emulator on a pty); the socketcand endpoint binds to loopback only and refuses any other
address; datasets and configs load without pickle or eval."""

from __future__ import annotations

import io
import os
import select
import socket
import subprocess
import sys
import time
import tokenize
from pathlib import Path

import pytest

from rmp_can.errors import ConfigurationError
from virtual_rmp.serve import SocketcandPort, check_loopback, parse_hostport

ROOT = Path(__file__).resolve().parents[2]


def _inet_inodes() -> set[str]:
    """Inodes of every AF_INET/AF_INET6 socket in this network namespace."""
    out = set()
    for name in ("tcp", "tcp6", "udp", "udp6", "raw", "raw6"):
        try:
            lines = Path(f"/proc/net/{name}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            parts = line.split()
            if len(parts) > 9:
                out.add(parts[9])
    return out


def _socket_inodes(pid: int) -> set[str]:
    found = set()
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return found
    for fd in fds:
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            found.add(target[8:-1])
    return found


def _watch(proc: subprocess.Popen, seconds: float) -> tuple[set[str], int]:
    """Sample the child's sockets every 10 ms; the network ones among them, and samples."""
    net: set[str] = set()
    samples = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end and proc.poll() is None:
        socks = _socket_inodes(proc.pid)
        if socks:
            net |= socks & _inet_inodes()
        samples += 1
        time.sleep(0.01)
    return net, samples


def test_demo_opens_no_network_socket(tmp_path):
    p = subprocess.Popen([sys.executable, "-m", "aopi_hw.cli", "demo", "--demos", "1",
                          "--test-goals", "1"], cwd=str(ROOT), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    net, samples = _watch(p, 60.0)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    assert samples > 10
    assert net == set(), f"aopi demo opened network sockets: {net}"


def test_emulator_on_a_pty_opens_no_network_socket(tmp_path):
    link = tmp_path / "rmp"
    p = subprocess.Popen([sys.executable, "-m", "virtual_rmp.cli", "--pty-link", str(link)],
                         cwd=str(ROOT), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        r, _, _ = select.select([p.stdout], [], [], 30)
        assert r and p.stdout.readline().startswith("ready")
        net, samples = _watch(p, 1.0)
        assert samples > 20 and net == set(), f"virtual-rmp --pty-link opened {net}"
        assert not (_socket_inodes(p.pid) - set()) & _inet_inodes()
    finally:
        p.terminate()
        p.wait(10)
        for f in (p.stdin, p.stdout, p.stderr):
            f.close()


class _RecordingSocket(socket.socket):
    """A real socket class that records the family of every socket created."""

    created: list[int] = []

    def __init__(self, family=-1, *a, **k):
        super().__init__(family, *a, **k)
        _RecordingSocket.created.append(self.family)


def test_in_process_session_creates_no_inet_socket(monkeypatch, tmp_path):
    from aopi_hw.cli import main
    _RecordingSocket.created = []
    monkeypatch.setattr(socket, "socket", _RecordingSocket)
    assert main(["teach", "--sim", "--synthetic", "--goal", "1,0,0",
                 "--dataset", str(tmp_path / "d.db")]) == 0
    inet = [f for f in _RecordingSocket.created if f in (socket.AF_INET, socket.AF_INET6)]
    assert inet == []


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.1.20", "10.0.0.1", "8.8.8.8",
                                  "example.com", "", "127.0.0.1.evil", "fe80::1"])
def test_socketcand_refuses_non_loopback(host):
    with pytest.raises(ConfigurationError, match="loopback"):
        check_loopback(host)
    with pytest.raises(ConfigurationError):
        SocketcandPort(host, 0)
    if host:   # ":PORT" means the default, 127.0.0.1
        with pytest.raises(ConfigurationError):
            parse_hostport(f"{host}:29536")


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost", "127.0.0.9", "::1"])
def test_socketcand_binds_to_loopback_only(host):
    try:
        p = SocketcandPort(host, 0)
    except OSError as exc:   # e.g. no IPv6 here
        pytest.skip(f"cannot bind {host}: {exc}")
    try:
        addr = p.address[0]
        assert addr in ("::1",) or addr.startswith("127."), addr
    finally:
        p.close()


def test_virtual_rmp_refuses_a_public_socketcand_address(capsys):
    from virtual_rmp.cli import main
    assert main(["--socketcand", "0.0.0.0:0"]) == 2
    assert "loopback" in capsys.readouterr().err


_FORBIDDEN_NAMES = {"pickle", "cPickle", "dill", "shelve", "marshal", "eval", "exec"}


def _code_tokens(path: Path):
    src = path.read_text(encoding="utf-8")
    toks = list(tokenize.generate_tokens(io.StringIO(src).readline))
    for i, t in enumerate(toks):
        if t.type == tokenize.NAME:
            prev = toks[i - 1].string if i else ""
            nxt = toks[i + 1].string if i + 1 < len(toks) else ""
            yield t, prev, nxt, toks[i + 2].string if i + 2 < len(toks) else ""


def test_no_pickle_or_eval_in_the_source_tree():
    """Code tokens only (docstrings that *say* "no pickle" are fine)."""
    bad = []
    files = [p for pkg in ("rmp_can", "virtual_rmp", "aopi_hw", "tools", "tests/faultlab")
             for p in (ROOT / pkg).rglob("*.py")]
    assert len(files) > 40
    for path in files:
        for tok, prev, nxt, nxt2 in _code_tokens(path):
            name = tok.string
            where = f"{path.relative_to(ROOT)}:{tok.start[0]}"
            if name in _FORBIDDEN_NAMES and prev != "." and (nxt in ("(", ".") or prev in
                                                             ("import", "from")):
                bad.append(f"{where}: {name}")
            if name == "yaml" and nxt == "." and nxt2 in ("load", "unsafe_load", "full_load"):
                bad.append(f"{where}: yaml.{nxt2}")
            if name == "allow_pickle" and nxt == "=" and nxt2 == "True":
                bad.append(f"{where}: allow_pickle=True")
            if name == "load" and prev == "." and path.read_text().splitlines()[tok.start[0] - 1] \
                    .strip().startswith(("np.load", "numpy.load")) and "allow_pickle=False" not in \
                    path.read_text().splitlines()[tok.start[0] - 1]:
                bad.append(f"{where}: np.load without allow_pickle=False")
    assert bad == [], bad


def test_configs_and_datasets_load_with_safe_parsers():
    """The loaders in use are tomllib (pad configs), json (extras, meta) and sqlite3."""
    mapping = (ROOT / "aopi_hw" / "teleop" / "mapping.py").read_text()
    assert "tomllib" in mapping
    ds = (ROOT / "aopi_hw" / "store" / "runs.py").read_text()
    assert "json.loads" in ds and "sqlite3" in ds
