"""The optional compiled build (everything else about the package is in pyproject.toml).

Cython compiles the lockstep hot path's modules (``rmp_can._accel.COMPILED_MODULES``) from
their unchanged ``.py`` files; next to each extension module goes a ``.sha256`` sidecar with
the digest of the source it came from, so a stale build is never imported (rmp_can/_accel.py).
The ``.py`` files are installed too and are the fallback:

- ``AOPI_HW_PURE=1`` at build time: no compilation at all (a pure-Python install);
- no Cython, or no working C compiler: a warning, and the pure-Python install;
- ``AOPI_HW_REQUIRE_COMPILED=1``: a failed compilation fails the build instead (CI).

    python setup.py build_ext --inplace      # what make runs after an edit (incremental)
"""

from __future__ import annotations

import importlib.util
import os
import sys

from setuptools import setup
from setuptools.command.build_ext import build_ext

HERE = os.path.dirname(os.path.abspath(__file__))
os.chdir(HERE)  # sources are named relative to the project (pip runs us here anyway)


def _accel():  # type: ignore[no-untyped-def]
    """rmp_can/_accel.py, loaded by path (nothing is installed yet when this runs)."""
    spec = importlib.util.spec_from_file_location("_aopi_accel", os.path.join(HERE, "rmp_can",
                                                                              "_accel.py"))
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


accel = _accel()
REQUIRE = accel.env_flag(accel.REQUIRE_ENV)


def _warn(msg: str) -> None:
    print(f"aopi-hw: {msg}; installing the pure-Python build "
          "(the same behaviour, slower in lockstep simulation)", file=sys.stderr)


def extensions() -> list:  # type: ignore[type-arg]
    if accel.pure_requested():
        return []
    try:
        from Cython.Build import cythonize
    except ImportError:
        if REQUIRE:
            raise
        _warn("Cython is not installed")
        return []
    sources = [os.path.join(*name.split(".")) + ".py" for name in accel.COMPILED_MODULES]
    for src in sources:  # a .c from another version of its source goes (see the helper)
        accel.discard_stale_c(src)
    digests = {src: accel.source_digest(src) for src in sources}
    try:
        exts = cythonize(
            sources, language_level=3, nthreads=os.cpu_count() or 1, quiet=True,
            # Plain Python semantics: annotations are not C types (an ``int`` or ``float``
            # hint must not become a C conversion or a type check); functions stay
            # introspectable (signatures, docstrings).
            compiler_directives={"annotation_typing": False, "binding": True,
                                 "embedsignature": True},
        )
    except Exception as e:  # Cython.Compiler.Errors.CompileError and kin
        if REQUIRE:
            raise
        _warn(f"Cython could not compile the hot path ({type(e).__name__}: {e})")
        return []
    for ext in exts:
        ext.depends.append("setup.py")  # a change of flags here rebuilds every module
        if sys.platform != "win32":
            # -ffp-contract=off: no fused multiply-add where C doubles meet (GCC contracts by
            # default on targets with FMA, e.g. aarch64), so the compiled float arithmetic
            # rounds exactly as Python's does; -w: generated code's warnings are Cython's.
            ext.extra_compile_args += ["-ffp-contract=off", "-w"]
    for src, digest in digests.items():  # each .c's marker: the source it was generated from
        with open(accel.sidecar_path(accel.generated_c(src)), "w", encoding="ascii") as f:
            f.write(digest + "\n")
    return exts


class BuildExt(build_ext):
    """build_ext that writes the source-digest sidecars and tolerates a missing compiler."""

    def finalize_options(self) -> None:
        super().finalize_options()
        if self.parallel is None:
            self.parallel = os.cpu_count() or 1

    def run(self) -> None:
        try:
            super().run()
        except Exception as e:  # a missing or broken compiler: CCompilerError, ...
            if REQUIRE:
                raise
            _warn(f"the compiled build failed ({type(e).__name__}: {e})")

    def build_extension(self, ext) -> None:  # type: ignore[no-untyped-def]
        super().build_extension(ext)  # skipped by build_ext when the .so is newer than its .c
        (c_file,) = ext.sources
        with open(accel.sidecar_path(c_file), encoding="ascii") as f:
            digest = f.read()  # the source the .c, and so the extension, was built from
        with open(accel.sidecar_path(self.get_ext_fullpath(ext.name)), "w",
                  encoding="ascii") as f:
            f.write(digest)

    def copy_extensions_to_source(self) -> None:
        """--inplace and editable installs: the sidecars travel with the extensions."""
        super().copy_extensions_to_source()
        build_py = self.get_finalized_command("build_py")
        for ext in self.extensions:
            inplace_file, regular_file = self._get_inplace_equivalent(build_py, ext)
            if os.path.exists(accel.sidecar_path(regular_file)):
                self.copy_file(accel.sidecar_path(regular_file), accel.sidecar_path(inplace_file),
                               level=self.verbose)


setup(ext_modules=extensions(), cmdclass={"build_ext": BuildExt})
