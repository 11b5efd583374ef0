"""The lockstep hot path, compiled: which modules `pip install .` compiles with Cython, which of
them are typed, and which of them this process runs compiled.

A lockstep cycle is some 6 000 Python bytecodes spread over the drives' firmware, the master,
the control law and the frames (``benchmarks/cycle_profile.py``); no one function dominates, so
making the cycle fast means running those modules as C.  Most are compiled as they are written
(plain Python, type annotations ignored: ``annotation_typing=False``).  The typed cycle
(`TYPED_MODULES`) is written in Cython's pure-Python mode -- ``cython.cclass`` with typed
attributes, typed locals, ``cython.cfunc`` helpers on C doubles, libm's ``sin``/``cos``/``tanh``
where compiled and ``math``'s where not -- and compiled with its annotations as C types.  Every
module is compiled with ``-ffp-contract=off`` (no fused multiply-add), so the compiled and the
pure-Python modules compute the same doubles and write the same bytes:
``tests/test_compiled.py`` builds this checkout's compiled twin and runs every packaged scenario
in both builds.  A machine without a C compiler or Python's headers gets the pure-Python modules:
the build skips the extensions with a warning (`canarm._build`).  An editable install
(``pip install -e``) never compiles, so that an edit takes effect.  ``CANARM_PURE_PYTHON=1`` at
install time skips compiling too.
"""

from __future__ import annotations

import importlib
import importlib.machinery

#: Compiled by `pip install .` (pyproject.toml lists the same modules under ext-modules; a test
#: keeps the two lists equal).
HOT_MODULES: tuple[str, ...] = (
    "canarm.run.buslog",
    "canarm.run.lockbus",
    "canarm.run.lockstep",
    "canarm.run.loop",
    "canarm.run.records",
    "canarm.run.supervision",
    "controller.adaptive",
    "controller.node",
    "controller.trajectory",
    "dynamics.linalg",
    "dynamics.models",
    "firmware_sim.axis",
    "firmware_sim.cia402",
    "firmware_sim.comm",
    "firmware_sim.drive",
    "firmware_sim.node",
    "firmware_sim.plant",
    "protocol.cia402",
    "protocol.message",
    "protocol.scaling",
)


#: The typed cycle: hot modules written in Cython's pure-Python mode (``cython.cclass``, typed
#: attributes and locals, ``cython.cfunc`` helpers on C doubles), compiled with
#: ``annotation_typing`` on (`canarm._build`), so that their arithmetic is C's.  The same files run
#: as plain Python (``dynamics._cython`` stands in for Cython where it is not installed).
TYPED_MODULES: tuple[str, ...] = (
    "canarm.run.lockbus",
    "dynamics.models",
    "controller.trajectory",
)


def compiled_modules() -> list[str]:
    """The hot modules this process imports as compiled extensions."""
    out = []
    for name in HOT_MODULES:
        origin = getattr(importlib.import_module(name), "__file__", "") or ""
        if origin.endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES)):
            out.append(name)
    return out


def describe() -> str:
    """One line for reports: compiled, partly, or pure Python."""
    done = compiled_modules()
    if len(done) == len(HOT_MODULES):
        typed = sum(1 for m in done if m in TYPED_MODULES)
        return f"hot path compiled (Cython, {len(done)} modules, {typed} of them typed)"
    if done:
        return f"hot path partly compiled ({len(done)} of {len(HOT_MODULES)} modules; the rest pure Python)"
    return "hot path pure Python (not compiled: an editable install, no C compiler, or CANARM_PURE_PYTHON)"
