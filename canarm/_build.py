"""Install-time only: ``build_ext`` for the hot modules (`canarm.compiled`), compiled with
Cython where a C compiler and Python's headers exist, skipped with a warning where not, so that
``pip install .`` always works and falls back to the pure-Python modules (which are installed
either way).  Named in pyproject.toml (``[tool.setuptools.cmdclass]``)."""

from __future__ import annotations

import os

from setuptools.command.build_ext import build_ext

#: Cython directives: the modules are compiled as the Python they are (annotations ignored,
#: Python's own semantics for division, overflow and exceptions), not retyped.
DIRECTIVES = {"language_level": 3, "annotation_typing": False, "binding": True}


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
        translated = {e.name: e.sources for e in cythonize(
            self.extensions, compiler_directives=DIRECTIVES, quiet=True,
            build_dir=os.path.join(self.build_temp, "cython"))}
        for ext in self.extensions:
            ext.sources = translated[ext.name]
            ext.optional = True  # a failed compile is a warning and the pure-Python module stays
        super().run()
