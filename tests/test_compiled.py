"""The compiled hot path (canarm/compiled.py, built by canarm/_build.py) against the source.

``pip install .`` compiles the hot modules with Cython where a C compiler exists; the suite
itself imports the checkout's pure-Python modules (``python -m pytest`` puts the checkout first
on ``sys.path``).  So the installed canarm, whichever it is, runs the paper scenario in a
process of its own, outside the checkout, and must write the very bytes the source writes."""

from __future__ import annotations

import filecmp
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from canarm import scenario as scn
from canarm.compiled import HOT_MODULES, describe
from canarm.run.lockstep import run_lockstep

ROOT = Path(__file__).resolve().parents[1]


def test_pyproject_compiles_exactly_the_hot_modules() -> None:
    ext = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["ext-modules"]
    assert [e["name"] for e in ext] == list(HOT_MODULES)
    assert all(e["sources"] == [e["name"].replace(".", "/") + ".py"] and e["optional"] for e in ext)
    assert all((ROOT / e["sources"][0]).is_file() for e in ext)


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
