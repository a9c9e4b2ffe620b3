"""The compiled hot path (setup.py, rmp_can/_accel.py): which file is imported, and that the
compiled build and the pure-Python source compute the same bits.

The finder is tested on a throw-away package whose "extension module" is junk bytes: a
matching sidecar must pick it (and its failure to load must fall back to the source), a
stale or missing sidecar or ``AOPI_HW_PURE=1`` must pick the source. The differential test
runs the same lockstep executions (noisy emulator, faults, the LWL policy, the recorder) in
this process and in a subprocess with ``AOPI_HW_PURE=1``, and compares the recorded files'
contents and every tick's state byte for byte.
"""

from __future__ import annotations

import ast
import hashlib
import importlib
import importlib.machinery
import importlib.util
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from rmp_can import _accel

REPO = Path(__file__).resolve().parents[2]
EXT_SUFFIX = importlib.machinery.EXTENSION_SUFFIXES[0]


@pytest.fixture(autouse=True)
def _no_pure_request(monkeypatch):
    """The probes judge the finder's own rule (a suite run with AOPI_HW_PURE=1 set too)."""
    monkeypatch.delenv(_accel.PURE_ENV, raising=False)


def _probe_package(tmp_path: Path, name: str, *, sidecar: str | None, extension: bool = True
                   ) -> Path:
    pkg = tmp_path / name
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    src = pkg / "mod.py"
    src.write_text("VALUE = 'from the source'\n")
    if extension:
        ext = pkg / f"mod{EXT_SUFFIX}"
        ext.write_bytes(b"\x7fELF but not really an extension module")
        if sidecar == "current":
            Path(_accel.sidecar_path(ext)).write_text(_accel.source_digest(src) + "\n")
        elif sidecar == "stale":
            Path(_accel.sidecar_path(ext)).write_text(hashlib.sha256(b"older").hexdigest())
    return pkg


def _find(pkg: Path) -> importlib.machinery.ModuleSpec | None:
    finder = _accel._CompiledOrSourceFinder([f"{pkg.name}.mod"])
    return finder.find_spec(f"{pkg.name}.mod", [str(pkg)])


def _load(spec: importlib.machinery.ModuleSpec):  # type: ignore[no-untyped-def]
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


def test_a_current_extension_is_chosen_and_one_that_fails_to_load_falls_back(tmp_path):
    pkg = _probe_package(tmp_path, "probe_current", sidecar="current")
    spec = _find(pkg)
    assert spec is not None and spec.origin.endswith(EXT_SUFFIX)
    assert isinstance(spec.loader, importlib.machinery.ExtensionFileLoader)
    assert _accel._status["probe_current.mod"] == _accel.COMPILED
    module = _load(spec)  # junk bytes: dlopen fails, the source runs instead
    assert module.VALUE == "from the source"
    assert module.__file__.endswith("mod.py")
    assert _accel._status["probe_current.mod"] == _accel.FAILED


@pytest.mark.parametrize("sidecar", ["stale", None])
def test_a_stale_or_unattested_extension_is_never_imported(tmp_path, sidecar):
    name = f"probe_{sidecar or 'nosidecar'}"
    pkg = _probe_package(tmp_path, name, sidecar=sidecar)
    spec = _find(pkg)
    assert spec is not None and spec.origin == str(pkg / "mod.py")
    assert isinstance(spec.loader, importlib.machinery.SourceFileLoader)
    assert _accel._status[f"{name}.mod"] == _accel.STALE
    assert _load(spec).VALUE == "from the source"


def test_editing_the_source_after_the_build_makes_the_extension_stale(tmp_path):
    pkg = _probe_package(tmp_path, "probe_edit", sidecar="current")
    assert _find(pkg).origin.endswith(EXT_SUFFIX)
    with open(pkg / "mod.py", "a") as f:
        f.write("# an edit\n")
    assert _find(pkg).origin == str(pkg / "mod.py")


def test_pure_request_and_a_missing_build(tmp_path, monkeypatch):
    pkg = _probe_package(tmp_path, "probe_pure", sidecar="current")
    monkeypatch.setenv(_accel.PURE_ENV, "1")
    spec = _find(pkg)
    assert spec.origin == str(pkg / "mod.py")
    assert _accel._status["probe_pure.mod"] == _accel.PURE
    monkeypatch.setenv(_accel.PURE_ENV, "0")  # "0" is not a request
    assert _find(pkg).origin.endswith(EXT_SUFFIX)
    monkeypatch.delenv(_accel.PURE_ENV)
    bare = _probe_package(tmp_path, "probe_bare", sidecar=None, extension=False)
    assert _find(bare).origin == str(bare / "mod.py")
    assert _accel._status["probe_bare.mod"] == _accel.NOT_BUILT


def test_the_build_regenerates_a_c_file_made_from_another_source(tmp_path):
    """Cython goes by dates; the build's marker goes by content: a .c from an older (or any
    other) version of the source, or with no marker, is removed before Cython runs."""
    src = tmp_path / "mod.py"
    src.write_text("X = 1\n")
    c_file = tmp_path / "mod.c"
    assert not _accel.discard_stale_c(str(src))            # nothing generated yet
    c_file.write_text("/* generated */")
    assert _accel.discard_stale_c(str(src)) and not c_file.exists()   # no marker
    c_file.write_text("/* generated */")
    Path(_accel.sidecar_path(c_file)).write_text(_accel.source_digest(src) + "\n")
    assert not _accel.discard_stale_c(str(src)) and c_file.exists()   # current: kept
    src.write_text("X = 2\n")   # an edit that keeps or goes back in date: content decides
    os.utime(src, (0, 0))
    assert _accel.discard_stale_c(str(src)) and not c_file.exists()


def test_the_finder_leaves_every_other_module_alone(tmp_path):
    finder = _accel._CompiledOrSourceFinder(["x.y"])
    assert finder.find_spec("json", None) is None
    assert finder.find_spec("rmp_can.bus", None) is None


def test_the_installed_build_is_what_runs():
    """Every hot-path module imports (compiled or not), a compiled one only from an
    extension whose sidecar matches its source. With AOPI_HW_REQUIRE_COMPILED=1 (CI, the
    benchmarks) every one of them must be the compiled build."""
    for name in _accel.COMPILED_MODULES:
        module = importlib.import_module(name)
        state = _accel.status()[name]
        if state == _accel.COMPILED:
            assert module.__file__.endswith(EXT_SUFFIX), name
            source = os.path.join(os.path.dirname(module.__file__),
                                  name.rpartition(".")[2] + ".py")
            assert _accel.is_current(module.__file__, source), name
        else:
            assert module.__file__.endswith(".py"), (name, state)
    started_pure = _accel.PURE in _accel.status().values()  # (the fixture unset the request)
    if _accel.env_flag(_accel.REQUIRE_ENV) and not started_pure:
        summary = _accel.summary()
        assert summary["compiled"] == len(_accel.COMPILED_MODULES), summary


# The same executions, compiled and pure: a noisy emulator, then one with dropped and repeated
# frames and a frozen-encoder burst (a safety stop), the LWL policy, the recorder (lockstep commits).
_DIFFERENTIAL = textwrap.dedent('''
    import hashlib, json, os, sys, tempfile
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    sys.path.insert(0, os.path.join(sys.argv[1], "tools"))
    import numpy as np
    from benchio import make_policy
    from aopi_hw.dataset import Dataset
    from aopi_hw.episode import run_episode
    from aopi_hw.loop import TerminationRules
    from aopi_hw.session import open_sim
    from aopi_hw.sources import PolicySource
    from rmp_can import _accel
    from virtual_rmp.faults import FaultConfig, burst

    out = {}
    policy = make_policy(n=1500, seed=4, fallback="kernel")
    with tempfile.TemporaryDirectory() as tmp, Dataset(os.path.join(tmp, "d.db")) as ds:
        for seed, faults in ((3, None),
                             (5, FaultConfig(drop_fraction=0.02, duplicate_fraction=0.02,
                                             frozen_encoders_bursts=[burst(3.5, 2.0)]))):
            ticks = []
            with open_sim(seed=seed, faults=faults) as sim:
                ep = run_episode(sim, PolicySource(policy), (2.0, -1.0, -0.5), dataset=ds,
                                 rules=TerminationRules(timeout_s=6.0, start_grace_s=1e9),
                                 on_tick=lambda rec: ticks.append(repr(rec)))
                state = repr(sim.driver.state)
            pts = ds.points(ep.run_id)
            cols = {k: np.asarray(v).tobytes().hex() for k, v in sorted(vars(pts).items())
                    if isinstance(v, np.ndarray)}
            cols["extra"] = json.dumps(pts.extra, sort_keys=True)
            out[str(seed)] = {
                "ticks": hashlib.sha256("\\n".join(ticks).encode()).hexdigest(),
                "n_ticks": len(ticks), "state": state, "end": repr(ep.result.end),
                "points": hashlib.sha256(json.dumps(cols, sort_keys=True).encode()).hexdigest(),
                "n_points": ep.points_stored}
    out["build"] = _accel.summary()
    print(json.dumps(out))
''')


def _run_differential(pure: bool) -> dict:
    env = dict(os.environ)
    env.pop(_accel.PURE_ENV, None)
    if pure:
        env[_accel.PURE_ENV] = "1"
    r = subprocess.run([sys.executable, "-c", _DIFFERENTIAL, str(REPO)], env=env, cwd=REPO,
                       capture_output=True, text=True, timeout=300, check=False)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_compiled_and_pure_builds_record_the_same_bits():
    compiled = _run_differential(pure=False)
    if compiled["build"]["compiled"] == 0:
        pytest.skip("no compiled build here (no C compiler at install): nothing to compare")
    pure = _run_differential(pure=True)
    assert pure["build"]["compiled"] == 0 and pure["build"]["pure_requested"]
    assert compiled["build"]["compiled"] == compiled["build"]["modules"] > 0
    for key in ("3", "5"):
        assert compiled[key]["n_ticks"] > 100 and compiled[key]["n_points"] > 100
        assert compiled[key] == pure[key], key
    assert "sensor_fault" in compiled["5"]["end"]  # the fault reached the safety layer


def _gen_pxd():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("gen_pxd", REPO / "tools" / "gen_pxd.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_pxd_declarations_are_what_the_generator_writes(capsys):
    """The extension types' slots follow the classes' __init__ (tools/gen_pxd.py --check)."""
    assert _gen_pxd().main(["--check"]) == 0, capsys.readouterr().err


def test_the_generator_declares_only_attributes_every_instance_has():
    gen = _gen_pxd()
    tree = ast.parse(textwrap.dedent('''
        class A:
            LIMIT = 3
            def __init__(self, flag):
                self.a = self.b = 0
                self.c, (self.d, _) = 1, (2, 3)
                self.e: int = 4
                if flag:
                    self.late = 1          # conditional: stays in __dict__
                self.maybe = None          # named in a getattr below: stays in __dict__
                self.gone = 1              # deleted somewhere: stays in __dict__
                self.LIMIT = 4             # shadows a class attribute: stays in __dict__
            def later(self):
                self.f = 5                 # not set at construction: stays in __dict__
                del self.gone
                return getattr(self, "maybe", None)
            @property
            def p(self):
                return self.a
    '''))
    (cls,) = [n for n in tree.body if isinstance(n, ast.ClassDef)]
    assert gen.class_slots(cls, gen._dynamic_names(tree)) == ["a", "b", "c", "d", "e"]


def test_a_compiled_extension_type_still_takes_instance_attributes_and_methods():
    from aopi_hw.safety import SafetyLayer
    from rmp_can.odometry import Odometry
    layer = SafetyLayer()
    layer.note = "any attribute"          # the __dict__ slot: as on a Python object
    calls = []
    layer.reset = lambda *a, **k: calls.append(a)  # a method replaced on one instance
    layer.reset()
    assert layer.note == "any attribute" and calls == [()]
    assert "note" in vars(layer)
    with pytest.raises(AttributeError):   # a __slots__ class: its slots and no more, as in Python
        Odometry().note = 1
