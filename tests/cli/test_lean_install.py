"""The robot stack installs lean: the core install brings none of the extras' packages, the
robot commands (`rmp-can status` against `virtual-rmp`) work without them, and commands of a
missing extra say which one to install. No registry, no compiler: metadata and import hooks."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from aopi_hw.cli import main

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("argv, module, extra", [
    (["advise", "--dataset", "x.db"], "rich", "advise"),
    (["experiment", "--quick"], "tqdm", "experiment"),
    (["experiment", "--quick", "--jobs", "2"], "distributed", "experiment"),
    (["experiment", "--quick", "--scheduler", "tcp://127.0.0.1:9"], "distributed", "experiment"),
])
def test_a_missing_extra_is_named(monkeypatch, tmp_path, capsys, argv, module, extra):
    monkeypatch.chdir(tmp_path)
    for name in list(sys.modules):
        if name == module or name.startswith(module + ".") or name.startswith("aopi_hw.advise.app") \
                or name.startswith("aopi_hw.experiment.report"):
            monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, module, None)      # import now raises ImportError
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert f"pip install 'aopi-hw[{extra}]'" in err[0] and module in err[0]
    assert list(tmp_path.iterdir()) == []                # nothing written


#: What the extras bring; none of it may be needed by the robot stack.
EXTRA_MODULES = ("textual", "rich", "matplotlib", "distributed", "dask", "tqdm", "pytest",
                 "cantools", "hypothesis", "rosbags", "mcap", "mcap_ros2", "evdev")
CORE = {"python-can", "numpy", "scipy", "pyserial"}


def _closure(names: set[str]) -> set[str]:
    """Every distribution ``pip install`` of ``names`` (no extras) brings in, from the
    installed packages' own metadata (their requirements, markers evaluated here)."""
    from importlib.metadata import PackageNotFoundError, requires

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    seen: set[str] = set()
    todo = [canonicalize_name(n) for n in names]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        try:
            reqs = requires(name) or []
        except PackageNotFoundError:
            continue
        for text in reqs:
            req = Requirement(text)
            if req.marker is None or req.marker.evaluate({"extra": ""}):
                todo.append(canonicalize_name(req.name))
    return seen


def test_the_core_install_brings_no_extra():
    """What `pip install .` installs: the four core dependencies and what they need, none of
    the extras' packages (computed from metadata: no registry, no network)."""
    import tomllib

    from packaging.requirements import Requirement

    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert {Requirement(r).name for r in meta["dependencies"]} == CORE
    installed = _closure(CORE)
    for heavy in EXTRA_MODULES:
        assert heavy.replace("_", "-") not in installed, f"{heavy} comes with the core install"


def test_the_robot_stack_runs_without_the_extras(tmp_path):
    """`virtual-rmp` on a pty and `rmp-can status -i rmp_usb` against it, in processes that
    cannot import any extra's module (an import hook refuses them), and `aopi advise` there
    names the extra to install."""
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(
        "import sys\n"
        f"BLOCKED = {EXTRA_MODULES!r}\n"
        "class _NoExtras:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.partition('.')[0] in BLOCKED:\n"
        "            raise ModuleNotFoundError(f\"No module named {name!r}\", name=name)\n"
        "sys.meta_path.insert(0, _NoExtras())\n")
    env = {**os.environ, "HOME": str(tmp_path), "PYTHONPATH": str(hook)}
    link = tmp_path / "rmp"
    emu = subprocess.Popen([sys.executable, "-c", "from virtual_rmp.cli import main; main()",
                            "--pty-link", str(link)], stdin=subprocess.PIPE,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=tmp_path,
                           env=env)
    try:
        while not link.exists():     # no deadline: the emulator either makes it or fails
            assert emu.poll() is None, emu.communicate()[1].decode()
            time.sleep(0.05)
        st = subprocess.run([sys.executable, "-m", "rmp_can.cli", "status", "-i", "rmp_usb",
                             "-c", str(link), "--json"], capture_output=True, text=True,
                            cwd=tmp_path, env=env)
        assert st.returncode == 0, st.stderr
        assert '"mode": "balance"' in st.stdout
        adv = subprocess.run([sys.executable, "-m", "aopi_hw.cli", "advise", "--dataset",
                              "x.db"], capture_output=True, text=True, cwd=tmp_path, env=env)
        assert adv.returncode == 2 and "pip install 'aopi-hw[advise]'" in adv.stderr
        assert not (tmp_path / "x.db").exists()
    finally:
        emu.terminate()
        emu.wait()
