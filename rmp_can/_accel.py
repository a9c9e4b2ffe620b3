"""The compiled build of the lockstep hot path, and the import rule that keeps it honest.

``setup.py`` compiles the modules in :data:`COMPILED_MODULES` with Cython, in its pure-Python
mode: the ``.py`` files stay the only source, nothing in them is Cython-specific, and every
one of them is also the fallback. Next to each extension module the build writes a sidecar
``<extension file>.sha256`` holding the SHA-256 of the source it was compiled from (the
``.py``, and its ``.pxd`` where one declares extension types).

:func:`install` (run by each package's ``__init__``) puts a finder in front of
``sys.meta_path`` that decides, for those modules only, which of the two files is imported:

- the extension module, when it exists and its sidecar matches the ``.py`` beside it;
- the ``.py`` source, when :data:`PURE_ENV` is set to ``1`` (the reference path; the tests
  compare the two), when there is no extension module, or when the build is stale (the
  source was edited or checked out after the build, or the sidecar is missing): a stale
  extension is never run, so an edit to a ``.py`` always takes effect.

Stdlib only: ``setup.py`` loads this file before anything is installed.
:func:`status` says, per module, which file was imported and why (``rmp-can doctor`` and the
benchmarks report it).
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import os
import sys
from collections.abc import Sequence
from types import ModuleType

#: The modules compiled when a C compiler is there: the emulator's step, the codec, the link,
#: the driver's status assembly, and the control loop, policy query and recorder above them
#: (every module a lockstep policy execution spends its time in; tools/profile_lockstep.py).
COMPILED_MODULES: tuple[str, ...] = (
    "rmp_can._codec_gen",
    "rmp_can.angles",
    "rmp_can.clock",
    "rmp_can.codec",
    "rmp_can.driver",
    "rmp_can.limits",
    "rmp_can.link",
    "rmp_can.messages",
    "rmp_can.odometry",
    "rmp_can.status",
    "rmp_can.units",
    "rmp_can.wirecheck",
    "virtual_rmp.dynamics",
    "virtual_rmp.faults",
    "virtual_rmp.firmware",
    "virtual_rmp.node",
    "aopi_hw.dataset",
    "aopi_hw.dataset_records",
    "aopi_hw.ending",
    "aopi_hw.episode",
    "aopi_hw.loop",
    "aopi_hw.observation",
    "aopi_hw.policy",
    "aopi_hw.safety",
    "aopi_hw.session",
    "aopi_hw.sources",
)

#: The classes that the compiled build makes extension types (attributes in C slots), by
#: module: the state the lockstep path reads and writes per frame and per tick. Their
#: declarations are generated into ``.pxd`` files beside the modules (tools/gen_pxd.py).
EXTENSION_TYPES: dict[str, tuple[str, ...]] = {
    "rmp_can.driver": ("RMPDriver",),
    "rmp_can.odometry": ("Odometry",),
    "rmp_can.status": ("StatusAssembler",),
    "virtual_rmp.dynamics": ("Dynamics",),
    "virtual_rmp.firmware": ("Firmware",),
    "virtual_rmp.node": ("CanPort", "VirtualRMP"),
    "aopi_hw.dataset": ("RunRecorder",),
    "aopi_hw.loop": ("ControlLoop",),
    "aopi_hw.policy": ("LWLPolicy", "TrajectoryQueries"),
    "aopi_hw.safety": ("SafetyLayer",),
    "aopi_hw.session": ("LockstepClock",),
    "aopi_hw.sources": ("PolicySource",),
}

#: ``AOPI_HW_PURE=1``: import every module from its ``.py`` source, compiled or not (and, at
#: build time, compile nothing).
PURE_ENV = "AOPI_HW_PURE"
#: ``AOPI_HW_REQUIRE_COMPILED=1``: a failed compilation fails the build (setup.py), and the
#: suite checks that every hot-path module runs compiled (CI).
REQUIRE_ENV = "AOPI_HW_REQUIRE_COMPILED"
#: The sidecar's suffix, appended to the extension module's file name.
SIDECAR_SUFFIX = ".sha256"

COMPILED = "compiled"
PURE = "source (AOPI_HW_PURE=1)"
NOT_BUILT = "source (not compiled)"
STALE = "source (compiled copy is stale: rebuild with make)"
FAILED = "source (compiled copy failed to load)"

_status: dict[str, str] = {}


def source_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 (hex) of what a module is compiled from, as a sidecar records it: the ``.py``
    file's bytes and, when there is one beside it, its ``.pxd`` (Cython declarations that
    make some classes extension types; the ``.py`` stays the behaviour)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        h.update(f.read())
    pxd = os.path.splitext(os.fspath(path))[0] + ".pxd"
    if os.path.exists(pxd):
        with open(pxd, "rb") as f:
            h.update(b"\0pxd\0" + f.read())
    return h.hexdigest()


def sidecar_path(extension_path: str | os.PathLike[str]) -> str:
    return os.fspath(extension_path) + SIDECAR_SUFFIX


def is_current(extension_path: str, source_path: str) -> bool:
    """Whether ``extension_path`` was compiled from ``source_path`` as it is now."""
    try:
        with open(sidecar_path(extension_path), encoding="ascii") as f:
            recorded = f.read().strip()
        return recorded == source_digest(source_path)
    except (OSError, UnicodeDecodeError):
        return False


def generated_c(source: str) -> str:
    """The C file Cython generates beside a module's ``.py``."""
    return os.path.splitext(source)[0] + ".c"


def discard_stale_c(source: str) -> bool:
    """Build step (setup.py): remove the generated ``.c`` beside ``source`` unless its
    ``.c.sha256`` marker records the source (and ``.pxd``) as they are now; True if removed.
    Cython regenerates a ``.c`` only when its ``.py`` is newer, so a source older-dated than
    its ``.c`` (a copy, a restored file, a checkout) would otherwise be built from old C."""
    c_file = generated_c(source)
    if os.path.exists(c_file) and not is_current(c_file, source):
        os.remove(c_file)
        return True
    return False


def env_flag(name: str) -> bool:
    """Whether the environment variable ``name`` is set to something other than "" or "0"."""
    return os.environ.get(name, "").strip() not in ("", "0")


def pure_requested() -> bool:
    return env_flag(PURE_ENV)


class _FallbackExtensionLoader(importlib.machinery.ExtensionFileLoader):
    """An extension loader that runs the ``.py`` source instead if the extension fails to
    load (built for another interpreter, a missing symbol): one module never strands the
    others."""

    def __init__(self, fullname: str, path: str, source: str) -> None:
        super().__init__(fullname, path)
        self._source = source

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        try:
            return super().create_module(spec)
        except ImportError:
            # the import system runs spec.loader after this: the source, as a fresh module
            _status[self.name] = FAILED
            spec.loader = importlib.machinery.SourceFileLoader(self.name, self._source)
            spec.origin = self._source
            spec.has_location = True
            return ModuleType(spec.name)


def _choose(extension: str | None, source: str) -> str:
    """The rule: which file a hot-path module is imported from (a status constant)."""
    if pure_requested():
        return PURE
    if extension is None:
        return NOT_BUILT
    if os.path.exists(source) and not is_current(extension, source):
        return STALE
    return COMPILED  # (an extension with no source beside it: as found)


class _CompiledOrSourceFinder(importlib.abc.MetaPathFinder):
    """Chooses between a compiled module and its ``.py`` (see the module doc)."""

    def __init__(self, names: Sequence[str]) -> None:
        self._names = frozenset(names)

    def find_spec(self, fullname: str, path: Sequence[str] | None,
                  target: ModuleType | None = None) -> importlib.machinery.ModuleSpec | None:
        if fullname not in self._names:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.origin is None:
            return spec
        compiled = isinstance(spec.loader, importlib.machinery.ExtensionFileLoader)
        source = os.path.join(os.path.dirname(spec.origin), fullname.rpartition(".")[2] + ".py")
        state = _status[fullname] = _choose(spec.origin if compiled else None, source)
        if not compiled:
            return spec
        if state != COMPILED:
            return importlib.util.spec_from_file_location(fullname, source)
        spec.loader = _FallbackExtensionLoader(fullname, spec.origin, source)
        return spec


def build_state() -> dict[str, str]:
    """Per hot-path module, what an import would choose now, judged from the files alone
    (nothing is imported; ``rmp-can doctor``)."""
    out: dict[str, str] = {}
    for name in COMPILED_MODULES:
        top, _, leaf = name.rpartition(".")
        spec = importlib.util.find_spec(top)  # a top-level package: found, not imported
        if spec is None or not spec.submodule_search_locations:
            out[name] = "missing"
            continue
        where = list(spec.submodule_search_locations)[0]
        source = os.path.join(where, leaf + ".py")
        extension = next((os.path.join(where, leaf + sfx)
                          for sfx in importlib.machinery.EXTENSION_SUFFIXES
                          if os.path.exists(os.path.join(where, leaf + sfx))), None)
        out[name] = _choose(extension, source)
    return out


def install() -> None:
    """Put the finder first on ``sys.meta_path`` (once per interpreter)."""
    if not any(isinstance(f, _CompiledOrSourceFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _CompiledOrSourceFinder(COMPILED_MODULES))


def status() -> dict[str, str]:
    """Per compiled-path module: which file was imported, and why (``not imported`` yet)."""
    return {name: _status.get(name, "not imported") for name in COMPILED_MODULES}


def summary() -> dict[str, object]:
    """``{"compiled": n, "modules": m, "pure_requested": bool, "source": {name: why}}`` for
    benchmark and bring-up reports (imported modules only)."""
    st = {k: v for k, v in status().items() if v != "not imported"}
    return {"compiled": sum(v == COMPILED for v in st.values()), "modules": len(st),
            "pure_requested": pure_requested(),
            "source": {k: v for k, v in st.items() if v != COMPILED}}
