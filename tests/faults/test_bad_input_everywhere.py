"""Bad input everywhere: malformed goals, NaN and inf in every numeric option of ``aopi``,
``rmp-can`` and ``virtual-rmp``, invalid operator parameters and segments, a truncated or
foreign database file, a newer schema, a malformed pad config. Each gets a clear message, a
non-zero exit, and no byte of stored data changes (files hashed before and after)."""

from __future__ import annotations

import argparse
import hashlib
import shutil
import sqlite3
from pathlib import Path

import pytest

from aopi_hw.cli import build_parser as aopi_parser
from aopi_hw.cli import main as aopi
from aopi_hw.store.dataset import Dataset
from rmp_can.cli import build_parser as rmp_parser
from rmp_can.cli import main as rmp_can
from virtual_rmp.cli import build_parser as vrmp_parser
from virtual_rmp.cli import main as virtual_rmp
from virtual_rmp.faults import FaultConfig

BAD_NUMBERS = ("nan", "inf", "-inf", "NaN", "1e999")


def _snapshot(*paths: Path) -> dict[str, str | None]:
    """Hash of each file and of its -wal/-shm companions (None: absent)."""
    out: dict[str, str | None] = {}
    for p in paths:
        for f in (p, Path(f"{p}-wal"), Path(f"{p}-shm"), Path(f"{p}-journal")):
            out[str(f)] = hashlib.sha256(f.read_bytes()).hexdigest() if f.exists() else None
    return out


def _refused(rc_or_exc, err: str) -> None:
    assert rc_or_exc not in (0, None), "accepted bad input"
    assert err.strip(), "no message"


def _run(fn, argv, capsys):
    try:
        rc = fn(argv)
    except SystemExit as exc:          # argparse: exit 2 with the usage and the reason
        rc = exc.code
    return rc, capsys.readouterr().err


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A dataset with a complete demonstration and a complete execution of 60 points."""
    d = tmp_path_factory.mktemp("bad")
    path = d / "d.db"
    with Dataset.open(path) as ds:
        for kind, teacher in (("demonstration", "synthetic"), ("execution", "policy")):
            rec = ds.begin_run(kind, teacher, (2.0, -1.0, 0.0), (0, 0, 0), "rmp200")
            rec.append_many([(i / 30, (2.0 - i / 30, -1.0, 0.0), (0.3, 0.1), (i / 30, 0, 0),
                              (0.3, 0.1), (0.3, 0.1), None) for i in range(60)])
            rec.finish("complete")
    return path


def _float_options(parser: argparse.ArgumentParser, prefix=()):
    """Every option taking a float-like value, with its subcommand path."""
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                yield from _float_options(sp, prefix + (name,))
        elif a.option_strings and a.type is not None and a.type is not int \
                and getattr(a.type, "__name__", "") not in ("goal_type", "_seeds", "<lambda>"):
            yield prefix, a.option_strings[-1], a.nargs


def test_every_float_option_of_every_cli_is_found():
    rmp = list(_float_options(rmp_parser()))
    assert {o for _, o, _ in rmp} >= {"--timeout", "--duration", "--velocity", "--for", "--rate"}
    assert len(list(_float_options(vrmp_parser()))) >= 7
    assert len(list(_float_options(aopi_parser()))) >= 2


@pytest.mark.parametrize("bad", BAD_NUMBERS[:3])
def test_nan_and_inf_in_every_numeric_option_of_rmp_can(bad, capsys, tmp_path):
    log = tmp_path / "x.log"
    for sub, opt, _nargs in _float_options(rmp_parser()):
        base = list(sub) + ["-i", "rmp_usb", "-c", "loop://"]
        if sub == ("send",):
            base += [] if opt == "--for" else ["--for", "1"]
        if sub == ("record",):
            base += ["-f", str(log)]
        if sub == ("config",):
            base += ["reset-integrators"]
        rc, err = _run(rmp_can, base + [f"{opt}={bad}"], capsys)
        _refused(rc, err)
        assert opt.lstrip("-").split("-")[0] in err or "finite" in err, (sub, opt, err)
        assert not log.exists()


@pytest.mark.parametrize("bad", BAD_NUMBERS[:3])
def test_nan_and_inf_in_every_numeric_option_of_virtual_rmp(bad, capsys, tmp_path):
    link = tmp_path / "rmp"
    for _, opt, nargs in _float_options(vrmp_parser()):
        value = [f"{opt}={bad}"] if nargs is None else [opt, "0", "0"]
        if nargs == 2:
            value = [opt, bad, "1"]
        rc, err = _run(virtual_rmp, ["--pty-link", str(link), *value], capsys)
        _refused(rc, err)
        assert not link.exists(), f"{opt}={bad}: virtual-rmp started serving"


def test_fault_changes_on_stdin_refuse_nan_and_keep_the_old_settings():
    f = FaultConfig(delay_s=0.05)
    for line in ('{"delay_s": NaN}', '{"delay_s": Infinity}', '{"drop_fraction": NaN}',
                 '{"silent_bursts": [[NaN, 1]]}', '{"drop_bursts": [[1, -1]]}'):
        with pytest.raises(ValueError):
            f.update_json(line)
        assert f.delay_s == 0.05 and f.drop_fraction == 0.0 and not f.silent_bursts


@pytest.mark.parametrize("goal", ["1,2", "1,2,3,4", "a,b,c", "nan,0,0", "0,inf,0", "0,0,-inf",
                                  "", "1;2;3", "1e999,0,0"])
def test_malformed_goals(goal, store, capsys):
    before = _snapshot(store)
    for cmd in (["teach", "--sim", "--synthetic"], ["run", "--sim"]):
        rc, err = _run(aopi, cmd + [f"--goal={goal}", "--dataset", str(store)], capsys)
        _refused(rc, err)
        assert "goal" in err.lower()
    assert _snapshot(store) == before


@pytest.mark.parametrize("bad", BAD_NUMBERS)
def test_nan_and_inf_in_aopi_numeric_options(bad, store, capsys):
    before = _snapshot(store)
    for sub, opt, _nargs in _float_options(aopi_parser()):
        argv = list(sub) + [f"{opt}={bad}", "--dataset", str(store)]
        if sub == ("teach",):
            argv += ["--sim", "--synthetic", "--goal", "1,0,0"]
        rc, err = _run(aopi, argv, capsys)
        _refused(rc, err)
    for argv in (["teach", "--sim", "--synthetic", "--demos", bad],
                 ["demo", "--demos", bad], ["demo", "--test-goals", bad],
                 ["run", "--sim", "--goal", "1,0,0", "--seed", bad]):
        rc, err = _run(aopi, argv + ["--dataset", str(store)], capsys)
        _refused(rc, err)
    assert _snapshot(store) == before


@pytest.mark.parametrize("args,words", [
    (["--op", "7", "--param", "sideways", "--segment", "0:10"], "param"),
    (["--op", "99", "--param", "ac", "--segment", "0:10"], "operator"),
    (["--op", "banana", "--segment", "0:10"], "operator"),
    (["--op", "7", "--param", "ac", "--segment", "10:5"], "segment"),
    (["--op", "7", "--param", "ac", "--segment", "0:99999"], "segment"),
    (["--op", "7", "--param", "ac", "--segment", "a:b"], "segment"),
    (["--op", "7", "--param", "ac", "--segment", "-5:3"], "segment"),
    (["--op", "0", "--param=nan,0,0", "--segment", "0:10"], "finite"),
    (["--op", "0", "--param=1,2", "--segment", "0:10"], ""),
    (["--op", "7", "--param", "ac", "--segment", "0:10", "--run", "999"], "999"),
])
def test_invalid_operator_parameters_and_segments(args, words, store, capsys):
    before = _snapshot(store)
    run = ["--run", "2"] if "--run" not in args else []
    rc, err = _run(aopi, ["advise", "--dataset", str(store), *run, *args], capsys)
    _refused(rc, err)
    assert words in err.lower(), err
    assert _snapshot(store) == before


def _bad_files(store: Path, d: Path) -> dict[str, Path]:
    trunc = d / "truncated.db"
    data = store.read_bytes()
    trunc.write_bytes(data[: len(data) // 3])
    header_only = d / "header_only.db"
    header_only.write_bytes(data[:100])
    foreign = d / "foreign.db"
    con = sqlite3.connect(foreign)
    con.execute("CREATE TABLE photos (id INTEGER PRIMARY KEY, jpeg BLOB)")
    con.execute("INSERT INTO photos VALUES (1, x'ffd8ffe0')")
    con.commit()
    con.close()
    text = d / "notes.db"
    text.write_text("these are my notes, not a database\n" * 20)
    newer = d / "newer.db"
    shutil.copy(store, newer)
    con = sqlite3.connect(newer)
    con.execute("PRAGMA user_version = 99")
    con.commit()
    con.close()
    return {"truncated": trunc, "header_only": header_only, "foreign": foreign, "text": text,
            "newer": newer}


@pytest.mark.parametrize("kind", ["truncated", "header_only", "foreign", "text", "newer"])
def test_truncated_foreign_or_newer_database(kind, store, tmp_path, capsys):
    path = _bad_files(store, tmp_path)[kind]
    before = _snapshot(path)
    for argv in (["run", "--sim", "--goal", "1,0,0", "--dataset", str(path)],
                 ["teach", "--sim", "--synthetic", "--goal", "1,0,0", "--dataset", str(path)],
                 ["advice", "list", "--dataset", str(path)],
                 ["advise", "--dataset", str(path), "--op", "7", "--param", "ac",
                  "--segment", "0:10"],
                 ["evaluate", "--sim", "--dataset", str(path), "--random", "1"]):
        rc, err = _run(aopi, argv, capsys)
        _refused(rc, err)
        assert "error" in err
        if kind == "newer":
            assert "newer" in err.lower()
        if kind == "foreign":
            assert "another application" in err or "not an aopi" in err.lower()
    assert _snapshot(path) == before


X = 'preset = "xbox"\n'


@pytest.mark.parametrize("text,words", [
    ("[axes]\nlinear = 1\n", "angular"),
    ("preset = \"nope\"\n", "preset"),
    (X + "[axes]\nlinear = -1\n", "linear"),
    (X + "[axes]\ndeadzone = nan\n", "deadzone"),
    (X + "[axes]\ndeadzone = 0.95\n", "deadzone"),
    (X + "[scale]\nlinear_mps = inf\n", "linear_mps"),
    (X + "[scale]\nlinear_mps = nan\n", "linear_mps"),
    (X + "[scale]\nlinear_mps = 99\n", "linear_mps"),
    (X + "[buttons]\ndeadman = 4.5\n", "deadman"),
    ("[buttons\ndeadman = 4\n", ""),
    (X + "[wheels]\nleft = 1\n", "wheels"),
    ("\x00\xff\xfe", ""),
])
def test_malformed_pad_config(text, words, tmp_path):
    """The pad config is read by the same function ``aopi teach --pad-config`` uses
    (after the pad opens); every malformed file is a MappingError naming what is wrong."""
    from aopi_hw.teleop.cli_support import mapping_for
    from aopi_hw.teleop.mapping import MappingError

    p = tmp_path / "pad.toml"
    p.write_bytes(text.encode("latin-1"))
    before = _snapshot(p)
    with pytest.raises(MappingError) as err:
        mapping_for(argparse.Namespace(pad_config=str(p), pad_preset=None), "some pad")
    msg = str(err.value)
    assert str(p) in msg or "pad" in msg.lower()
    assert words in msg, msg
    assert _snapshot(p) == before


def test_teach_with_a_malformed_pad_config_and_no_pad_changes_nothing(tmp_path, capsys):
    p = tmp_path / "pad.toml"
    p.write_text("[buttons\n")
    db = tmp_path / "new.db"
    rc, err = _run(aopi, ["teach", "--sim", "--realtime", "--joystick", str(tmp_path / "js9"),
                          "--pad-config", str(p), "--goal", "1,0,0", "--dataset", str(db)],
                   capsys)
    _refused(rc, err)
    assert not db.exists()
