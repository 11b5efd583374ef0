"""Reading a scenario: defaults ← YAML file (or mapping) ← ``--set`` overrides → a `Scenario`.

The steps, each driven by the schema's types (`canarm.scenario.schema`), none by a list of keys:

1. merge: the file and each override into the defaults; an unknown key is refused naming it
   and the known keys of its section;
2. normalize: what a user means but the types do not say: ``1e-4`` (a string in YAML 1.1) is
   a number, ``2.0`` is the integer 2, a single number is used for every joint (``per_joint``)
   or every parameter (``broadcast``), lists per joint have the arm's joint count, NaN and
   infinities are refused;
3. convert: msgspec checks every type and bound; its error is mapped back to the dotted key,
   the expected form (from the field's type, bounds or ``form``) and the value given;
4. relations between keys: the controller's own rules (SPR, bounds and δ, from
   `controller.adaptive`), the wire's torque range, the plant's stiffness, the bus capacity.

Every refusal is a `ScenarioError` of one line: ``key: expected FORM, got VALUE``.

One module on purpose, a little over 500 lines: the four steps above share the walk over the
schema and the key-naming of every message; the URDF checks live in `canarm.scenario.urdf`.
"""

from __future__ import annotations

import copy
import difflib
import math
import re
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import msgspec
import msgspec.inspect as mi
import yaml

from controller.adaptive import Adaptation, Gains, Violation
from dynamics.models import MODELS

from .errors import ScenarioError
from .schema import CHOICES, PARAMETERS, Scenario, to_plain


def _fail(key: str, expected: str, got: Any) -> ScenarioError:
    return ScenarioError(f"{key}: expected {expected}, got {got!r}")


# ---------------------------------------------------------------- the schema's types

@cache
def _root() -> mi.StructType:
    return mi.type_info(Scenario)  # type: ignore[return-value]


def _unwrap(t: Any, extra: dict | None = None) -> tuple[Any, dict]:
    """The type under its `Meta` wrappers (and under ``Optional``), with their loader hints."""
    extra = dict(extra or {})
    while True:
        if isinstance(t, mi.Metadata):
            extra = {**(t.extra or {}), **extra}  # the outer annotation wins
            t = t.type
        elif isinstance(t, mi.UnionType) and any(isinstance(x, mi.NoneType) for x in t.types):
            others = [x for x in t.types if not isinstance(x, mi.NoneType)]
            if len(others) != 1:
                return t, extra
            extra["optional"] = True
            t = others[0]
        else:
            return t, extra


def _fields(t: mi.StructType) -> dict[str, mi.Field]:
    return {f.encode_name: f for f in t.fields}


def key_tree(t: Any = None) -> dict[str, Any]:
    """Every key as nested dicts: a section maps to its keys, a value to its type info."""
    t = _root() if t is None else t
    out = {}
    for name, f in _fields(t).items():
        inner, _ = _unwrap(f.type)
        out[name] = key_tree(inner) if isinstance(inner, mi.StructType) else f.type
    return out


def describe(t: Any, extra: dict | None = None, n: int = 0, model: str = "") -> str:
    """The expected form of a value of type ``t``, as error messages and the key table say it."""
    t, extra = _unwrap(t, extra)
    if "form" in extra:
        return extra["form"].replace("{n}", str(n)).replace("{model}", model)
    if extra.get("per_joint"):
        return f"a list of {n} values (one per joint)"
    if isinstance(t, (mi.FloatType, mi.IntType)):
        integer = isinstance(t, mi.IntType)
        text = "an integer" if integer else "a number"

        def num(x: float) -> str:  # an integer's bound exactly, as a user would type it
            return str(int(x)) if integer else f"{x:g}"

        if t.ge is not None and t.le is not None:
            return f"{text} from {num(t.ge)} to {num(t.le)}"
        if t.gt is not None:
            text += f" > {num(t.gt)}"
        elif t.ge is not None:
            text += f" >= {num(t.ge)}"
        if t.le is not None:
            text += f" and <= {num(t.le)}" if (t.gt is not None or t.ge is not None) else f" <= {num(t.le)}"
        return text
    if isinstance(t, mi.StrType):
        return "a non-empty string" if t.min_length else "a string"
    if isinstance(t, mi.BoolType):
        return "true or false"
    if isinstance(t, mi.LiteralType):
        return "one of " + ", ".join(map(str, CHOICES.get(frozenset(t.values), t.values)))
    if isinstance(t, (mi.StructType, mi.DictType)):
        return "a mapping"
    if isinstance(t, (mi.VarTupleType, mi.ListType)):
        return "a list"
    return t.__class__.__name__.removesuffix("Type").lower()


# ---------------------------------------------------------------- plain data

@cache
def _defaults() -> dict[str, Any]:
    return to_plain(Scenario())


# ---------------------------------------------------------------- 1. merge

def _merge(base: dict, over: Mapping, t: mi.StructType, prefix: str) -> None:
    fields = _fields(t)
    for k, v in over.items():
        key = f"{prefix}{k}"
        if not isinstance(k, str) or k not in fields:
            raise ScenarioError(f"unknown key {key!r} (expected one of: {', '.join(fields)})")
        sub, extra = _unwrap(fields[k].type)
        if isinstance(sub, mi.StructType):
            if v is None and extra.get("optional"):  # an optional section given as null (plant.payload)
                base[k] = None
                continue
            if extra.get("broadcast") and not isinstance(v, dict):
                v = {p: v for p in _fields(sub)}
            if not isinstance(v, dict):
                raise _fail(key, "a mapping", v)
            if base.get(k) is None:  # an optional section whose default is null
                base[k] = {}
            _merge(base[k], v, sub, key + ".")
        elif isinstance(v, dict) and isinstance(base.get(k), dict):
            # a mapping of sections (drives: per group): an override merges into the group, as it
            # does into a section, instead of replacing every group the file gave
            base[k] = _merged(base[k], v)
        else:
            base[k] = v


# ---------------------------------------------------------------- 2. normalize

_SCIENTIFIC = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$")


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _normalize(v: Any, t: Any, key: str, arm: tuple[int, str]) -> Any:
    outer = t
    t, extra = _unwrap(t)
    if v is None and extra.get("optional"):
        return None
    n, model = arm
    if isinstance(t, mi.StructType):
        if extra.get("broadcast") and not isinstance(v, dict):
            v = {p: v for p in _fields(t)}
        if not isinstance(v, dict):
            return v  # convert names the form
        fields = _fields(t)
        for k in v:
            if k not in fields:
                if "form" in extra and extra.get("unknown") != "key":
                    raise _fail(key, describe(outer, n=n, model=model), v)
                raise ScenarioError(f"unknown key {_join(key, str(k))!r} (expected one of: {', '.join(fields)})")
        return {k: _normalize(x, fields[k].type, _join(key, k), arm) for k, x in v.items()}
    if isinstance(t, (mi.VarTupleType, mi.ListType)):
        if extra.get("per_joint") and not isinstance(v, list):
            v = _Broadcast([v] * n)  # one value for every joint: an error names the key, not [0]
        if not isinstance(v, list):
            return v
        if (extra.get("per_joint") or extra.get("joints")) and len(v) != n:
            raise _fail(key, describe(outer, n=n, model=model), v)
        items = [_normalize(x, t.item_type, f"{key}[{i}]", arm) for i, x in enumerate(v)]
        return _Broadcast(items) if isinstance(v, _Broadcast) else items
    if isinstance(t, mi.DictType) and isinstance(v, dict):
        if isinstance(t.key_type, mi.StrType):  # YAML reads node ids as ints
            v = {str(k) if isinstance(k, int) and not isinstance(k, bool) else k: x for k, x in v.items()}
        under = extra.get("defaults_entry")
        if under is not None and isinstance(v.get(under), dict):
            v = {k: x if k == under or not isinstance(x, dict) else _merged(v[under], x) for k, x in v.items()}
        out = {k: _normalize(x, t.value_type, _join(key, str(k)), arm) for k, x in v.items()}
        item, _ = _unwrap(t.value_type)
        if isinstance(item, mi.StructType):  # msgspec names an entry's key `[...]`: check each here
            for k, x in out.items():
                _convert_as(x, item.cls, t.value_type, _join(key, str(k)), arm)
        return out
    if isinstance(t, mi.TupleType):
        if isinstance(v, list) and len(v) == len(t.item_types):
            return [_normalize(x, it, f"{key}[{i}]", arm) for i, (x, it) in enumerate(zip(v, t.item_types))]
        return v
    if isinstance(t, (mi.FloatType, mi.IntType)):
        if isinstance(v, str) and _SCIENTIFIC.match(v):
            v = float(v)  # YAML 1.1 reads 1e-4 (no dot) as a string; a user means the number
        if isinstance(v, float):
            if not math.isfinite(v):
                raise _fail(key, describe(outer, n=n, model=model), v)
            if isinstance(t, mi.IntType) and v.is_integer():
                v = int(v)
    return v


class _Broadcast(list):
    """A per-joint list made from the single value a user gave for every joint: a failure in
    it is named by the key the user wrote (``controller.kp``), not by an index they did not."""


def _merged(under: dict, over: dict) -> dict:
    """``over`` on top of ``under``, nested mappings merged key by key."""
    out = dict(under)
    for k, x in over.items():
        out[k] = _merged(out[k], x) if isinstance(x, dict) and isinstance(out.get(k), dict) else x
    return out


def _fit_defaults(s: dict, defaults: dict, t: mi.StructType, n: int) -> None:
    """Per-joint keys left at their (two-joint) defaults take one value per joint of this arm:
    the default's first value broadcast (node ids: 1..n; sines: none)."""
    for name, f in _fields(t).items():
        sub, extra = _unwrap(f.type)
        if name not in s or name not in defaults:
            continue
        if isinstance(sub, mi.StructType) and isinstance(s[name], dict) and isinstance(defaults[name], dict):
            _fit_defaults(s[name], defaults[name], sub, n)
        elif (extra.get("per_joint") or extra.get("joints")) and s[name] == defaults[name] \
                and isinstance(s[name], list) and len(s[name]) != n:
            if name == "nodes":
                s[name] = list(range(1, n + 1))
            else:
                s[name] = [s[name][0] if s[name] else None] * n


def _buses(s: dict) -> None:
    """With ``bus.buses``, ``bus.nodes`` is their nodes in order (given as well, it must agree)."""
    b = s["bus"]
    buses = b.get("buses") or []
    if not buses or not isinstance(buses, list) or not all(isinstance(x, dict) and isinstance(x.get("nodes"), list)
                                                          for x in buses):
        return  # convert names whatever is malformed
    nodes = [n for x in buses for n in x["nodes"]]
    if b["nodes"] != _defaults()["bus"]["nodes"] and b["nodes"] != list(range(1, len(b["nodes"]) + 1)) \
            and b["nodes"] != nodes:
        raise _fail("bus.nodes", f"the nodes of bus.buses in order ({nodes}) or no bus.nodes", b["nodes"])
    b["nodes"] = nodes


# ---------------------------------------------------------------- 3. convert

_AT = re.compile(r"^(?P<what>.*?)(?: - at `\$(?P<path>[^`]*)`)?$")
_PART = re.compile(r"\.([^.\[]+)|\[(\d+)\]")


def _at(path: str, t: Any, data: Any) -> tuple[Any, Any]:
    """The type and the value at a msgspec error path (``.controller.kp[0]``)."""
    for name, index in _PART.findall(path):
        t, _ = _unwrap(t)
        if name and isinstance(t, mi.DictType):  # a mapping's entry (drives.default)
            t = t.value_type
            data = data.get(name) if isinstance(data, dict) else None
        elif name:
            t = _fields(t)[name].type
            data = data.get(name) if isinstance(data, dict) else None
        else:
            i = int(index)
            t = t.item_types[i] if isinstance(t, mi.TupleType) else t.item_type
            data = data[i] if isinstance(data, list) and i < len(data) else None
    return t, data


def _convert(data: dict, arm: tuple[int, str]) -> Scenario:
    return _convert_as(data, Scenario, _root(), "", arm)


def _convert_as(data: Any, cls: type, root: Any, prefix: str, arm: tuple[int, str]) -> Any:
    try:
        return msgspec.convert(data, cls)
    except msgspec.ValidationError as exc:
        m = _AT.match(str(exc))
        assert m is not None  # the pattern matches any string
        path = m.group("path") or ""
        t, value = _at(path, root, data)
        where = prefix + path if prefix else path.lstrip(".")
        parent = _at(path.rsplit("[", 1)[0], root, data)[1] if path.endswith("]") else None
        if isinstance(parent, _Broadcast):  # the one value given for every joint
            form = f"{describe(t, n=arm[0], model=arm[1])} (a single value: every joint)"
            raise _fail(where.rsplit("[", 1)[0], form, value) from None
        unknown = re.match(r"Object contains unknown field `(.*)`", m.group("what"))
        if unknown:  # normalize refuses these first; kept so that no message is msgspec's own
            raise ScenarioError(f"unknown key {_join(where, unknown.group(1))!r}") from None
        raise _fail(where, describe(t, n=arm[0], model=arm[1]), value) from None


# ---------------------------------------------------------------- 4. relations between keys

def _controller_rules(s: Scenario, data: dict) -> None:
    """The controller's own checks (`Gains.spr_violation`, `Adaptation.violation`), each
    failure named by its scenario key."""
    c = s.controller
    v = Gains(c.kp, c.kv, c.alpha).spr_violation()
    if v is None and s.arm.model == "urdf":
        from . import urdf

        return urdf.check(s)
    if v is None:
        model = _model(s)
        names = model.parameter_names
        lo_hi = c.bounds.of(names)
        v = Adaptation(gamma=c.gamma.of(names), low=tuple(b[0] for b in lo_hi), high=tuple(b[1] for b in lo_hi),
                       delta=c.delta).violation(model, c.initial.of(names))
    if v is not None:
        raise _controller_error(v, data)


def _controller_error(v: Violation, data: dict) -> ScenarioError:
    c = data["controller"]
    p, vals = v.parameter, v.values
    if v.rule == "kp":
        return ScenarioError(f"controller.kp[{v.index}]: SPR condition (18) needs kp > 0, got {vals[0]:g}")
    if v.rule == "alpha":
        return ScenarioError(f"controller.alpha[{v.index}]: SPR condition (18) needs 0 < alpha < kv, "
                             f"got alpha = {vals[0]:g}, kv = {vals[1]:g}")
    if v.rule == "bounds_order":
        return _fail(f"controller.bounds.{p}", "[low, high] with low < high", c["bounds"][p])
    if v.rule == "initial":
        return ScenarioError(f"controller.initial.{p}: {vals[0]:g} lies outside controller.bounds.{p} "
                             f"[{vals[1]:g}, {vals[2]:g}]")
    if v.rule == "low_delta":
        return ScenarioError(f"controller.bounds.{p}: low - delta must be > 0 to keep M^ invertible, "
                             f"got {vals[0]:g} - {vals[1]:g}")
    if v.rule == "gamma":
        return _fail(f"controller.gamma.{p}", "a number > 0", c["gamma"][p])
    if v.rule == "delta":
        return _fail("controller.delta", "a number > 0", c["delta"])
    return ScenarioError(f"controller: {v.message}")  # lengths: the per-joint lists make this unreachable


def _model(s: Scenario) -> Any:
    a = s.arm
    return MODELS[a.model](l1_m=a.l1_m, l2_m=a.l2_m, g_mps2=a.g_mps2)


def _cross_checks(s: Scenario, data: dict) -> None:
    """Relations between keys, each named in its message."""
    nodes = s.bus.nodes
    if len(set(nodes)) != len(nodes):
        raise _fail("bus.nodes", "distinct node ids", data["bus"]["nodes"])
    for j, lim in enumerate(s.drive.position_limits_rad):
        if lim is not None and not lim[0] < lim[1]:
            raise _fail(f"drive.position_limits_rad[{j}]", "[low, high] with low < high",
                        data["drive"]["position_limits_rad"][j])
    for i, f in enumerate(s.faults):
        k = f"faults[{i}]"
        if f.kind == "reset" and not f.nodes:
            raise _fail(f"{k}.nodes", "the node ids of the drives that reset themselves", f.nodes)
        if f.kind == "reset" and f.from_ == "controller":
            raise _fail(f"{k}.from", "drive (a drive resets itself)", f.from_)
        if f.kind in ("cut", "bus_off") and f.t_end_s is None:
            raise _fail(f"{k}.t_end_s", f"the end of the {f.kind} interval", None)
        if f.t_end_s is not None and f.t_end_s <= f.t_start_s:
            raise _fail(f"{k}.t_end_s", f"a time after t_start_s = {f.t_start_s:g}", f.t_end_s)
    if s.arm.model != "urdf":
        for i, e in enumerate(s.plant.events):
            if e.parameter not in PARAMETERS:
                raise _fail(f"plant.events[{i}].parameter", "one of " + ", ".join(PARAMETERS), e.parameter)
            if not isinstance(e.value, (int, float)) or e.value < 0:
                raise _fail(f"plant.events[{i}].value", "a number >= 0", to_plain(e.value))
    _controller_rules(s, data)
    d = s.drive
    if d.max_torque_Nm > d.rated_torque_Nm * 32.767:
        raise ScenarioError(
            f"drive.max_torque_Nm: {d.max_torque_Nm:g} Nm does not fit the i16 per-mille target torque "
            f"of a {d.rated_torque_Nm:g} Nm rated drive (max {d.rated_torque_Nm * 32.767:g} Nm)"
        )
    _check_plant_stiffness(s)
    import can  # python-can's list of interfaces; imported here, as it costs a third of `validate`

    b = s.bus
    if b.interface not in can.interfaces.VALID_INTERFACES:
        raise ScenarioError(f"bus.interface: unknown python-can interface {b.interface!r} "
                            f"(known: {', '.join(sorted(can.interfaces.VALID_INTERFACES))})")
    from protocol.busload import load_for_cycle

    if b.buses:
        from .capacity import capacity_violation

        problem = capacity_violation(s)
        if problem is not None:
            raise ScenarioError(f"bus.buses: {problem}")
    load = 0.0 if b.buses else load_for_cycle(len(b.nodes), s.timing.rate_hz, b.tpdo2_every, b.bitrate)
    if load > 100.0:
        raise ScenarioError(
            f"timing.rate_hz: {s.timing.rate_hz:g} Hz with {len(b.nodes)} drives needs {load:.0f} % of a "
            f"{b.bitrate:g} bit/s bus (worst-case stuffing); lower the rate or raise bus.bitrate"
        )
    if s.trajectory.kind == "sines" and not any(s.trajectory.sines):
        raise ScenarioError("trajectory.sines: kind 'sines' needs at least one term")
    if s.trajectory.kind == "fourier":
        for j, f in enumerate(s.trajectory.fourier):
            if len(f.a) != len(f.b):
                raise _fail(f"trajectory.fourier[{j}]", "as many b as a coefficients", to_plain(f))
        if not any(x for f in s.trajectory.fourier for x in (*f.a, *f.b)):
            raise ScenarioError("trajectory.fourier: kind 'fourier' needs a nonzero coefficient")
    from protocol.od import DriveDefaults

    from .drives import DrivesError, check

    try:
        DriveDefaults.from_scenario(s.drive, s.timing.rate_hz, b.tpdo2_every)  # the drive's dictionary defaults
        check(s)
    except (DrivesError, ValueError) as exc:
        raise ScenarioError(str(exc)) from None


def _check_plant_stiffness(s: Scenario) -> None:
    """The regularized Coulomb term k tanh(qd / w_s) is stiff near zero velocity: its
    eigenvalue is about k lambda_max(M^-1) / w_s.  RK4 is stable for h lambda < 2.78 on the
    real axis; refuse a substep beyond 2 / lambda rather than integrate chatter."""
    import numpy as np

    p = s.plant
    if s.arm.model == "urdf":
        from . import urdf

        return urdf.check_stiffness(s)
    model = _model(s)
    masses = [getattr(p, name) for name in model.parameter_names]
    worst = 0.0
    for angle in np.linspace(0.0, np.pi, 13):  # M depends on the relative joint angles only
        q = [0.0] + [float(angle)] * (model.n_joints - 1)
        worst = max(worst, float(np.max(np.linalg.eigvalsh(np.linalg.inv(np.array(model.mass_matrix(masses, q)))))))
    k_max = max([getattr(p, name) for name in model.parameter_names if name.startswith("k")] + [0.0])
    lam = k_max * worst / p.coulomb_smoothing_radps
    if lam > 0 and p.max_substep_s * lam > 2.0:
        raise ScenarioError(
            f"plant.max_substep_s: {p.max_substep_s:g} s is too long a substep for coulomb_smoothing_radps = "
            f"{p.coulomb_smoothing_radps:g} (stiffness {lam:.0f} 1/s): RK4 would chatter; use <= {2.0 / lam:.2g} s"
        )


# ---------------------------------------------------------------- files and overrides

def parse_override(text: str) -> tuple[str, Any]:
    """``section.key=value`` with a YAML-typed value."""
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise ScenarioError(f"--set {text!r}: expected section.key=value")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        raise ScenarioError(f"--set {key}: value {raw!r} is not valid YAML ({exc.__class__.__name__})") from None
    return key.strip(), value


def _nest(key: str, value: Any) -> dict:
    out: Any = value
    for part in reversed(key.split(".")):
        out = {part: out}
    return out


def _scenario_dirs() -> list[Path]:
    """Where named scenarios live: the installed ``canarm.scenarios``, else the source tree."""
    dirs = []
    try:
        dirs.append(Path(str(resources.files("canarm.scenarios"))))
    except ModuleNotFoundError:  # running from a checkout that is not installed
        pass
    dirs.append(Path(__file__).resolve().parents[2] / "scenarios")
    return dirs


def resolve_path(name: str | Path) -> Path:
    """A scenario path, or the name of a packaged one (``paper``, ``payload``, ``faults/x``)."""
    p = Path(name)
    if p.is_file():
        return p
    stem = str(name).removesuffix(".yaml")
    for d in _scenario_dirs():
        if (d / f"{stem}.yaml").is_file():
            return d / f"{stem}.yaml"
    close = difflib.get_close_matches(stem, packaged(), n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise ScenarioError(f"scenario {str(name)!r}: no such file, and no packaged scenario of that name "
                        f"(canarm scenarios lists them{hint})")


def packaged() -> list[str]:
    """The names of the packaged scenarios (``canarm scenarios``), sorted."""
    names: set[str] = set()
    for d in _scenario_dirs():
        names |= {p.relative_to(d).with_suffix("").as_posix() for p in d.rglob("*.yaml")}
    return sorted(names)


def _read(source: str | Path) -> dict:
    path = resolve_path(source)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise ScenarioError(f"scenario {path}: not valid YAML{where}") from None
    except OSError as exc:
        raise ScenarioError(f"scenario {path}: cannot read ({exc.strerror})") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ScenarioError(f"scenario {path}: expected a mapping of sections, got {type(data).__name__}")
    data.setdefault("name", path.stem)
    return data


def load(source: str | Path | Mapping | Scenario | None = None,
         overrides: list[str] | tuple[str, ...] = ()) -> Scenario:
    """Defaults ← scenario file (or mapping, or `Scenario`) ← ``--set`` overrides, validated."""
    s = copy.deepcopy(_defaults())
    if source is None:
        source = "paper"
    if isinstance(source, Scenario):
        data: Any = source.to_dict()
    elif isinstance(source, Mapping):
        data = copy.deepcopy(dict(source))
    else:
        data = _read(source)
    base = resolve_path(source).parent if isinstance(source, (str, Path)) else None
    root = _root()
    _merge(s, data, root, "")
    for text in overrides:
        key, value = parse_override(text)
        _merge(s, _nest(key, value), root, "")
    model = s["arm"]["model"]
    if model not in MODELS and model != "urdf":
        raise _fail("arm.model", "one of " + ", ".join((*MODELS, "urdf")), model)
    if model == "urdf":
        from . import urdf

        arm = (urdf.joint_count(s["arm"], base, _scenario_dirs()), model)
    else:
        arm = (MODELS[model].n_joints, model)
    _fit_defaults(s, _defaults(), root, arm[0])
    _buses(s)
    s = _normalize(s, root, "", arm)
    scenario = _convert(s, arm)
    _cross_checks(scenario, s)
    events = tuple(sorted(scenario.plant.events, key=lambda e: e.t_s))
    if events != scenario.plant.events:
        scenario = msgspec.structs.replace(
            scenario, plant=msgspec.structs.replace(scenario.plant, events=events))
    return scenario


def get(s: Scenario | Mapping, key: str) -> Any:
    """The value of a dotted key (``controller.kp``, ``faults``), in a `Scenario` or its `to_dict`."""
    node: Any = s
    for part in key.split("."):
        if isinstance(node, Mapping):
            node = node[part]
        else:
            fields = {f.encode_name: f.name for f in msgspec.structs.fields(node)}
            if part not in fields:
                raise KeyError(key)
            node = getattr(node, fields[part])
    return node
