"""``python -m canarm.cliref [PAGE]``: rewrite the command-line reference (the block between the
``cli-reference`` markers of ``docs/cli.md``) from the argparse parsers ``canarm`` itself uses;
``--check`` only says whether it is current (exit 1 if not).  Run it from the repository's root.

Generated from `canarm.cli.make_parser`, so a flag added to any command (the sweep's and the
EDS's parsers included, which their rooms define) shows up here or fails the staleness test."""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

BEGIN = "<!-- cli-reference:begin (generated from canarm/cli.py by `python -m canarm.cliref`; do not edit) -->"
END = "<!-- cli-reference:end -->"


def _cell(text: str) -> str:
    """One line of a table cell: ``|`` escaped, and a ``<`` that starts a tag outside code spans (not HTML)."""
    parts = " ".join(text.split()).replace("|", "\\|").split("`")
    return "`".join(s if i % 2 else re.sub(r"<(?=[A-Za-z/!])", "&lt;", s) for i, s in enumerate(parts))


def _argument(a: argparse.Action) -> str:
    if not a.option_strings:  # a positional
        name = a.metavar or a.dest
        return f"`{name}`" if a.nargs not in ("?", "*") else f"`[{name}]`"
    value = "" if a.nargs == 0 else " " + (a.metavar or a.dest.upper())
    return ", ".join(f"`{o}{value}`" for o in a.option_strings)


def _help(a: argparse.Action) -> str:
    text = (a.help or "") % {"default": a.default, "prog": "canarm"} if a.help else ""
    if a.choices and not isinstance(a, argparse._SubParsersAction):
        text += f" (one of {', '.join(map(str, a.choices))})"
    return _cell(text)


def _subcommands(parser: argparse.ArgumentParser) -> list[tuple[str, str, argparse.ArgumentParser]]:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {c.dest: c.help or "" for c in sub._choices_actions}
    return [(name, helps.get(name, ""), p) for name, p in sub.choices.items()]


def markdown() -> str:
    """One section per ``canarm`` command, in ``canarm --help`` order: what it does, a synopsis,
    and a table of its arguments with their help text."""
    from .cli import make_parser

    parser = make_parser()
    commands = _subcommands(parser)
    out = ["| command | what it does |", "|---|---|"]
    out += [f"| [`canarm {name}`](#canarm-{name}) | {_cell(h)} |" for name, h, _p in commands]
    for name, h, p in commands:
        actions = [a for a in p._actions if a.help != argparse.SUPPRESS and not isinstance(a, argparse._HelpAction)]
        positionals = " ".join(_argument(a).strip("`") for a in actions if not a.option_strings)
        out += ["", f"## `canarm {name}`", "", _cell(p.description or h[:1].upper() + h[1:]) + ".", "",
                "```text", f"canarm {name}{' ' + positionals if positionals else ''} [options]", "```", "",
                "| argument | meaning |", "|---|---|"]
        out += [f"| {_argument(a)} | {_help(a)} |" for a in actions]
    return "\n".join(out)


def page_with_reference(text: str) -> str:
    """``text`` with the block between the markers replaced by the current reference."""
    pattern = re.compile(re.escape(BEGIN) + r".*?" + re.escape(END), re.S)
    if not pattern.search(text):
        raise ValueError("no cli-reference markers")
    return pattern.sub(lambda _m: f"{BEGIN}\n{markdown()}\n{END}", text, count=1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m canarm.cliref", description=__doc__.splitlines()[0])
    ap.add_argument("page", nargs="?", type=Path, default=Path("docs/cli.md"))
    ap.add_argument("--check", action="store_true", help="exit 1 if the reference is stale, change nothing")
    args = ap.parse_args(argv)
    try:
        text = args.page.read_text()
        new = page_with_reference(text)
    except (OSError, ValueError) as exc:
        print(f"{args.page}: {exc}", file=sys.stderr)
        return 2
    if new == text:
        print(f"{args.page}: the command-line reference is current")
        return 0
    if args.check:
        print(f"{args.page}: the command-line reference is stale; run python -m canarm.cliref", file=sys.stderr)
        return 1
    args.page.write_text(new)
    print(f"{args.page}: command-line reference rewritten")
    return 0


if __name__ == "__main__":
    sys.exit(main())
