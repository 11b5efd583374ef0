"""The schema for people and editors: JSON Schema (``canarm schema``) and the docs' key
table (``canarm schema --markdown``, ``python -m canarm.scenario.table``), both generated from
`canarm.scenario.schema` so that neither can drift from what the loader accepts."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any

import msgspec
import msgspec.inspect as mi

from dynamics.models import MODELS

from ..usage import EXIT_OK, UsageError
from .loader import _fields, _root, _unwrap, describe
from .schema import Scenario, to_plain

SCHEMA_ID = "https://canarm.invalid/scenario.schema.json"  # a name only: the file is written locally

BEGIN = ("<!-- scenario-keys:begin (generated from canarm/scenario/schema.py by `python -m canarm.scenario.table`; "
         "do not edit) -->")
END = "<!-- scenario-keys:end -->"


def json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a scenario file, as an editor's YAML language server
    reads it: what msgspec derives from the types, plus the loader's shorthands (one number
    for every joint or every parameter) so that the editor accepts what ``canarm`` accepts."""
    schema = msgspec.json.schema(Scenario)
    defs = schema["$defs"]

    def visit(t: mi.StructType) -> None:
        props = defs[t.cls.__name__]["properties"]
        for name, f in _fields(t).items():
            inner, extra = _unwrap(f.type)
            p = props[name]
            if extra.get("per_joint"):
                item = {k: v for k, v in p.items() if k not in ("description", "default")}
                props[name] = _alternatives(p, [item["items"], item],
                                            "one value per joint, or a single one for every joint")
            elif extra.get("broadcast"):
                ref = {"$ref": p["$ref"]}
                first = next(iter(_fields(inner)))
                one = {k: v for k, v in defs[inner.cls.__name__]["properties"][first].items() if k != "default"}
                props[name] = _alternatives(p, [one, ref],
                                            "one value per parameter, or a single one for every parameter")
            for sub, _ in _structs(inner):
                if sub.cls.__name__ not in seen:
                    seen.add(sub.cls.__name__)
                    visit(sub)

    seen = {"Scenario"}
    visit(_root())
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "$id": SCHEMA_ID,
            "title": "canarm scenario", **schema}


def _alternatives(p: dict, options: list[dict], note: str) -> dict:
    out = {"description": f"{p.get('description', '')} ({note})".strip(), "anyOf": options}
    if "default" in p:
        out["default"] = p["default"]
    return out


def _structs(t: Any, path: str = "") -> list[tuple[mi.StructType, str]]:
    """The Struct types inside ``t`` (through lists and unions), each with its key suffix."""
    t, _ = _unwrap(t)
    if isinstance(t, mi.StructType):
        return [(t, path)]
    if isinstance(t, (mi.VarTupleType, mi.ListType)):
        return _structs(t.item_type, path + "[]")
    if isinstance(t, mi.UnionType):
        return [s for x in t.types for s in _structs(x, path)]
    if isinstance(t, mi.DictType):
        return _structs(t.value_type, path + ".<group>")
    return []


# ---------------------------------------------------------------- the docs' key table (docs/scenarios.md)

def _text(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, list):
        return "[" + ", ".join(_text(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_text(x)}" for k, x in v.items()) + "}"
    return str(v)


def _cell(text: str) -> str:
    """A table cell that renders as ``text`` reads: ``|`` escaped; outside code spans a ``<`` that
    starts a tag (``<p>`` would be HTML), and ``{`` and ``}`` (Markdown's attr_list takes a
    cell's ``{channel, nodes_}`` as the cell's HTML attributes, and the text is lost)."""
    parts = text.replace("|", "\\|").split("`")
    return "`".join(s if i % 2 else re.sub(r"[{}]", lambda m: "\\" + m.group(0),
                                           re.sub(r"<(?=[A-Za-z/!])", "&lt;", s)) for i, s in enumerate(parts))


def rows() -> list[tuple[str, str, str, str]]:
    """The key table's rows as plain text (key, default, form, meaning): what each cell of the
    rendered table reads (code spans' backticks aside)."""
    model = "two_link"
    return _rows(_root(), "", to_plain(Scenario()), MODELS[model].n_joints, model)


def _description(f: mi.Field) -> str:
    return (f.type.extra_json_schema or {}).get("description", "") if isinstance(f.type, mi.Metadata) else ""


def _rows(t: mi.StructType, prefix: str, defaults: Any, n: int, model: str) -> list[tuple[str, str, str, str]]:
    rows = []
    for name, f in _fields(t).items():
        key = f"{prefix}{name}"
        inner, extra = _unwrap(f.type)
        desc = _description(f)
        value = defaults.get(name) if isinstance(defaults, dict) else None
        if isinstance(inner, mi.StructType) and prefix == "":
            rows += _rows(inner, key + ".", value, n, model)
            continue
        if isinstance(inner, mi.StructType) and not extra.get("optional"):  # per parameter: one row for all
            sub = _fields(inner)
            form = describe(next(iter(sub.values())).type, n=n, model=model)
            if extra.get("broadcast"):
                form += "; a single number: every parameter"
            values = list(value.values())
            shown = _text(values[0]) if all(v == values[0] for v in values) else ", ".join(
                f"{k} {_text(v)}" for k, v in value.items())
            rows.append((f"{key}.<p>", shown, form, f"{desc}; <p> is one of {', '.join(sub)}"))
            continue
        form = describe(f.type, n=n, model=model)
        if extra.get("optional"):
            form += " or null"
        if extra.get("per_joint"):
            form += "; a single value: every joint"
        shown = extra.get("default_text") or ("required" if f.required else _text(value))
        rows.append((key, shown, form, desc))
        for s, suffix in _structs(inner):
            for sub_name, sf in _fields(s).items():
                default = "required" if sf.required else _text(to_plain(sf.default))
                sform = describe(sf.type, n=n, model=model)
                if _unwrap(sf.type)[1].get("optional"):
                    sform += " or null"
                rows.append((f"{key}{suffix}.{sub_name}", default, sform, _description(sf)))
    return rows


def markdown_table() -> str:
    """The Scenarios page's table of every scenario key: default, expected form, meaning."""
    lines = ["| key | default | form | meaning |", "|---|---|---|---|"]
    for key, default, form, desc in rows():
        lines.append(f"| `{key}` | {_cell(default)} | {_cell(form)} | {_cell(desc)} |")
    return "\n".join(lines)


def readme_with_table(text: str) -> str:
    """``text`` with the block between the markers replaced by the current table."""
    pattern = re.compile(re.escape(BEGIN) + r".*?" + re.escape(END), re.S)
    if not pattern.search(text):
        raise ValueError("no scenario-keys markers")
    return pattern.sub(lambda _m: f"{BEGIN}\n{markdown_table()}\n{END}", text, count=1)


def command(out: str | None, *, markdown: bool = False) -> int:
    """``canarm schema [--out FILE] [--markdown]``: the JSON Schema (or the key table) on stdout
    or in a file."""
    text = markdown_table() + "\n" if markdown else json.dumps(json_schema(), indent=2, ensure_ascii=False) + "\n"
    if out in (None, "-"):
        sys.stdout.write(text)
        return EXIT_OK
    try:
        Path(out).write_text(text)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write ({exc.strerror})") from None
    print(f"wrote {out}")
    return EXIT_OK
