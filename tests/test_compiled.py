"""The compiled hot path (canarm/compiled.py, built by canarm/_build.py) against the source.

``pip install .`` compiles the hot modules with Cython where a C compiler exists; the suite
itself imports the checkout's pure-Python modules (``python -m pytest`` puts the checkout first
on ``sys.path``).  So the installed canarm, whichever it is, runs the paper scenario in a
process of its own, outside the checkout, and must write the very bytes the source writes.

The twins proper: this checkout compiled (`tests.compiled_twin`, built once per source state
into a cache directory with canarm's own build) and this checkout as it is, each in a fresh
interpreter, write byte-identical bus.log and trace.csv for every packaged scenario.  Where no
twin can be built (no Cython, no C compiler, no Python headers) that test is skipped and says
why; CI has all three."""

from __future__ import annotations

import filecmp
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from canarm import scenario as scn
from canarm.compiled import HOT_MODULES, TYPED_MODULES, describe
from canarm.run.lockstep import run_lockstep
from tests import compiled_twin as twin

ROOT = Path(__file__).resolve().parents[1]


def test_pyproject_compiles_exactly_the_hot_modules() -> None:
    ext = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["ext-modules"]
    assert [e["name"] for e in ext] == list(HOT_MODULES)
    assert all(e["sources"] == [e["name"].replace(".", "/") + ".py"] and e["optional"] for e in ext)
    assert all((ROOT / e["sources"][0]).is_file() for e in ext)


def test_the_typed_modules_are_hot_modules() -> None:
    assert set(TYPED_MODULES) <= set(HOT_MODULES)


def test_the_checkout_runs_pure_python() -> None:
    assert "pure Python" in describe()


def _installed(tmp_path: Path, code: str) -> subprocess.CompletedProcess:
    """``code`` in this interpreter, isolated from the checkout (-I: no cwd, no PYTHONPATH)."""
    return subprocess.run([sys.executable, "-I", "-c", code], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300, env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"})


def test_the_installed_canarm_writes_the_sources_bytes(tmp_path: Path) -> None:
    where = _installed(tmp_path, "import canarm, canarm.compiled as c; print(canarm.__file__); print(c.describe())")
    if where.returncode != 0:
        pytest.skip(f"canarm is not installed in this interpreter: {where.stderr.strip().splitlines()[-1:]}")
    installed_file, build = where.stdout.strip().splitlines()
    if Path(installed_file).resolve() == (ROOT / "canarm" / "__init__.py").resolve():
        pytest.skip("an editable install: the installed canarm is this checkout (pure Python)")
    overrides = ["timing.duration_s=2"]
    got = _installed(tmp_path, "import sys; from pathlib import Path; from canarm import scenario as s; "
                               "from canarm.run.lockstep import run_lockstep; "
                               "Path('installed').mkdir(); "
                               f"r = run_lockstep(s.load('paper', {overrides!r}), Path('installed')); "
                               "sys.exit(r.status != 'completed')")
    assert got.returncode == 0, got.stderr[-2000:]
    (tmp_path / "source").mkdir()
    r = run_lockstep(scn.load(str(ROOT / "scenarios" / "paper.yaml"), overrides), tmp_path / "source")
    assert r.status == "completed"
    for name in ("trace.csv", "bus.log"):
        assert filecmp.cmp(tmp_path / "installed" / name, tmp_path / "source" / name, shallow=False), \
            f"{name}: the installed canarm ({build}) differs from the source"


# ---------------------------------------------------------------------------- the twins, byte for byte

#: Every packaged scenario; the long ones shortened to a length that still holds their plant
#: event (payload's at 20 s, ur5-payload's at 10 s).  The fault scenarios run whole (1-5 s).
_LENGTHS = {"paper": 5, "payload": 21, "two-link-urdf": 3, "ur5-payload": 10.5}


def _packaged() -> list[str]:
    names = [p.stem for p in sorted((ROOT / "scenarios").glob("*.yaml"))]
    names += [f"faults/{p.stem}" for p in sorted((ROOT / "scenarios" / "faults").glob("*.yaml"))]
    return names


@pytest.fixture(scope="session")
def compiled_twin() -> Path:
    """This checkout's hot modules compiled (tests/compiled_twin.py: once per source state, cached)."""

    reason = twin.why_not()
    if reason:
        pytest.skip(f"no compiled twin can be built here: {reason}")
    return twin.build()


def test_the_pure_and_the_compiled_build_write_the_same_bytes_for_every_packaged_scenario(
        compiled_twin: Path, tmp_path: Path) -> None:

    names = _packaged()
    assert len(names) >= 19 and "ur5-payload" in names and "faults/sync-loss" in names
    args = [f"{n}=timing.duration_s={_LENGTHS[n]}" if n in _LENGTHS else n for n in names]
    (tmp_path / "compiled").mkdir()
    (tmp_path / "pure").mkdir()
    compiled = twin.run(compiled_twin, tmp_path / "compiled", args)
    pure = twin.run(ROOT, tmp_path / "pure", args)
    assert f"{len(HOT_MODULES)} modules" in compiled[0] and "compiled" in compiled[0], compiled[0]
    assert "pure Python" in pure[0], pure[0]
    assert compiled[1:] == pure[1:]  # each scenario's status and cycles
    for n in names:
        for f in ("trace.csv", "bus.log"):
            a, b = tmp_path / "compiled" / n.replace("/", "_") / f, tmp_path / "pure" / n.replace("/", "_") / f
            assert a.stat().st_size > 0, f"{n}: no {f}"
            assert filecmp.cmp(a, b, shallow=False), f"{n}: {f} of the compiled build differs from the pure one"


def test_the_typed_modules_run_without_cython_installed(tmp_path: Path) -> None:
    """Where Cython is not installed (a pure install once built), ``dynamics._cython`` stands in
    for it, and the typed modules write the bytes they write with Cython's own shadow module."""
    code = ("import sys; sys.modules['cython'] = None; sys.path.insert(0, sys.argv[1]); "
            "from pathlib import Path; from canarm import scenario as s; import dynamics.models as m; "
            "from canarm.run.lockstep import run_lockstep; "
            "assert m.cython.__name__ == 'dynamics._cython', m.cython; "
            "r = run_lockstep(s.load('paper', ['timing.duration_s=0.5']), Path(sys.argv[2])); "
            "sys.exit(r.status != 'completed')")
    (tmp_path / "shim").mkdir()
    done = subprocess.run([sys.executable, "-I", "-c", code, str(ROOT), str(tmp_path / "shim")], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    (tmp_path / "here").mkdir()
    assert run_lockstep(scn.load(str(ROOT / "scenarios" / "paper.yaml"), ["timing.duration_s=0.5"]),
                        tmp_path / "here").status == "completed"
    for name in ("trace.csv", "bus.log"):
        assert filecmp.cmp(tmp_path / "shim" / name, tmp_path / "here" / name, shallow=False), name
