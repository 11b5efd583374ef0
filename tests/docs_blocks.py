"""The documentation's commands, run as a user would paste them; the output the pages show,
regenerated from those runs.  Standard library only (``.ci/run`` uses it before any venv exists).

A fenced block is tied to the harness by an HTML comment on the line before it (invisible on
the site and on GitHub):

``<!-- run -->``                  run this ``sh`` block (bash -e -o pipefail) or ``python`` block
``<!-- run name=first -->``       ... and keep its stdout as ``first``
``<!-- run bg ready="TEXT" -->``  start it in the background (a second terminal), go on once TEXT
                                  is on its output; stopped (SIGTERM, as Ctrl-C) once the next
                                  block is done
``<!-- run status=0,1 -->``       the exit statuses that count as success (default 0)
``<!-- run net -->``              needs udp_multicast: the whole page runs in scripts/in-private-net
``<!-- run ci test="CMD" -->``    the quick start: ``.ci/run`` runs the block as written on a clean
                                  clone (it installs); the suite runs CMD in its stead
``<!-- output name=first -->``    this ``text`` block is the stdout of the run ``first``
``<!-- output name=x mask=RE -->`` ... compared with RE (a regular expression) masked too
``<!-- output name=x stderr -->`` ... the run's stderr (an error message) instead
``<!-- not-run: REASON -->``      a block that is not run, and why (say it on the page too)

Blocks of one page run in order in one working directory that stands for the root of a clone
with its venv: ``.venv`` (the running interpreter's), ``scripts``, ``studies``, ... are links to
the checkout's, and ``.venv/bin`` is first on PATH.  Shown output is compared after `MASKS`
(what legitimately changes from run to run: wall times, the time in a run directory's name).

    python tests/docs_blocks.py write [--fresh] PAGE...   run PAGE's blocks, rewrite its output
                                                          blocks (--fresh: also where only masked
                                                          parts such as wall times differ)
    python tests/docs_blocks.py run PAGE DIR JSON    run PAGE's blocks in DIR, results to JSON
    python tests/docs_blocks.py quick-start README   print the quick start's commands (.ci/run)
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
IN_PRIVATE_NET = ROOT / "scripts" / "in-private-net"
TIMEOUT_S = 600
#: What changes from run to run of the same version, masked on both sides before comparing.
MASKS = [
    (re.compile(r"\d{8}-\d{6}"), "<time>"),  # runs/<time>-paper/
    (re.compile(r"simulated in [\d.]+ s wall \([\d.]+x real time\)"), "simulated in <wall> s wall (<speed>x real time)"),
]
_MARK = re.compile(r"^<!-- (run|output|not-run)\b(.*?)-->\s*$")
_FENCE = re.compile(r"^(```+|~~~+)\s*([\w-]*)")


@dataclass
class Block:
    kind: str  # run, output, not-run, or "" for a block without a marker
    lang: str
    code: str
    line: int  # 1-based line of the opening fence
    start: int  # index of the first content line
    end: int  # index of the closing fence
    opts: dict[str, str] = field(default_factory=dict)


def _options(text: str) -> dict[str, str]:
    opts = {}
    for word in shlex.split(text):
        key, sep, value = word.partition("=")
        opts[key] = value if sep else "yes"
    return opts


def blocks(text: str) -> list[Block]:
    """Every fenced block of a Markdown page, with the marker on the line before it."""
    lines = text.split("\n")
    out, i = [], 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        fence, lang = m.group(1), m.group(2)
        j = i + 1
        while j < len(lines) and not lines[j].startswith(fence):
            j += 1
        mark = _MARK.match(lines[i - 1]) if i else None
        kind, opts = "", {}
        if mark:
            kind = mark.group(1)
            opts = {"reason": mark.group(2).lstrip(":").strip()} if kind == "not-run" else _options(mark.group(2))
        out.append(Block(kind, lang, "\n".join(lines[i + 1:j]), i + 1, i + 1, j, opts))
        i = j + 1
    return out


def shell_blocks(text: str) -> list[Block]:
    """The blocks a user would paste: shell and Python."""
    return [b for b in blocks(text) if b.lang in ("sh", "bash", "shell", "console", "python", "py")]


def mask(text: str, extra: str = "") -> str:
    for pattern, repl in MASKS + ([(re.compile(extra), "<masked>")] if extra else []):
        text = pattern.sub(repl, text)
    return text.rstrip("\n")


def needs_net(text: str) -> bool:
    return any(b.kind == "run" and "net" in b.opts for b in blocks(text))


# ---------------------------------------------------------------- running a page

def workdir(tmp: Path) -> Path:
    """A directory that stands for a clone's root with its venv, as the README leaves it."""
    tmp.mkdir(parents=True, exist_ok=True)
    for entry in ROOT.iterdir():
        if entry.name not in (".git", ".venv", "runs", "sweeps", "site") and not (tmp / entry.name).exists():
            (tmp / entry.name).symlink_to(entry)
    if not (tmp / ".venv").exists():
        (tmp / ".venv").symlink_to(Path(sys.prefix))
    return tmp


def _env(cwd: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{cwd / '.venv' / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["VIRTUAL_ENV"] = str(cwd / ".venv")
    env["COLUMNS"] = "100"
    return env


def _argv(b: Block, cwd: Path, n: int) -> list[str]:
    code = b.opts.get("test", b.code)
    if b.lang in ("python", "py"):
        script = cwd / f"docs-block-{n}.py"
        script.write_text(code + "\n")
        return [str(cwd / ".venv" / "bin" / "python"), script.name]
    return ["bash", "-e", "-o", "pipefail", "-c", code]


def _reader(stream, sink: list[str], ready: threading.Event, text: str) -> None:
    for line in stream:
        sink.append(line)
        if text and text in line:
            ready.set()
    ready.set()


def _stop(background: list, results: list[dict]) -> None:
    for b, p, sink in background:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
        try:
            status = p.wait(30)
        except subprocess.TimeoutExpired:
            p.kill()
            status = p.wait()
        results.append({"line": b.line, "name": b.opts.get("name"), "code": b.code, "status": status,
                        "ok": status in (0, 130, -signal.SIGTERM), "stdout": "".join(sink), "stderr": "",
                        "wall_s": None})
    background.clear()


def run_page(text: str, cwd: Path) -> list[dict]:
    """Run the page's ``run`` blocks in order in ``cwd``; one result per block."""
    results: list[dict] = []
    background: list = []
    env = _env(cwd)
    try:
        for n, b in enumerate(blocks(text)):
            if b.kind != "run":
                continue
            argv = _argv(b, cwd, n)
            if "bg" in b.opts:
                p = subprocess.Popen(argv, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                sink: list[str] = []
                ready = threading.Event()
                threading.Thread(target=_reader, args=(p.stdout, sink, ready, b.opts.get("ready", "")), daemon=True).start()
                if not ready.wait(120) or p.poll() not in (None, 0):
                    p.kill()
                    raise RuntimeError(f"line {b.line}: background block never got ready:\n{''.join(sink)}")
                background.append((b, p, sink))
                continue
            t0 = time.monotonic()
            p = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
            results.append({"line": b.line, "name": b.opts.get("name"), "code": b.opts.get("test", b.code),
                            "status": p.returncode, "ok": str(p.returncode) in b.opts.get("status", "0").split(","),
                            "stdout": p.stdout, "stderr": p.stderr, "wall_s": round(time.monotonic() - t0, 2)})
            _stop(background, results)
    finally:
        _stop(background, results)
    return results


def run(page: Path, cwd: Path) -> list[dict]:
    """``run_page`` for a page file, inside scripts/in-private-net when a block needs it."""
    text = page.read_text()
    workdir(cwd)
    if not needs_net(text):
        return run_page(text, cwd)
    out = cwd / "docs-blocks.json"
    p = subprocess.run([str(IN_PRIVATE_NET), sys.executable, __file__, "run", str(page), str(cwd), str(out)],
                       capture_output=True, text=True, timeout=TIMEOUT_S * 2)
    if p.returncode != 0:
        raise RuntimeError(f"{page}: in-private-net failed ({p.returncode}): {p.stderr[-3000:]}")
    return json.loads(out.read_text())


def stream(b: Block) -> str:
    """Which of its run's streams an output block shows."""
    return "stderr" if "stderr" in b.opts else "stdout"


def shown(text: str) -> dict[str, str]:
    """Each output block's text, by the name of the run it shows."""
    return {b.opts["name"]: b.code for b in blocks(text) if b.kind == "output"}


def with_outputs(text: str, results: list[dict], fresh: bool = False) -> str:
    """``text`` with every output block replaced by the stdout of its run, unless the two differ
    only in what is masked (so that a re-run changes no file when nothing changed) and not
    ``fresh``."""
    by_name = {r["name"]: r for r in results if r["name"]}
    lines = text.split("\n")
    for b in reversed(blocks(text)):
        if b.kind == "output":
            new = by_name[b.opts["name"]][stream(b)]
            if fresh or mask(new, b.opts.get("mask", "")) != mask(b.code, b.opts.get("mask", "")):
                lines[b.start:b.end] = new.rstrip("\n").split("\n")
    return "\n".join(lines)


def _write(pages: list[Path], fresh: bool = False) -> int:
    for page in pages:
        with tempfile.TemporaryDirectory(prefix="canarm-docs-") as tmp:
            results = run(page, Path(tmp))
        bad = [r for r in results if not r["ok"]]
        for r in bad:
            print(f"{page}:{r['line']}: exit {r['status']}\n{r['stdout'][-2000:]}{r['stderr'][-2000:]}", file=sys.stderr)
        if bad:
            return 1
        text = page.read_text()
        new = with_outputs(text, results, fresh)
        if new != text:
            page.write_text(new)
        took = sum(r["wall_s"] or 0 for r in results)
        print(f"{page}: {len(results)} blocks run in {took:.1f} s, outputs {'rewritten' if new != text else 'current'}")
    return 0


def compose(top: Path, bottom: Path, out: Path) -> None:
    """The README's picture: the default run's estimates above its servo error, on white
    (Pillow, which matplotlib depends on; its PNG bytes are the same for the same inputs)."""
    from PIL import Image

    a, b = Image.open(top).convert("RGB"), Image.open(bottom).convert("RGB")
    both = Image.new("RGB", (max(a.width, b.width), a.height + b.height), "white")
    both.paste(a, ((both.width - a.width) // 2, 0))
    both.paste(b, ((both.width - b.width) // 2, a.height))
    both.save(out, optimize=False, compress_level=9)


def plot_versions() -> str:
    """What the PNGs' bytes depend on besides canarm: matplotlib (its Agg renderer and fonts)
    and Pillow (the composed picture)."""
    import matplotlib
    import PIL

    return f"matplotlib {matplotlib.__version__}, Pillow {PIL.__version__}\n"


def quick_start(readme: Path) -> str:
    """The commands of the README's quick start (the ``run ci`` block), as written."""
    (b,) = [b for b in blocks(readme.read_text()) if b.kind == "run" and "ci" in b.opts]
    return b.code


if __name__ == "__main__":
    cmd, *rest = sys.argv[1:] or ["help"]
    if cmd == "write":
        sys.exit(_write([Path(p) for p in rest if p != "--fresh"], fresh="--fresh" in rest))
    if cmd == "run":
        page, cwd, out = rest
        Path(out).write_text(json.dumps(run_page(Path(page).read_text(), Path(cwd))))
        sys.exit(0)
    if cmd == "compose":
        compose(*map(Path, rest))
        sys.exit(0)
    if cmd == "plot-versions":
        print(plot_versions(), end="")
        sys.exit(0)
    if cmd == "quick-start":
        print(quick_start(Path(rest[0])))
        sys.exit(0)
    print(__doc__)
    sys.exit(2)
