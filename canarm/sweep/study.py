"""A study (YAML): a base scenario and the axes to vary, by the same dotted keys as
``--set``, read and checked into a `Study`::

    name: gamma-tuning
    base: paper                    # scenario path (relative to the study) or packaged name
    seed: 1                        # study seed: every point's run seed derives from it
    set: {timing.duration_s: 15}   # fixed overrides
    grid:                          # the product of these is swept (last key fastest)
      controller.gamma: {start: 3, stop: 300, num: 9, log: true}
      plant.torque_noise_Nm: [0, 0.5, 1, 2]
    random:                        # drawn afresh for each Monte-Carlo sample
      plant.m2: {distribution: uniform, low: 1, high: 6}
    samples: 20                    # Monte-Carlo samples per grid point
    convergence: {tolerance_percent: 10, tolerance_abs: 0, min_hold_s: 1}
    engine: local                  # or {workers: N} or {cluster: ADDRESS}: how fast, never what
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import yaml

from dynamics.models import MODELS

from .. import scenario as scn
from ..scenario import ScenarioError
from .axes import Distribution, check_key, distribution, expect_keys, expect_number, grid_values, set_key
from .hashing import canonical

STUDY_KEYS = ("name", "base", "seed", "set", "grid", "random", "samples", "convergence", "engine")


@dataclass(frozen=True)
class Convergence:
    """The tolerance band: |estimate - true| <= max(tolerance_abs, tolerance_percent % of |true|),
    entered for good at least ``min_hold_s`` before the end of the run."""

    tolerance_percent: float = 5.0
    tolerance_abs: float = 0.0
    min_hold_s: float = 1.0

    def text(self) -> str:
        band = f"±{self.tolerance_percent:g} % of the true value"
        if self.tolerance_abs:
            band = f"±max({self.tolerance_abs:g}, {self.tolerance_percent:g} % of the true value)"
        return f"{band}, held to the end and for at least {self.min_hold_s:g} s"


@dataclass(frozen=True)
class Study:
    name: str
    source: str
    base: dict                       # the base scenario with `set` applied, validated
    seed: int
    fixed: dict[str, Any]            # `set`, dotted key -> value
    grid: dict[str, list]            # in file order; the last key varies fastest
    random: dict[str, Distribution]
    samples: int
    convergence: Convergence
    cluster: str | None = None
    workers: int | None = None
    names: tuple[str, ...] = ()      # the model's parameters (results columns)
    n_joints: int = 0

    @property
    def axes(self) -> list[str]:
        return [*self.grid, *self.random]

    @property
    def seed_fixed(self) -> bool:
        """True when the study sets the run seed itself (in `set` or as an axis)."""
        return "seed" in self.fixed or "seed" in self.grid or "seed" in self.random

    @property
    def size(self) -> int:
        return math.prod(len(v) for v in self.grid.values()) * self.samples

    def normalized(self) -> dict[str, Any]:
        """What the results depend on (not the engine): hashed into the fingerprint."""
        return {
            "base": self.base,
            "seed": self.seed,
            "set": self.fixed,
            "grid": [[k, v] for k, v in self.grid.items()],
            "random": [[k, {"distribution": d.kind, **d.args}] for k, d in self.random.items()],
            "samples": self.samples,
            "convergence": vars(self.convergence),
        }

    @property
    def fingerprint(self) -> str:
        return hashlib.sha256(canonical(self.normalized()).encode()).hexdigest()


def _fixed_overrides(value: Any) -> dict[str, Any]:
    if value is None:
        return {}
    if isinstance(value, list):  # the --set form: ["controller.kp=[50,50]", ...]
        out = {}
        for text in value:
            if not isinstance(text, str):
                raise ScenarioError(f"set: expected a mapping of dotted keys, or a list of 'key=value', got {text!r}")
            k, v = scn.parse_override(text)
            out[k] = v
        value = out
    if not isinstance(value, dict):
        raise ScenarioError(f"set: expected a mapping of dotted keys to values, got {value!r}")
    return {check_key("set", k): v for k, v in value.items()}


def _engine(value: Any) -> tuple[str | None, int | None]:
    if value is None or value == "local":
        return None, None
    if not isinstance(value, dict) or not set(value) <= {"cluster", "workers"}:
        raise ScenarioError(f"engine: expected 'local' or {{cluster: ADDRESS}} or {{workers: N}}, got {value!r}")
    cluster, workers = value.get("cluster"), value.get("workers")
    if cluster is not None and (not isinstance(cluster, str) or not cluster):
        raise ScenarioError(f"engine.cluster: expected a scheduler address such as tcp://host:8786, got {cluster!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ScenarioError(f"engine.workers: expected an integer >= 1, got {workers!r}")
    return cluster, workers


def _convergence(value: Any) -> Convergence:
    if value is None:
        return Convergence()
    if not isinstance(value, dict):
        raise ScenarioError(f"convergence: expected {{tolerance_percent, tolerance_abs, min_hold_s}}, got {value!r}")
    expect_keys("convergence", value, (), ("tolerance_percent", "tolerance_abs", "min_hold_s"))
    c = Convergence(**{k: float(expect_number(f"convergence.{k}", v, "a number >= 0")) for k, v in value.items()})
    for k, v in vars(c).items():
        if v < 0:
            raise ScenarioError(f"convergence.{k}: expected a number >= 0, got {v!r}")
    if c.tolerance_percent == 0 and c.tolerance_abs == 0:
        raise ScenarioError("convergence: tolerance_percent and tolerance_abs are both 0 (an empty band)")
    return c


def _resolve_base(base: Any, study_dir: Path | None) -> str | Path:
    if not isinstance(base, str) or not base:
        raise ScenarioError(f"base: expected a scenario path or packaged scenario name, got {base!r}")
    if study_dir is not None and (study_dir / base).is_file():
        return study_dir / base
    return base


def load_study(source: str | Path | Mapping) -> Study:
    """Read and check a study; every mistake is a `ScenarioError` of one line."""
    if isinstance(source, Mapping):
        data: Any = dict(source)
        study_dir, label = None, "<mapping>"
    else:
        path = Path(source)
        label, study_dir = str(path), path.parent
        try:
            data = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            raise ScenarioError(f"study {path}: not valid YAML{f' at line {mark.line + 1}' if mark else ''}") from None
        except OSError as exc:
            raise ScenarioError(f"study {path}: cannot read ({exc.strerror})") from None
        if not isinstance(data, dict):
            raise ScenarioError(f"study {path}: expected a mapping with keys {', '.join(STUDY_KEYS)}")
        data.setdefault("name", path.stem)
    unknown = [k for k in data if k not in STUDY_KEYS]
    if unknown:
        raise ScenarioError(f"study: unknown key {unknown[0]!r} (expected one of: {', '.join(STUDY_KEYS)})")
    if "base" not in data:
        raise ScenarioError("study: missing key 'base' (the scenario path or packaged name to start from)")
    name = data.get("name", "study")
    if not isinstance(name, str) or not name or "/" in name:
        raise ScenarioError(f"name: expected a non-empty string without '/', got {name!r}")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise ScenarioError(f"seed: expected an integer in 0 .. 2^63 - 1, got {seed!r}")
    fixed = _fixed_overrides(data.get("set"))
    grid_spec, random_spec = data.get("grid") or {}, data.get("random") or {}
    for section, spec in (("grid", grid_spec), ("random", random_spec)):
        if not isinstance(spec, dict):
            raise ScenarioError(f"{section}: expected a mapping of dotted scenario keys, got {spec!r}")
    grid = {check_key("grid", k): grid_values(k, v) for k, v in grid_spec.items()}
    random = {check_key("random", k): distribution(k, v) for k, v in random_spec.items()}
    for key in (*grid, *random):
        if key.split(".")[:2] == ["arm", "model"] or key == "arm":
            raise ScenarioError(f"{key}: arm.model cannot be swept (the results columns are one model's parameters)")
    for a, b, ka, kb in (("set", "grid", fixed, grid), ("set", "random", fixed, random), ("grid", "random", grid, random)):
        for key in ka:
            clash = [k for k in kb if k == key or k.startswith(key + ".") or key.startswith(k + ".")]
            if clash:
                raise ScenarioError(f"{key}: given in both {a} and {b} (as {clash[0]!r}); keep one")
    samples = data.get("samples")
    if samples is None:
        if random:
            raise ScenarioError("samples: a study with random axes needs samples (the number of Monte-Carlo points)")
        samples = 1
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ScenarioError(f"samples: expected an integer >= 1, got {samples!r}")
    base_source = _resolve_base(data["base"], study_dir)
    try:
        base = scn.load(base_source, []).to_dict()  # sweeps set dotted keys on the plain data
        for key, value in fixed.items():
            set_key(base, key, value)
        base = scn.load(base, []).to_dict()
    except ScenarioError as exc:
        raise ScenarioError(f"study {label}: the base scenario with `set` applied is not valid: {exc}") from None
    cluster, workers = _engine(data.get("engine"))
    if base["arm"]["model"] == "urdf":  # the parameters a URDF arm's controller adapts: from its set-up
        from ..run.setup import build

        model = build(scn.load(base, [])).model
    else:
        model = MODELS[base["arm"]["model"]]
    return Study(name=name, source=label, base=base, seed=seed, fixed=fixed, grid=grid, random=random,
                 samples=samples, convergence=_convergence(data.get("convergence")), cluster=cluster,
                 workers=workers, names=tuple(model.parameter_names), n_joints=model.n_joints)
