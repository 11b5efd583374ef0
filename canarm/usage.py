"""What every command shares: its exit statuses, the user's-mistake error and the output
directory (kept apart from cli.py so that the command bodies in their rooms can use them
without importing the command line)."""

from __future__ import annotations

import time
from pathlib import Path

EXIT_OK = 0
EXIT_RUN_FAILED = 1
EXIT_USAGE = 2
#: --strict on a real-time run whose verdict is "NOT fit" (a CI gate; 2 stays a user's mistake).
EXIT_NOT_FIT = 3
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """A mistake in what the user asked for; reported as one line, exit status 2."""


def out_dir(requested: str | None, name: str) -> Path:
    if requested:
        out = Path(requested)
    else:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        out = Path("runs") / f"{stamp}-{name.replace('/', '-')}"
        i = 1
        while out.exists():
            i += 1
            out = Path("runs") / f"{stamp}-{name.replace('/', '-')}-{i}"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot create the output directory ({exc.strerror})") from None
    return out
