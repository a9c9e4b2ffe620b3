"""The robot stack installs lean: `pip install .` without extras gives a working `rmp-can
status` against `virtual-rmp`, and commands of a missing extra say which one to install."""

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


@pytest.mark.slow
def test_pip_install_without_extras_runs_the_robot_stack(tmp_path):
    venv = tmp_path / "lean"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                    "-c", str(ROOT / "constraints.txt"), str(ROOT)], check=True, timeout=900)
    listed = subprocess.run([str(py), "-m", "pip", "list", "--format=freeze"],
                            capture_output=True, text=True, check=True).stdout.lower()
    for heavy in ("textual", "rich", "matplotlib", "distributed", "dask", "tqdm", "pytest",
                  "cantools"):
        assert f"{heavy}==" not in listed, f"{heavy} installed without its extra"
    link = tmp_path / "rmp"
    emu = subprocess.Popen([str(venv / "bin" / "virtual-rmp"), "--pty-link", str(link)],
                           stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 60
        while not link.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        st = subprocess.run([str(venv / "bin" / "rmp-can"), "status", "-i", "rmp_usb", "-c",
                             str(link), "--json"], capture_output=True, text=True, timeout=60,
                            cwd=tmp_path, env={**os.environ, "HOME": str(tmp_path)})
        assert st.returncode == 0, st.stderr
        assert '"mode": "balance"' in st.stdout
        adv = subprocess.run([str(venv / "bin" / "aopi"), "advise", "--dataset", "x.db"],
                             capture_output=True, text=True, timeout=60, cwd=tmp_path)
        assert adv.returncode == 2 and "pip install 'aopi-hw[advise]'" in adv.stderr
        assert not (tmp_path / "x.db").exists()
    finally:
        emu.terminate()
        emu.wait(10)
