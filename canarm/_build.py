"""Install-time only: ``build_ext`` for the hot modules (`canarm.compiled`), compiled with
Cython where a C compiler and Python's headers exist, skipped with a warning where not, so that
``pip install .`` always works and falls back to the pure-Python modules (which are installed
either way).  Named in pyproject.toml (``[tool.setuptools.cmdclass]``)."""

from __future__ import annotations

import os

from setuptools.command.build_ext import build_ext

#: Cython directives of every hot module: Python's own semantics for division, overflow and
#: exceptions.  The untyped ones are compiled as the Python they are (annotations ignored); the
#: typed cycle (`canarm.compiled.TYPED_MODULES`) with its annotations as C types, so that its
#: arithmetic is C arithmetic on doubles.
DIRECTIVES = {"language_level": 3, "annotation_typing": False, "binding": True}
TYPED_DIRECTIVES = {**DIRECTIVES, "annotation_typing": True}
#: Without contraction the C compiler may not fuse a * b + c into one rounding (an FMA): the
#: compiled doubles are then Python's, bit for bit, and the two builds write the same bytes.
CFLAGS = ["-ffp-contract=off"]


def _typed_modules() -> frozenset[str]:
    """`canarm.compiled.TYPED_MODULES`, read from its file: setuptools loads this module by path,
    and canarm itself is not importable in an isolated build (compiled.py imports only importlib)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("_canarm_compiled", os.path.join(os.path.dirname(__file__), "compiled.py"))
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return frozenset(module.TYPED_MODULES)


class BuildExt(build_ext):
    def run(self) -> None:
        if getattr(self, "editable_mode", False) or os.environ.get("CANARM_PURE_PYTHON"):
            why = "an editable install runs the source" if getattr(self, "editable_mode", False) \
                else "CANARM_PURE_PYTHON is set"
            print(f"canarm: not compiling the hot modules ({why}); they run as pure Python")
            self.extensions = []
            return
        try:
            from Cython.Build import cythonize
        except ImportError as exc:  # the build requirement could not be installed
            print(f"canarm: not compiling the hot modules (no Cython: {exc}); they run as pure Python")
            self.extensions = []
            return
        # .py -> .c, into the build directory; setuptools' own extension objects keep their
        # build state and get the C sources (cythonize returns new objects without it)
        typed = _typed_modules()
        translated = {}
        for directives, group in ((TYPED_DIRECTIVES, [e for e in self.extensions if e.name in typed]),
                                  (DIRECTIVES, [e for e in self.extensions if e.name not in typed])):
            if group:
                translated.update({e.name: e.sources for e in cythonize(
                    group, compiler_directives=directives, quiet=True,
                    build_dir=os.path.join(self.build_temp, "cython"))})
        if not self.parallel:  # the C files are large: one compiler per CPU
            self.parallel = os.cpu_count() or 1
        for ext in self.extensions:
            ext.sources = translated[ext.name]
            ext.extra_compile_args = [*ext.extra_compile_args, *CFLAGS]
            ext.optional = True  # a failed compile is a warning and the pure-Python module stays
        super().run()
