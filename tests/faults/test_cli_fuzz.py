"""Every subcommand of ``aopi``, ``rmp-can`` and ``virtual-rmp`` against a corpus of bad
arguments: NaN, inf, huge and negative numbers, empty strings, directories, missing files
(in missing directories), binary files, words where a number or a choice goes.

The subcommands and their options are found by walking the real parsers (a subcommand
added later is fuzzed too). Each case runs ``main(argv)`` in-process in a temp dir, from a
base command line that would run (so an accepted bad value shows: the command would do
its work, or write), with one argument replaced by a bad value, under a per-case time
limit. Asserted for every case: no traceback, a non-zero exit, a message on stderr, and
the directory tree byte-for-byte unchanged (no file created, none modified).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import os
import shutil
import signal
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from aopi_hw.cli import build_parser as aopi_parser
from aopi_hw.cli import main as aopi_main
from aopi_hw.store.dataset import Dataset
from rmp_can.cli import build_parser as rmp_parser
from rmp_can.cli import main as rmp_main
from virtual_rmp.cli import build_parser as vrmp_parser
from virtual_rmp.cli import main as vrmp_main

#: Bad for every number (a count, a time, a rate, a speed, a seed, an id).
NUMBERS = ("nan", "inf", "-inf", "1e999", "", "x", "0x", "99999999999999999999", "1e308",
           "-1e308")
#: Speeds: negative values are valid, and so are huge ones, by design: ``rmp-can send``
#: clamps them to its limits and says so (tests/rmp_can/test_cli_tools.py). They get the
#: rest of NUMBERS.
SIGNED = {"--velocity", "--yaw-rate"}
#: Negative values valid, huge ones refused: virtual-rmp's implausible readings (a negative
#: pitch, wheel speed or integrator jump is a fault to inject; beyond what the wire can
#: carry is refused).
SIGNED_BOUNDED = {"--report-pitch-rad", "--report-wheel-speed-mps", "--integrator-jump-m"}
HUGE = ("1e308", "-1e308", "99999999999999999999")
GOALS = ("nan,0,0", "inf,0,0", "1e308,1e308,0", "-1e308,0,0", "1,2", "", "a,b,c", "0,0,1e9")
CHOICES = ("", "no-such-choice", "-1")
#: Per-case time limit (s): a bad value accepted by mistake would start real work.
CASE_LIMIT_S = 8.0


def _tree(d: Path) -> dict[str, str]:
    out = {}
    for p in sorted(d.rglob("*")):
        if p.is_symlink():
            out[str(p.relative_to(d))] = "link:" + os.readlink(p)
        elif p.is_file():
            out[str(p.relative_to(d))] = hashlib.sha256(p.read_bytes()).hexdigest()
        elif p.is_dir():
            out[str(p.relative_to(d)) + "/"] = "dir"
    return out


class CaseTimeout(BaseException):
    """Raised by the per-case alarm (a BaseException: the CLI's handler does not catch it)."""


@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    def fire(signum, frame):
        raise CaseTimeout(f"still running after {seconds} s")
    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


# ----------------------------------------------------------------------------- the rig
@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """Files the cases use: a dataset with demonstrations and an execution, one with none,
    a small candump log, a goals CSV, a binary file, a pty no robot answers on."""
    d = tmp_path_factory.mktemp("fuzzrig")
    demos = d / "demos.db"
    assert aopi_main(["teach", "--sim", "--synthetic", "--demos", "1", "--seed", "3",
                      "--dataset", str(demos)]) == 0
    assert aopi_main(["run", "--sim", "--goal", "1,-0.5,0", "--dataset", str(demos)]) == 0
    with Dataset.open(d / "nodemos.db") as ds:
        ds.begin_run("execution", "policy", (1, 0, 0), (0, 0, 0), "rmp200").finish("aborted")
    (d / "cap.log").write_text("(1.000000) can0 400#0000000000000000\n")
    (d / "goals.csv").write_text("x,y,theta\n1,0,0\n")
    (d / "blob.bin").write_bytes(bytes(range(256)) * 16)
    master, slave = os.openpty()
    yield {"dir": d, "demos": demos, "nodemos": d / "nodemos.db", "log": d / "cap.log",
           "goals": d / "goals.csv", "blob": d / "blob.bin", "pty": os.ttyname(slave)}
    os.close(master)
    os.close(slave)


def _leaves(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()
            ) -> Iterator[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
        return
    for name, sp in subs[0].choices.items():
        yield from _leaves(sp, path + (name,))


def _type_name(action: argparse.Action) -> str:
    return getattr(action.type, "__name__", "") if action.type is not None else ""


NUMERIC_TYPES = {"int", "float", "positive_seconds", "non_negative_seconds", "finite_float",
                 "positive_float", "int_range", "float_range", "<lambda>"}


def _is_path(action: argparse.Action) -> bool:
    return action.dest in {"dataset", "file", "goals", "pad_config", "can_log", "out", "pty_link",
                           "source"}


#: (subcommand, dest) of paths that are written (so a missing file is a valid value).
OUTPUTS = {(("record",), "file"), (("salvage",), "out"), (("experiment",), "out"),
           (("teach",), "dataset"), (("demo",), "dataset")}
#: Outputs whose missing parent directories are made (``aopi experiment --out``, as
#: ``make demo`` writes into a fresh out/): a missing directory is a valid value there.
MAKES_PARENTS = {(("experiment",), "out")}
#: Options where -1 means something (``aopi experiment --jobs -1``: all CPUs).
MINUS_ONE_OK = {"--jobs"}


def bad_values(action: argparse.Action, rig: dict, case_dir: Path,
               sub: tuple[str, ...] = ()) -> list[str]:
    """The corpus for one argument (every value must be refused)."""
    opt = action.option_strings[-1] if action.option_strings else action.dest
    if action.choices is not None:
        return list(CHOICES)
    if _type_name(action) == "goal_type":
        return list(GOALS)
    if _is_path(action):
        vals = [str(case_dir), "/nonexistent/dir/x.db", str(rig["blob"])]
        if (sub, action.dest) not in OUTPUTS and action.dest not in ("out", "pty_link", "can_log"):
            vals.append(str(case_dir / "missing.db"))  # read: must exist
        if (sub, action.dest) in MAKES_PARENTS:
            vals = [v for v in vals if not v.startswith("/nonexistent")]
        if action.dest == "pty_link":
            vals = [str(case_dir), "/nonexistent/dir/x"]
        if action.dest == "can_log":
            vals = [str(case_dir), "/nonexistent/dir/x.blf", str(case_dir / "nosuffix")]
        return vals
    if _type_name(action) in NUMERIC_TYPES or action.dest in ("run_id", "advice_id"):
        vals = [v for v in NUMBERS if not (opt in SIGNED and v in HUGE)]
        if opt in SIGNED or opt in SIGNED_BOUNDED:
            return vals
        return vals + ["-5"] + ([] if opt in MINUS_ONE_OK else ["-1"])
    return []  # free text (names, reasons, channels): no value is wrong for every one


# ----------------------------------------------------------------------------- bases
def aopi_base(sub: tuple[str, ...], rig: dict, case_dir: Path) -> list[str]:
    """A command line that would run (and for writing commands: write) as given."""
    db = case_dir / "d.db"
    shutil.copy(rig["demos"], db)
    new = case_dir / "new"
    bases = {
        ("teach",): ["--sim", "--synthetic", "--goal", "1,0,0", "--dataset", str(new)],
        ("run",): ["--sim", "--goal", "1,0,0", "--dataset", str(db)],
        ("evaluate",): ["--sim", "--random", "1", "--dataset", str(db)],
        ("demo",): ["--demos", "1", "--test-goals", "1"],
        ("advise",): ["--dataset", str(db), "--op", "8", "--segment", "0:5"],
        ("advice", "list"): ["--dataset", str(db)],
        ("advice", "undo"): ["1", "--dataset", str(db)],
        # the app would take the terminal: a dataset without demonstrations stops it first
        ("practice",): ["--sim", "--runs", "1", "--dataset", str(rig["nodemos"])],
        ("experiment",): ["--quick", "--out", str(new)],
        ("runs",): ["--dataset", str(db)],
        ("discard",): ["1", "--dataset", str(db)],
        ("relabel",): ["1", "--teacher", "human", "--dataset", str(db)],
        ("salvage",): [str(db), "--out", str(new)],
    }
    return list(sub) + bases.get(sub, ["--dataset", str(db)])


def rmp_base(sub: tuple[str, ...], rig: dict, case_dir: Path) -> list[str]:
    bus = ["-i", "rmp_usb", "-c", rig["pty"]]
    bases = {
        ("decode",): [str(rig["log"])],
        ("status",): bus + ["--timeout", "0.2"],
        ("monitor",): bus + ["--timeout", "0.2", "--count", "1"],
        ("send",): bus + ["--for", "0.05"],
        ("config",): bus + ["reset-integrators", "--timeout", "0.2"],
        ("record",): bus + ["-f", str(case_dir / "out.log"), "--duration", "0.2"],
    }
    return list(sub) + bases.get(sub, bus)


def vrmp_base(sub: tuple[str, ...], rig: dict, case_dir: Path) -> list[str]:
    return ["--pty-link", str(case_dir / "rmp"), "--duration", "0.2"]


CLIS: dict[str, tuple[Callable[[], argparse.ArgumentParser], Callable, Callable]] = {
    "aopi": (aopi_parser, aopi_main, aopi_base),
    "rmp-can": (rmp_parser, rmp_main, rmp_base),
    "virtual-rmp": (vrmp_parser, vrmp_main, vrmp_base),
}


def _with_value(base: list[str], action: argparse.Action, value: str) -> list[str]:
    """``base`` with ``action`` given ``value`` (replacing it if the base has it)."""
    if action.option_strings:
        out, skip = [], 0
        for a in base:
            if skip:
                skip -= 1
                continue
            if a in action.option_strings:
                skip = 1 if action.nargs in (None, "?") else int(action.nargs)
                continue
            out.append(a)
        n = 1 if action.nargs in (None, "?") else int(action.nargs)
        return out + [f"{action.option_strings[-1]}={value}"] if n == 1 else \
            out + [action.option_strings[-1]] + [value] * n
    return None  # positionals: handled by the caller


def cases(cli: str) -> list[tuple[tuple[str, ...], str, int]]:
    """(subcommand path, argument, its index among the parser's actions) for the cli."""
    parser_fn = CLIS[cli][0]
    out = []
    for sub, p in _leaves(parser_fn()):
        for i, a in enumerate(p._actions):
            if isinstance(a, (argparse._HelpAction, argparse._StoreConstAction,
                              argparse._StoreTrueAction, argparse._CountAction)):
                continue
            if a.nargs == 0:
                continue
            out.append((sub, a.option_strings[-1] if a.option_strings else a.dest, i))
    return out


def _run_case(cli: str, sub: tuple[str, ...], index: int, rig: dict, tmp_path: Path, capsys,
              monkeypatch) -> list[str]:
    parser_fn, main, base_fn = CLIS[cli]
    leaf = dict(_leaves(parser_fn()))[sub]
    action = leaf._actions[index]
    problems = []
    for k, value in enumerate(bad_values(action, rig, tmp_path, sub)):
        case_dir = tmp_path / f"case{k}"
        case_dir.mkdir()
        monkeypatch.chdir(case_dir)
        values = bad_values(action, rig, case_dir, sub)
        value = values[k]
        base = base_fn(sub, rig, case_dir)
        if action.option_strings:
            argv = _with_value(base, action, value)
        else:  # a positional: the base's value at the same position among positionals
            pos = [a for a in leaf._actions if not a.option_strings and a.dest != "help"]
            j = pos.index(action)
            head = len(sub) if cli != "virtual-rmp" else 0
            argv = list(base)
            positions = [i for i, a in enumerate(argv[head:], head) if not a.startswith("-")
                         and (i == head or not argv[i - 1].startswith("-") or "=" in argv[i - 1]
                              or argv[i - 1] in ("--sim", "--synthetic", "--quick"))]
            if j < len(positions):
                argv[positions[j]] = value
            else:
                argv = argv[:head] + [value] + argv[head:]
        before = _tree(case_dir)
        t0 = time.monotonic()
        try:
            with time_limit(CASE_LIMIT_S):
                rc = main(argv)
        except SystemExit as exc:
            rc = exc.code
        except CaseTimeout as exc:
            rc = f"timeout ({exc})"
        out, err = capsys.readouterr()
        what = f"{cli} {' '.join(argv)!r}"
        if "Traceback" in err or "Traceback" in out:
            problems.append(f"{what}: traceback: {err[-300:]}")
        if rc in (0, None) or isinstance(rc, str):
            problems.append(f"{what}: accepted (exit {rc}, {time.monotonic() - t0:.1f} s)")
        elif not err.strip():
            problems.append(f"{what}: exit {rc} without a message")
        elif len([ln for ln in err.splitlines() if "error" in ln.lower()]) > 2:
            problems.append(f"{what}: more than one error line: {err[-300:]}")
        if _tree(case_dir) != before:
            problems.append(f"{what}: the tree changed: {sorted(set(_tree(case_dir)) ^ set(before))}")
    return problems


@pytest.mark.parametrize("cli", list(CLIS))
def test_every_subcommand_refuses_bad_arguments(cli, rig, tmp_path_factory, capsys, monkeypatch):
    problems = []
    n = 0
    for sub, _name, index in cases(cli):
        d = tmp_path_factory.mktemp("case")
        found = _run_case(cli, sub, index, rig, d, capsys, monkeypatch)
        n += 1
        problems += found
    assert n > 5
    assert not problems, "\n".join(problems)


def test_the_fuzz_covers_every_subcommand():
    subs = {cli: {s for s, _, _ in cases(cli)} for cli in CLIS}
    assert {("teach",), ("run",), ("runs",), ("discard",), ("relabel",), ("advice", "list"),
            ("salvage",)} <= subs["aopi"]
    assert {("decode",), ("send",), ("record",), ("config",)} <= subs["rmp-can"]
    assert subs["virtual-rmp"] == {()}
