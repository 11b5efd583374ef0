"""``python -m canarm.scenario.table [PAGE]``: rewrite the scenario-key table of the Scenarios
page (the block between its ``scenario-keys`` markers) from the schema; ``--check`` only says
whether it is current (exit 1 if not).  Run it from the repository's root (default:
./docs/scenarios.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .export import readme_with_table


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m canarm.scenario.table", description=__doc__.splitlines()[0])
    ap.add_argument("readme", metavar="page", nargs="?", type=Path, default=Path("docs/scenarios.md"))
    ap.add_argument("--check", action="store_true", help="exit 1 if the table is stale, change nothing")
    args = ap.parse_args(argv)
    text = args.readme.read_text()
    try:
        new = readme_with_table(text)
    except ValueError as exc:
        print(f"{args.readme}: {exc}", file=sys.stderr)
        return 2
    if new == text:
        print(f"{args.readme}: the scenario-key table is current")
        return 0
    if args.check:
        print(f"{args.readme}: the scenario-key table is stale; run python -m canarm.scenario.table", file=sys.stderr)
        return 1
    args.readme.write_text(new)
    print(f"{args.readme}: scenario-key table rewritten")
    return 0


if __name__ == "__main__":
    sys.exit(main())
