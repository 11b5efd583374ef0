"""The compiled twin of this checkout: the hot modules built with canarm's own build
(`canarm._build.BuildExt`, what ``pip install .`` runs), once per source state, into a cache
directory; and a runner that writes a scenario's outputs with either build.

The twin is the checkout copied (sources only) and built with ``pip install --target`` without
build isolation (Cython and setuptools from this interpreter, no registry).  The cache key is a
hash of every source file that goes into the build, so an edit builds a new twin and an
unchanged tree reuses the last one (``CANARM_TWIN_CACHE`` chooses the directory; default
``~/.cache/canarm-twin``).

    python tests/compiled_twin.py            # build (or find) the twin, print its site directory
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: What the build reads: the packages' sources and data, and the build's own files.
_SOURCES = ("canarm", "controller", "dynamics", "firmware_sim", "protocol", "scenarios")
_FILES = ("pyproject.toml", "README.md")


def _tree_files() -> list[Path]:
    out = [ROOT / f for f in _FILES]
    for d in _SOURCES:
        out += sorted(p for p in (ROOT / d).rglob("*") if p.is_file() and "__pycache__" not in p.parts
                      and p.suffix not in (".pyc", ".so", ".c", ".html"))
    return out


def source_hash() -> str:
    h = hashlib.sha256()
    h.update(sys.version.encode())
    for p in _tree_files():
        h.update(str(p.relative_to(ROOT)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def why_not() -> str | None:
    """Why no twin can be built here, or None."""
    if importlib.util.find_spec("Cython") is None:
        return "Cython is not installed in this interpreter (the test extra installs it)"
    import setuptools

    if int(setuptools.__version__.split(".")[0]) < 74:
        return f"setuptools {setuptools.__version__} is older than the build's 74.1 (the test extra installs it)"
    if shutil.which(os.environ.get("CC", "cc")) is None and shutil.which("gcc") is None:
        return "no C compiler"
    import sysconfig

    if not (Path(sysconfig.get_paths()["include"]) / "Python.h").exists():
        return "no Python headers (Python.h)"
    return None


def build() -> Path:
    """The site directory of the compiled twin (built now unless cached); RuntimeError if the
    build fails or compiles fewer modules than `canarm.compiled.HOT_MODULES`."""
    cache = Path(os.environ.get("CANARM_TWIN_CACHE", Path.home() / ".cache" / "canarm-twin"))
    key = source_hash()
    site = cache / key / "site"
    if (cache / key / "ok").exists():
        return site
    work = cache / key / "src"
    shutil.rmtree(cache / key, ignore_errors=True)
    work.mkdir(parents=True)
    for p in _tree_files():
        dest = work / p.relative_to(ROOT)
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(p, dest)
    env = {k: v for k, v in os.environ.items() if k != "CANARM_PURE_PYTHON"}
    done = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation",
                           "--no-index", "--target", str(site), str(work)],
                          capture_output=True, text=True, env=env, timeout=1800)
    if done.returncode != 0:
        raise RuntimeError(f"building the compiled twin failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}")
    built = sorted(str(p.relative_to(site)) for p in site.rglob("*.so"))
    from canarm.compiled import HOT_MODULES

    if len(built) != len(HOT_MODULES):
        raise RuntimeError(f"the compiled twin has {len(built)} extensions, expected {len(HOT_MODULES)}: {built}\n"
                           f"{done.stdout[-3000:]}")
    (cache / key / "ok").write_text("\n".join(built) + "\n")
    return site


#: Runs scenarios with the canarm first on sys.path (argv: path, out root, then NAME=OVERRIDES...).
RUNNER = r"""
import sys
sys.path.insert(0, sys.argv[1])
import json
from pathlib import Path
import canarm, canarm.compiled as c
from canarm import scenario as s
from canarm.run.lockstep import run_lockstep
out = Path(sys.argv[2])
print(json.dumps({"file": canarm.__file__, "build": c.describe()}))
for arg in sys.argv[3:]:
    name, _, sets = arg.partition("=")
    d = out / name.replace("/", "_")
    d.mkdir(parents=True)
    r = run_lockstep(s.load(name, [x for x in sets.split(";") if x]), d)
    print(json.dumps({"scenario": name, "status": r.status, "cycles": r.cycles_done}))
"""


def run(path: Path, out: Path, scenarios: list[str]) -> list[str]:
    """Each scenario (``NAME`` or ``NAME=key=value;key=value``) in a fresh interpreter that imports
    canarm from ``path`` (a twin's site, or the checkout), outputs under ``out``; its stdout lines."""
    done = subprocess.run([sys.executable, "-I", "-c", RUNNER, str(path), str(out), *scenarios],
                          capture_output=True, text=True, cwd=out.parent, timeout=1800)
    if done.returncode != 0:
        raise RuntimeError(f"running {scenarios} from {path} failed:\n{done.stderr[-3000:]}")
    return done.stdout.splitlines()


if __name__ == "__main__":
    reason = why_not()
    if reason:
        sys.exit(f"no compiled twin: {reason}")
    print(build())
