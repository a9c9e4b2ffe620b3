"""Run the SocketCAN (``socketcan``-marked) tests for real, inside a small Linux guest.

This machine's kernel has no AF_CAN, and its KVM is a paravirtual nested one that unmodified
guest kernels cannot use. So QEMU emulates a PC in software (TCG, ``-cpu max``: numpy needs
the newer instructions) and boots Debian bookworm's generic kernel (the cloud kernel has no
CAN and no 9p) with a busybox initramfs that loads vcan and brings up vcan0 and vcan1. The
host's root is shared read-only over virtio-9p under an overlay whose upper layer is guest
RAM (tmpfs), so the guest sees the same paths, the project and its ``.venv`` included, and
can write anywhere without touching the host. A second, writable 9p share carries the job
script in and pytest's output and exit status out.

    python -m tools.vcan_guest                      # what `make test-vcan` runs
    python -m tools.vcan_guest -- -k two_buses -x   # extra pytest arguments after --
    python -m tools.vcan_guest --job 'ip -details link show vcan0'   # any shell job

Pieces are cached under ``build/vcan-guest/`` (ignored by git): the kernel and the modules
it needs, busybox-static, the initramfs; ``build/vcan-guest/last/`` keeps the last run's
console log, job output and status. QEMU comes from Debian's ``qemu-system-x86``: when it is
missing and this runs as root it is installed with apt-get (said so on stderr), else this
fails with the command to run. Exit status: the job's (pytest's) own; 3 when the guest
cannot be built, booted or finished in time (the reason on stderr; a guest that wrote no
status file counts as a failed boot); 2 for bad options.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CACHE = ROOT / "build" / "vcan-guest"

#: Kernel modules, in load order (no modules.dep in the initramfs: insmod, not modprobe).
MODULES = ("virtio_ring", "virtio", "virtio_pci_modern_dev", "virtio_pci_legacy_dev",
           "virtio_pci", "netfs", "fscache", "9pnet", "9pnet_virtio", "9p", "overlay",
           "can", "can-raw", "can-dev", "vcan")
#: The virtual CAN interfaces the guest brings up (vcan1: the RMP's second, redundant bus).
INTERFACES = ("vcan0", "vcan1")
KERNEL_META = "linux-image-amd64"
KERNEL_PACKAGE = re.compile(r"^linux-image-(6\.1\.0-(\d+))-amd64$")  # not -cloud, not -rt
BUSYBOX_PACKAGE = "busybox-static"
QEMU = "qemu-system-x86_64"
QEMU_PACKAGE = "qemu-system-x86"
MSIZE = 512 * 1024        # 9p message size: big reads for Python's imports over 9p
STATUS = "status"         # the job's exit status, written last by the guest's /init
JOB_LOG = "job.log"
CONSOLE_LOG = "console.log"
# Read-only 9p export of the host root. multidevs=remap: / spans several file systems, and
# their inode numbers must not collide in the guest.
HOST_SHARE = "local,path=/,mount_tag=host,security_model=none,readonly=on,multidevs=remap"


class GuestError(Exception):
    """The guest could not be built, booted or finished; the message says why."""


def log(msg: str) -> None:
    print(f"vcan-guest: {msg}", file=sys.stderr, flush=True)


# --- host tools and Debian packages --------------------------------------------------------


def _run(cmd: Sequence[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run(list(cmd), check=False, text=True, capture_output=True, **kw)


def _apt_update_once(state: dict) -> None:
    if not state.get("updated"):
        log("apt-get update (package lists for the guest's pieces)")
        r = _run(["apt-get", "update", "-qq"])
        if r.returncode != 0:
            raise GuestError(f"apt-get update failed: {r.stderr.strip()[-400:]}")
        state["updated"] = True


def ensure_qemu(install: bool, apt_state: dict) -> str:
    """Path of qemu-system-x86_64, installing Debian's qemu-system-x86 when allowed."""
    path = shutil.which(QEMU)
    if path:
        return path
    can_install = install and os.geteuid() == 0 and shutil.which("apt-get")
    if not can_install:
        raise GuestError(f"{QEMU} is not installed and cannot be installed here (needs root "
                         f"and apt-get): run `apt-get install {QEMU_PACKAGE}`")
    log(f"installing {QEMU_PACKAGE} with apt-get (running as root)")
    _apt_update_once(apt_state)
    r = _run(["apt-get", "install", "-y", "-qq", "--no-install-recommends", QEMU_PACKAGE],
             env={**os.environ, "DEBIAN_FRONTEND": "noninteractive"})
    path = shutil.which(QEMU)
    if r.returncode != 0 or not path:
        raise GuestError(f"apt-get install {QEMU_PACKAGE} failed: {r.stderr.strip()[-400:]}")
    return path


def resolve_kernel_package(apt_state: dict, update: bool) -> str:
    """The current ``linux-image-6.1.0-N-amd64`` (what ``linux-image-amd64`` depends on, or
    the highest N apt knows)."""
    for attempt in range(2):
        r = _run(["apt-cache", "depends", KERNEL_META])
        names = re.findall(r"Depends:\s*(linux-image-\S+)", r.stdout)
        good = [n for n in names if KERNEL_PACKAGE.match(n)]
        if good:
            return good[0]
        r = _run(["apt-cache", "search", "--names-only", r"^linux-image-6\.1\.0-.*-amd64$"])
        found = [m for m in (KERNEL_PACKAGE.match(line.split(" ")[0])
                             for line in r.stdout.splitlines()) if m]
        if found:
            return max(found, key=lambda m: int(m.group(2))).group(0)
        if attempt == 0 and update and os.geteuid() == 0:
            _apt_update_once(apt_state)
            continue
        break
    raise GuestError("apt knows no Debian bookworm kernel package linux-image-6.1.0-*-amd64 "
                     "(run `apt-get update` as root; this needs Debian bookworm's lists)")


def apt_download(package: str, into: Path) -> Path:
    """``apt-get download`` one package into ``into``; the .deb path."""
    into.mkdir(parents=True, exist_ok=True)
    r = _run(["apt-get", "download", "-qq", package], cwd=into)
    debs = sorted(into.glob(f"{package}_*.deb"))
    if r.returncode != 0 or not debs:
        raise GuestError(f"apt-get download {package} failed: {r.stderr.strip()[-400:]}")
    return debs[-1]


def extract_members(deb: Path, want, dest: Path) -> dict[str, Path]:
    """Stream the .deb's data (``dpkg-deb --fsys-tarfile``) and write only the regular files
    for which ``want(name)`` gives a file name, flat into ``dest``; name -> path written."""
    dest.mkdir(parents=True, exist_ok=True)
    out: dict[str, Path] = {}
    with subprocess.Popen(["dpkg-deb", "--fsys-tarfile", str(deb)],
                          stdout=subprocess.PIPE) as proc:
        with tarfile.open(fileobj=proc.stdout, mode="r|") as tar:
            for member in tar:
                target = want(member.name.lstrip("./")) if member.isfile() else None
                if target:
                    path = dest / target
                    with tar.extractfile(member) as src, open(path, "wb") as f:
                        shutil.copyfileobj(src, f)
                    out[target] = path
        proc.stdout.close()
    if proc.returncode != 0:
        raise GuestError(f"dpkg-deb could not read {deb.name}")
    return out


@dataclass(frozen=True)
class Kernel:
    version: str          # e.g. 6.1.0-58-amd64
    vmlinuz: Path
    modules: dict[str, Path]


def ensure_kernel(cache: Path, apt_state: dict) -> Kernel:
    """The cached kernel and its modules, or the current one fetched and unpacked."""
    kdir = cache / "kernel"
    for done in sorted(kdir.glob("*/complete"), reverse=True):
        d = done.parent
        mods = {m: d / f"{m}.ko" for m in MODULES}
        if (d / "vmlinuz").is_file() and all(p.is_file() for p in mods.values()):
            return Kernel(d.name, d / "vmlinuz", mods)
    package = resolve_kernel_package(apt_state, update=True)
    version = package.removeprefix("linux-image-")
    log(f"fetching {package} (apt-get download; cached in {kdir / version})")
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        deb = apt_download(package, Path(tmp))
        wanted = set(MODULES)

        def want(name: str) -> str | None:
            if name == f"boot/vmlinuz-{version}":
                return "vmlinuz"
            base = name.rsplit("/", 1)[-1]
            if name.startswith(f"lib/modules/{version}/kernel/") and base.endswith(".ko") \
                    and base[:-3] in wanted:
                return base
            return None

        d = kdir / version
        got = extract_members(deb, want, d)
    missing = [m for m in MODULES if f"{m}.ko" not in got] + \
        ([] if "vmlinuz" in got else ["vmlinuz"])
    if missing:
        raise GuestError(f"{package} lacks {', '.join(missing)}")
    (d / "complete").write_text(package + "\n")
    return Kernel(version, d / "vmlinuz", {m: d / f"{m}.ko" for m in MODULES})


def ensure_busybox(cache: Path, apt_state: dict) -> Path:
    """A static busybox from Debian's busybox-static, unpacked into the cache (the host's own
    busybox, if any, may be the dynamic one, which cannot run in the initramfs)."""
    path = cache / "busybox" / "busybox"
    if path.is_file():
        return path
    log(f"fetching {BUSYBOX_PACKAGE} (apt-get download; cached in {path.parent})")
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        try:
            deb = apt_download(BUSYBOX_PACKAGE, Path(tmp))
        except GuestError:
            if os.geteuid() != 0:
                raise
            _apt_update_once(apt_state)
            deb = apt_download(BUSYBOX_PACKAGE, Path(tmp))
        got = extract_members(deb, lambda n: "busybox" if n == "bin/busybox" else None,
                              path.parent)
    if "busybox" not in got:
        raise GuestError(f"{BUSYBOX_PACKAGE} has no bin/busybox")
    path.chmod(0o755)
    return path


# --- the initramfs -------------------------------------------------------------------------


def init_script(modules: Sequence[str] = MODULES, interfaces: Sequence[str] = INTERFACES,
                msize: int = MSIZE, upper_mb: int = 1024) -> str:
    """The guest's /init (busybox sh). It powers off in every case; the status file it writes
    last is the only sign of success the host trusts."""
    q = shlex.quote
    return f"""#!/bin/busybox sh
# /init of the vcan test guest (written by tools/vcan_guest.py)
/bin/busybox --install -s /bin
export PATH=/bin
fail() {{ echo "vcan-guest: $*"; sync; poweroff -f; }}
mount -t proc proc /proc && mount -t sysfs sys /sys && mount -t devtmpfs dev /dev \\
    || fail "cannot mount proc/sys/dev"
for m in {' '.join(q(m) for m in modules)}; do
    insmod /lib/modules/$m.ko || fail "insmod $m failed"
done
# receive buffers 40x the default (212992 B, ~0.3 s of RMP traffic): readers here run 10-40x
# slower than on a robot's host, and a slow reader must fall behind, not lose frames
echo 8388608 >/proc/sys/net/core/rmem_default && echo 8388608 >/proc/sys/net/core/rmem_max \
    || fail "cannot set the socket receive buffers"
for i in {' '.join(q(i) for i in interfaces)}; do
    ip link add dev $i type vcan && ip link set up $i || fail "cannot bring up $i"
done
mkdir -p /host /rw /newroot /results
# the host root, read-only; the overlay puts guest RAM on top of it: writes stay here
mount -t 9p -o trans=virtio,version=9p2000.L,ro,cache=loose,msize={msize} host /host \\
    || fail "cannot mount the host root over 9p"
mount -t tmpfs -o size={upper_mb}m,mode=0755 tmpfs /rw && mkdir -p /rw/upper /rw/work \\
    || fail "cannot mount the overlay's tmpfs"
mount -t overlay overlay -o lowerdir=/host,upperdir=/rw/upper,workdir=/rw/work /newroot \\
    || fail "cannot mount the overlay"
mount -t 9p -o trans=virtio,version=9p2000.L,msize={msize} results /results \\
    || fail "cannot mount the results share"
# The guest's own proc/sys/dev/run over the host's: the job never reaches the host's through
# 9p (its device nodes, its processes); /run also holds the job's TMPDIR and the share.
R=/newroot
mount -t proc proc $R/proc && mount -t sysfs sys $R/sys && mount -t devtmpfs dev $R/dev \\
    && mkdir -p $R/dev/pts $R/dev/shm && mount -t devpts devpts $R/dev/pts \\
    && mount -t tmpfs tmpfs $R/dev/shm && mount -t tmpfs -o mode=0755 tmpfs $R/run \\
    && mkdir -p $R/run/vcan-results $R/run/tmp && chmod 1777 $R/run/tmp \\
    && mount -o bind /results $R/run/vcan-results || fail "cannot prepare the new root"
echo "vcan-guest: guest ready after $(cut -d' ' -f1 /proc/uptime) s"
chroot $R /bin/sh /run/vcan-results/job.sh </dev/null >/results/{JOB_LOG} 2>&1
echo $? >/results/{STATUS}.tmp && mv /results/{STATUS}.tmp /results/{STATUS}
sync
echo "vcan-guest: job done after $(cut -d' ' -f1 /proc/uptime) s"
poweroff -f
"""


def ensure_initramfs(cache: Path, kernel: Kernel, busybox: Path) -> Path:
    """The initramfs (newc cpio by ``busybox cpio``), rebuilt when its inputs change."""
    script = init_script()
    h = hashlib.sha256(script.encode())
    for p in (busybox, *(kernel.modules[m] for m in MODULES)):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    out = cache / f"initramfs-{kernel.version}-{h.hexdigest()[:12]}.cpio"
    if out.is_file():
        return out
    for old in cache.glob("initramfs-*.cpio"):
        old.unlink()
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        t = Path(tmp)
        for d in ("bin", "lib/modules", "proc", "sys", "dev"):
            (t / d).mkdir(parents=True)
        shutil.copy2(busybox, t / "bin" / "busybox")
        for m in MODULES:
            shutil.copy2(kernel.modules[m], t / "lib" / "modules" / f"{m}.ko")
        (t / "init").write_text(script)
        (t / "init").chmod(0o755)
        names = sorted(str(p.relative_to(t)) for p in t.rglob("*"))
        partial = out.with_suffix(".part")
        with open(partial, "wb") as f:
            r = subprocess.run([str(busybox), "cpio", "-o", "-H", "newc"], cwd=t,
                               input="\n".join(names).encode() + b"\n", stdout=f,
                               stderr=subprocess.PIPE, check=False)
        if r.returncode != 0:
            partial.unlink(missing_ok=True)
            raise GuestError(f"busybox cpio failed: {r.stderr.decode(errors='replace')}")
        partial.rename(out)
    return out


# --- one run -------------------------------------------------------------------------------


def job_script(project: Path, command: str, env: dict[str, str]) -> str:
    """What runs in the guest's chroot: cd to the project, set the environment, the job."""
    q = shlex.quote
    exports = "\n".join(f"export {k}={q(v)}" for k, v in sorted(env.items()))
    return f"cd {q(str(project))} || exit 97\n{exports}\n{command}\n"


def pytest_command(project: Path, extra: Sequence[str]) -> str:
    py = project / ".venv" / "bin" / "python"
    args = ["-m", "pytest", "-m", "socketcan", "-p", "no:cacheprovider", "-v", "-rs", *extra]
    return " ".join(shlex.quote(a) for a in [str(py), *args])


def job_env(host_env: dict[str, str]) -> dict[str, str]:
    env = {"HOME": "/root", "TMPDIR": "/run/tmp", "PYTHONUNBUFFERED": "1",
           "PATH": "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
           "LANG": "C.UTF-8",
           # in the guest vcan0/vcan1 exist: a socketcan test that would skip fails instead
           "AOPI_REQUIRE_VCAN": "1"}
    for k in ("CI", "HYPOTHESIS_PROFILE"):
        if k in host_env:
            env[k] = host_env[k]
    return env


def qemu_command(qemu: str, kernel: Kernel, initramfs: Path, results: Path, *, cpus: int,
                 memory_mb: int, cpu_model: str = "max") -> list[str]:
    return [
        qemu, "-accel", "tcg,thread=multi", "-cpu", cpu_model, "-smp", str(cpus),
        "-m", str(memory_mb), "-nodefaults", "-no-user-config", "-no-reboot",
        "-display", "none", "-serial", "stdio", "-monitor", "none", "-nic", "none",
        "-kernel", str(kernel.vmlinuz), "-initrd", str(initramfs),
        # mitigations=off: a throwaway guest under emulation; they only cost time here
        "-append", "console=ttyS0 panic=-1 quiet loglevel=4 mitigations=off",
        "-virtfs", HOST_SHARE,
        "-virtfs", f"local,path={results},mount_tag=results,security_model=none",
    ]


@dataclass(frozen=True)
class Outcome:
    status: int | None         # the job's exit status; None: the guest did not finish
    wall_s: float
    timed_out: bool
    summary: str | None        # pytest's closing line, when there is one


_SUMMARY = re.compile(r"^=+ (.*\b(passed|failed|error|errors|skipped|deselected|"
                      r"no tests ran)\b.*) =+$")


def pytest_summary(text: str) -> str | None:
    """pytest's closing line (``12 passed, 1 skipped in 30.1s``) from its output."""
    found = None
    for line in text.splitlines():
        m = _SUMMARY.match(line.strip())
        if m:
            found = m.group(1)
    return found


def read_status(results: Path) -> int | None:
    """The job's exit status from the share; None when the file is missing or garbled."""
    try:
        return int((results / STATUS).read_text().strip())
    except (OSError, ValueError):
        return None


def boot(cmd: Sequence[str], results: Path, timeout_s: float, echo) -> Outcome:
    """Run QEMU until it powers off or ``timeout_s`` passes (then kill it); stream the job's
    output to ``echo`` as it grows."""
    t0 = time.monotonic()
    timed_out = False
    pos = 0
    job_log = results / JOB_LOG
    with (open(results.parent / CONSOLE_LOG, "wb") as console,
          subprocess.Popen(list(cmd), stdin=subprocess.DEVNULL, stdout=console,
                           stderr=subprocess.STDOUT) as proc):
        def stream(final: bool = False) -> None:
            nonlocal pos
            try:
                with open(job_log, "rb") as f:
                    f.seek(pos)
                    chunk = f.read()
            except OSError:
                return
            cut = len(chunk) if final else chunk.rfind(b"\n") + 1
            if cut:
                echo(chunk[:cut].decode(errors="replace"))
                pos += cut
        try:
            while proc.poll() is None:
                if time.monotonic() - t0 > timeout_s:
                    timed_out = True
                    proc.kill()
                    break
                stream()
                time.sleep(0.5)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
        stream(final=True)
    text = job_log.read_text(errors="replace") if job_log.exists() else ""
    return Outcome(read_status(results), time.monotonic() - t0, timed_out, pytest_summary(text))


def console_tail(results: Path, lines: int = 25) -> str:
    try:
        text = (results.parent / CONSOLE_LOG).read_text(errors="replace")
    except OSError:
        return "(no console log)"
    return "\n".join(text.replace("\r", "").splitlines()[-lines:])


# --- CLI -----------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="vcan_guest.py", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n".join(__doc__.splitlines()[2:]))
    ap.add_argument("--project", type=Path, default=ROOT,
                    help="project folder with its .venv (default: this checkout)")
    ap.add_argument("--cache", type=Path, default=None,
                    help="where the kernel, busybox and initramfs are kept "
                         "(default PROJECT/build/vcan-guest)")
    ap.add_argument("--timeout", type=float, default=1800.0, metavar="S",
                    help="wall-clock limit for the whole guest run (default 1800 s)")
    ap.add_argument("--cpus", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--memory-mb", type=int, default=2048)
    ap.add_argument("--cpu-model", default="max", help="QEMU -cpu (default max)")
    ap.add_argument("--job", metavar="SHELL", default=None,
                    help="run this shell command in the guest instead of pytest")
    ap.add_argument("--no-install", action="store_true",
                    help="never apt-get install QEMU (fail instead)")
    ap.add_argument("pytest_args", nargs="*", help="extra pytest arguments (after --)")
    return ap


def _terminate(signum: int, frame: object) -> None:
    raise SystemExit(128 + signum)   # unwinds through boot(), which kills QEMU


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    old = signal.signal(signal.SIGTERM, _terminate)
    try:
        return _main(args)
    finally:
        signal.signal(signal.SIGTERM, old)


def _main(args: argparse.Namespace) -> int:
    if not (args.timeout > 0 and args.cpus >= 1 and args.memory_mb >= 512):
        print("vcan_guest.py: --timeout must be > 0, --cpus >= 1, --memory-mb >= 512",
              file=sys.stderr)
        return 2
    project = args.project.resolve()
    if not (project / ".venv" / "bin" / "python").exists():
        print(f"vcan_guest.py: {project}/.venv is missing: run `make venv` first",
              file=sys.stderr)
        return 2
    cache = (args.cache or project / "build" / "vcan-guest").resolve()
    try:
        cache.mkdir(parents=True, exist_ok=True)
        apt_state: dict = {}
        t0 = time.monotonic()
        qemu = ensure_qemu(not args.no_install, apt_state)
        kernel = ensure_kernel(cache, apt_state)
        busybox = ensure_busybox(cache, apt_state)
        initramfs = ensure_initramfs(cache, kernel, busybox)
        log(f"kernel {kernel.version}, initramfs {initramfs.name} "
            f"({initramfs.stat().st_size // 1024} KiB), ready in {time.monotonic() - t0:.1f} s")
        last = cache / "last"
        shutil.rmtree(last, ignore_errors=True)
        results = last / "share"
        results.mkdir(parents=True)
        command = args.job if args.job is not None else pytest_command(project,
                                                                       args.pytest_args)
        (results / "job.sh").write_text(job_script(project, command, job_env(dict(os.environ))))
        cmd = qemu_command(qemu, kernel, initramfs, results, cpus=args.cpus,
                           memory_mb=args.memory_mb, cpu_model=args.cpu_model)
        log(f"booting QEMU (TCG, {args.cpus} CPUs, timeout {args.timeout:g} s): {command}")
        out = boot(cmd, results, args.timeout, lambda s: print(s, end="", flush=True))
    except GuestError as exc:
        log(f"error: {exc}")
        return 3
    if out.timed_out:
        log(f"error: the guest did not finish within {args.timeout:g} s (killed); "
            f"console tail:\n{console_tail(results)}")
        return 3
    if out.status is None:
        log(f"error: the guest wrote no status file: a failed boot (after {out.wall_s:.0f} s);"
            f" console tail:\n{console_tail(results)}")
        return 3
    what = out.summary or "no pytest summary line"
    log(f"guest finished in {out.wall_s:.0f} s: {what} (exit {out.status}); "
        f"logs in {last}")
    if out.summary:
        print(out.summary)
    return out.status


if __name__ == "__main__":
    sys.exit(main())
