"""tools/vcan_guest.py on the host side, without booting anything: a stand-in QEMU (a script
on PATH that plays the guest's part on the results share) checks what the tool makes of a
passing job, a failing job, a guest that never wrote its status, a hung guest and a
missing QEMU; the guest's /init and QEMU's command line are checked for the properties that
keep the host safe (read-only root, overlay, the guest's own /proc, /sys and /dev)."""

from __future__ import annotations

import os
import sys
import textwrap
from pathlib import Path

import pytest

from tools import vcan_guest as vg

ROOT = Path(__file__).resolve().parents[2]

FAKE_QEMU = """#!{python}
# plays the guest: finds the results share on the command line and acts out $FAKE_GUEST
import os, sys, time
args = sys.argv[1:]
share = next(a for a in args if "mount_tag=results" in a)
results = dict(kv.split("=", 1) for kv in share.split(",")[1:])["path"]
open(os.path.join(os.path.dirname(results), "qemu.pid"), "w").write(str(os.getpid()))
open(os.path.join(os.path.dirname(results), "argv"), "w").write("\\n".join(args))
mode = os.environ["FAKE_GUEST"]
print("SeaBIOS\\nvcan-guest: guest ready after 4.2 s")
if mode == "hang":
    time.sleep(60)
if mode in ("pass", "fail"):
    with open(os.path.join(results, "job.log"), "w") as f:
        f.write("tests/x.py::test_a PASSED\\n")
        f.write("===== 2 passed in 3.1s =====\\n" if mode == "pass" else
                "===== 1 failed, 1 passed in 3.1s =====\\n")
    with open(os.path.join(results, "status"), "w") as f:
        f.write("0\\n" if mode == "pass" else "1\\n")
print("[   9.1] reboot: Power down")
"""


@pytest.fixture
def world(tmp_path, monkeypatch):
    """A project with a .venv, a filled cache (dummy kernel, a busybox stand-in) and the
    stand-in QEMU first on PATH."""
    project = tmp_path / "proj"
    (project / ".venv" / "bin").mkdir(parents=True)
    (project / ".venv" / "bin" / "python").write_text("")
    cache = tmp_path / "cache"
    kdir = cache / "kernel" / "6.1.0-99-amd64"
    kdir.mkdir(parents=True)
    (kdir / "vmlinuz").write_bytes(b"kernel")
    for m in vg.MODULES:
        (kdir / f"{m}.ko").write_bytes(m.encode())
    (kdir / "complete").write_text("linux-image-6.1.0-99-amd64\n")
    bb = cache / "busybox" / "busybox"
    bb.parent.mkdir(parents=True)
    bb.write_text("#!/bin/sh\ncat\n")            # `busybox cpio -o -H newc`: the list
    bb.chmod(0o755)
    bindir = tmp_path / "bin"
    bindir.mkdir()
    q = bindir / vg.QEMU
    q.write_text(FAKE_QEMU.format(python=sys.executable))
    q.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bindir}{os.pathsep}{os.environ['PATH']}")
    return project, cache


def run(world, mode, monkeypatch, *extra):
    project, cache = world
    monkeypatch.setenv("FAKE_GUEST", mode)
    return vg.main(["--project", str(project), "--cache", str(cache), "--no-install", *extra])


def test_a_passing_job_prints_pytest_summary_and_exits_0(world, monkeypatch, capsys):
    assert run(world, "pass", monkeypatch) == 0
    out, _ = capsys.readouterr()
    assert out.splitlines()[-1] == "2 passed in 3.1s"
    assert "tests/x.py::test_a PASSED" in out               # the job's output, streamed
    project, cache = world
    job = (cache / "last" / "share" / "job.sh").read_text()
    assert f"cd {project}" in job and "-m socketcan" in job
    assert "export AOPI_REQUIRE_VCAN=1" in job and "export TMPDIR=/run/tmp" in job
    assert str(project / ".venv" / "bin" / "python") in job
    initramfs = list(cache.glob("initramfs-6.1.0-99-amd64-*.cpio"))
    assert len(initramfs) == 1 and b"lib/modules/vcan.ko" in initramfs[0].read_bytes()


def test_a_failing_job_gives_its_exit_status(world, monkeypatch, capsys):
    assert run(world, "fail", monkeypatch) == 1
    assert capsys.readouterr().out.splitlines()[-1] == "1 failed, 1 passed in 3.1s"


def test_no_status_file_is_a_failed_boot(world, monkeypatch, capsys):
    assert run(world, "noboot", monkeypatch) == 3
    err = capsys.readouterr().err
    assert "wrote no status file: a failed boot" in err
    assert "reboot: Power down" in err                        # the console's tail


def test_a_hung_guest_is_killed_at_the_timeout(world, monkeypatch, capsys):
    assert run(world, "hang", monkeypatch, "--timeout", "2") == 3
    assert "did not finish within 2 s (killed)" in capsys.readouterr().err
    pid = int((world[1] / "last" / "qemu.pid").read_text())
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_missing_qemu_is_an_error_not_a_skip(world, monkeypatch, capsys, tmp_path):
    monkeypatch.setenv("PATH", str(tmp_path / "nothing-here"))
    assert run(world, "pass", monkeypatch) == 3
    assert f"run `apt-get install {vg.QEMU_PACKAGE}`" in capsys.readouterr().err


def test_extra_arguments_reach_pytest_and_a_job_replaces_it(world, monkeypatch):
    run(world, "pass", monkeypatch, "--", "-k", "two buses")
    job = (world[1] / "last" / "share" / "job.sh").read_text()
    assert job.rstrip().endswith("-k 'two buses'")
    run(world, "pass", monkeypatch, "--job", "ip link show vcan0")
    job = (world[1] / "last" / "share" / "job.sh").read_text()
    assert job.rstrip().endswith("ip link show vcan0") and "-m socketcan" not in job


def test_bad_options_exit_2(world, capsys):
    project, cache = world
    assert vg.main(["--project", str(project), "--timeout", "0"]) == 2
    assert vg.main(["--project", str(cache)]) == 2            # no .venv there
    assert ".venv is missing" in capsys.readouterr().err


def test_qemu_shares_the_host_root_read_only(world, monkeypatch):
    run(world, "pass", monkeypatch)
    argv = (world[1] / "last" / "argv").read_text().splitlines()
    shares = [argv[i + 1] for i, a in enumerate(argv) if a == "-virtfs"]
    host = dict(kv.split("=", 1) for kv in shares[0].split(",")[1:])
    assert host["path"] == "/" and host["readonly"] == "on" and host["multidevs"] == "remap"
    assert "readonly" not in shares[1] and "mount_tag=results" in shares[1]
    assert argv[argv.index("-cpu") + 1] == "max" and argv[argv.index("-accel") + 1] \
        .startswith("tcg")
    assert "-no-reboot" in argv and argv[argv.index("-nic") + 1] == "none"


def test_init_keeps_the_host_tree_and_devices_out_of_reach():
    script = vg.init_script()
    lines = [line.strip() for line in script.splitlines()]
    loop = next(line for line in lines if line.startswith("for m in "))
    assert loop.removeprefix("for m in ").removesuffix("; do").split() == list(vg.MODULES)
    assert any("-o trans=virtio,version=9p2000.L,ro," in line for line in lines)
    assert any("lowerdir=/host,upperdir=/rw/upper" in line for line in lines)
    for fs in ("proc $R/proc", "sysfs sys $R/sys", "devtmpfs dev $R/dev", "tmpfs $R/run"):
        assert fs in script                     # the guest's own, over the host's
    chroot = next(i for i, line in enumerate(lines) if line.startswith("chroot $R"))
    status = next(i for i, line in enumerate(lines) if "/results/status" in line)
    assert status > chroot and lines[-1] == "poweroff -f"
    assert "ip link add dev $i type vcan" in script
    assert textwrap.dedent(script).startswith("#!/bin/busybox sh")


def test_pytest_summary_line():
    text = "x\n=== 3 passed, 1 skipped in 2.0s ===\n"
    assert vg.pytest_summary(text) == "3 passed, 1 skipped in 2.0s"
    assert vg.pytest_summary("== 1 failed in 0.1s ==") == "1 failed in 0.1s"
    assert vg.pytest_summary("no summary here") is None
