"""The documentation: the site builds strictly, the README stays short, every command the README,
Getting started and From rehearsal to real drives show runs as written and prints what they
show, the generated references (scenario keys, command line) are current, and every section
of the old one-page README has a home in the site."""

from __future__ import annotations

import re
import subprocess
import warnings
import sys
from pathlib import Path

import pytest

from canarm.cli import make_parser
from canarm.cliref import BEGIN as CLI_BEGIN
from canarm.cliref import END as CLI_END
from canarm.cliref import markdown as cli_markdown
from canarm.cliref import page_with_reference
from canarm.scenario.export import BEGIN, END, markdown_table
from tests import docs_blocks as db
from tests import docs_html as db_html

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
README = ROOT / "README.md"
#: The pages whose shell and Python blocks all run in a test (or say why not).
TESTED = [README, DOCS / "getting-started.md", DOCS / "real-drives.md", DOCS / "api.md", DOCS / "realtime.md",
          DOCS / "realtime-timing.md"]
QUICK_START = ("python3 -m venv .venv && .venv/bin/pip install . && .venv/bin/canarm run\n"
               ".venv/bin/pip install '.[test]' && .venv/bin/python -m pytest")

#: Every section heading of the README before the site (1 521 lines, one page), and the page
#: and heading that hold its content now.
OLD_README_HEADINGS = {
    "canarm": ("index.md", "canarm"),
    "Quick start": ("getting-started.md", "Install"),
    "Architecture": ("architecture.md", "Architecture"),
    "One cycle (period T, cyclic synchronous torque)": ("architecture.md", "One cycle (period T, cyclic synchronous torque)"),
    "The controller (paper, eq. 3–4, 17, 27, 28)": ("paper.md", "The controller (eq. 3–4, 17, 27, 28, 18)"),
    "The simulated drives and arm": ("architecture.md", "The simulated drives and arm"),
    "The wire": ("real-drives.md", "The wire"),
    "CANopen: object dictionary, SDO, EDS, commissioning": ("real-drives.md", "CANopen: object dictionary, SDO, EDS, commissioning"),
    "The drive's object dictionary and its EDS": ("real-drives.md", "The drive's object dictionary and its EDS"),
    "SDO": ("real-drives.md", "SDO"),
    "PDOs by mapping": ("real-drives.md", "PDOs by mapping"),
    "Commissioning": ("real-drives.md", "Commissioning"),
    "A standard master drives canarm's drive (worked example)": ("real-drives.md", "A standard master drives canarm's drive (worked example)"),
    "From rehearsal to real drives": ("real-drives.md", "From rehearsal to real drives"),
    "Scenarios": ("scenarios.md", "Scenarios"),
    "Completion and checks while editing a scenario": ("scenarios.md", "Completion and checks while editing a scenario"),
    "Outputs": ("getting-started.md", "Outputs"),
    "URDF arms (any serial arm, through Pinocchio)": ("urdf.md", "URDF arms (any serial arm, through Pinocchio)"),
    "The two packaged URDF scenarios, measured": ("urdf.md", "The two packaged URDF scenarios, measured"),
    "Real-time mode (hardware in the loop)": ("realtime.md", "Real time and hardware in the loop"),
    "Interfaces": ("realtime.md", "Interfaces"),
    "Several buses in real time": ("realtime.md", "Several buses in real time"),
    "udp_multicast stays on this machine: `scripts/in-private-net`": ("realtime.md", "udp_multicast stays on this machine: `scripts/in-private-net`"),
    "Two processes, two terminals": ("realtime.md", "Two processes, two terminals"),
    "The timing report": ("realtime.md", "The timing report"),
    "Watchdog policy and the host verdict": ("realtime.md", "Watchdog policy and the host verdict"),
    "Bus integrity: a second master, EMCY warnings": ("realtime.md", "Bus integrity: a second master, EMCY warnings"),
    "The vcan tier (real SocketCAN, in a VM)": ("realtime.md", "The vcan tier (real SocketCAN, in a VM)"),
    "Drive safety and fault tolerance": ("safety.md", "Drive safety and fault tolerance"),
    "Sweeps: many runs over a grid or a Monte-Carlo sample": ("sweeps.md", "Sweeps: many runs over a grid or a Monte-Carlo sample"),
    "The shipped studies": ("sweeps.md", "The shipped studies"),
    "Performance": ("performance.md", "Performance"),
    "Lockstep: the paper scenario (issue 10)": ("performance.md", "Lockstep: the paper scenario"),
    "Real time and the rest": ("performance.md", "Real time and the rest"),
    "Outside the loop: outputs, start-up, sweeps (issue 10)": ("performance.md", "Outside the loop: outputs, start-up, sweeps"),
    "Dependencies, and why": ("development.md", "Dependencies, and why"),
    "Development": ("development.md", "Development"),
}


def _headings(text: str) -> list[str]:
    """The Markdown headings of a page, outside fenced blocks."""
    out, fence = [], False
    for line in text.splitlines():
        if line.startswith(("```", "~~~")):
            fence = not fence
        elif not fence and (m := re.match(r"#{1,6} (.+)", line)):
            out.append(m.group(1).strip())
    return out


# ---------------------------------------------------------------- the site

@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The site, built once with ``mkdocs build --strict`` (which must pass)."""
    pytest.importorskip("material", reason="the docs extra (in the test extra) is not installed")
    pytest.importorskip("mkdocstrings_handlers.python")
    out = tmp_path_factory.mktemp("site") / "site"
    p = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-4000:]
    return out


def _built(site: Path, name: str) -> Path:
    """A page of the built site, NAME.html (or NAME/index.html with directory URLs)."""
    return site / f"{name}.html" if (site / f"{name}.html").is_file() else site / name / "index.html"


def test_mkdocs_build_strict(site: Path) -> None:
    assert (site / "index.html").is_file()
    api = _built(site, "api").read_text()
    assert "AdaptiveComputedTorque" in api and "update" in api and "run_lockstep" in api  # the docstrings made it


def test_the_scenario_reference_renders_every_cell_whole(site: Path) -> None:
    """Each row of the built key table reads what the schema says: no form cut by Markdown
    (attr_list took "{channel, nodes, bitrate}" as the cell's attributes), no cell lost."""
    from canarm.scenario.export import rows

    tables = [t for t in db_html.tables(_built(site, "scenarios")) if t.header == ["key", "default", "form", "meaning"]]
    assert len(tables) == 1
    built = tables[0].rows
    expected = [[c.replace("`", "") for c in (f"`{k}`", d, f, m)] for k, d, f, m in rows()]
    assert len(built) == len(expected)
    for got, want in zip(built, expected):
        assert got == want, f"{want[0]}: the built page reads {got}"


def test_no_table_cell_carries_stray_attributes(site: Path) -> None:
    for page in site.rglob("*.html"):
        for tag, attrs in db_html.cells(page):
            stray = {k: v for k, v in attrs if not (k == "style" and (v or "").startswith("text-align:"))}
            assert not stray, f"{page.relative_to(site)}: <{tag}> with {stray}"


def test_every_internal_link_resolves_from_files(site: Path) -> None:
    """Opened from disk (site/index.html, no server), every link and asset of every page is a
    file that exists, and every #anchor is an id on its page: a link to a directory would show
    its listing."""
    bad = []
    for page in sorted(site.rglob("*.html")):
        if page.name == "404.html":  # a server's page for a missing URL, with root-relative links
            continue
        for url in db_html.links(page):
            problem = db_html.resolve(site, page, url)
            if problem:
                bad.append(f"{page.relative_to(site)}: {url}: {problem}")
    assert not bad, "\n".join(bad[:20])


def test_the_site_is_wider_and_names_do_not_break() -> None:
    """The stylesheet that widens the content column and keeps the reference tables' key and
    flag names whole is in the config and says so."""
    import yaml

    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    assert config["use_directory_urls"] is False
    assert "toc.integrate" in config["theme"]["features"]  # the right sidebar's width goes to the content
    (css,) = config["extra_css"]
    text = (DOCS / css).read_text()
    width = re.search(r"\.md-grid\s*\{\s*max-width:\s*([\d.]+)rem", text)
    assert width and float(width.group(1)) >= 76  # Material's own is 61rem
    rule = re.search(r"td:first-child code\s*\{([^}]*)\}", text)
    assert rule and "white-space: nowrap" in rule.group(1) and "word-break: keep-all" in rule.group(1)


def test_mkdocs_config_stays_offline() -> None:
    import yaml

    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    assert config["theme"]["font"] is False, "theme.font: false (no Google Fonts)"
    plugins = {next(iter(p)) if isinstance(p, dict) else p for p in config["plugins"]}
    assert plugins == {"search", "mkdocstrings"}  # none that downloads at build time (social, privacy)


def test_every_page_is_in_the_nav() -> None:
    nav = (ROOT / "mkdocs.yml").read_text().split("\nnav:\n", 1)[1]
    listed = set(re.findall(r"^\s+- (?:[^:#\n]+: )?([\w/-]+\.md)\s*$", nav, re.M))
    pages = {p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md")}
    assert pages == listed


def test_no_issue_numbers_in_user_documentation() -> None:
    for page in [README, *DOCS.rglob("*.md")]:
        # "issue 10", "issues 8 and 10", "(#12)", "PR 12"; not a candump frame such as 080#01
        assert not re.search(r"\b(issues?|PR) #?\d+|\(#\d+\)", page.read_text(), re.I), page.name


def test_every_old_readme_heading_has_a_home() -> None:
    for old, (page, heading) in OLD_README_HEADINGS.items():
        assert heading in _headings((DOCS / page).read_text()), f"{old!r}: no heading {heading!r} on {page}"


def test_old_heading_list_is_the_old_readme() -> None:
    # the README at the commit before the site: every heading, in order, outside code blocks
    old = subprocess.run(["git", "show", "17bc190:README.md"], cwd=ROOT, capture_output=True, text=True)
    if old.returncode != 0:
        pytest.skip("no git history here (an sdist or a shallow clone)")
    assert _headings(old.stdout) == list(OLD_README_HEADINGS)


# ---------------------------------------------------------------- the generated references

def test_scenario_key_table_is_generated_and_current() -> None:
    text = (DOCS / "scenarios.md").read_text()
    assert text.count(BEGIN) == 1 and text.count(END) == 1
    block = text.split(BEGIN, 1)[1].split(END, 1)[0].strip()
    assert block == markdown_table(), "docs/scenarios.md's key table is stale: run scripts/docs-outputs"


def test_cli_reference_is_generated_and_current() -> None:
    text = (DOCS / "cli.md").read_text()
    assert text.count(CLI_BEGIN) == 1 and text.count(CLI_END) == 1
    assert page_with_reference(text) == text, "docs/cli.md is stale: run scripts/docs-outputs"


def test_cli_reference_has_every_command_and_flag() -> None:
    ref = cli_markdown()
    sub = next(a for a in make_parser()._actions if hasattr(a, "choices") and isinstance(a.choices, dict))
    for name, parser in sub.choices.items():
        assert f"## `canarm {name}`" in ref
        section = ref.split(f"## `canarm {name}`", 1)[1].split("\n## ", 1)[0]
        for action in parser._actions:
            if action.help == "==SUPPRESS==" or "-h" in action.option_strings:
                continue
            for opt in action.option_strings or [action.metavar or action.dest]:
                assert f"`{opt}" in section or f"`[{opt}" in section, f"canarm {name}: {opt} missing"


def test_cli_reference_rewrites_a_stale_page(tmp_path: Path) -> None:
    from canarm.cliref import main

    page = tmp_path / "cli.md"
    page.write_text(f"# x\n\n{CLI_BEGIN}\n| old |\n{CLI_END}\n")
    assert main([str(page), "--check"]) == 1
    assert main([str(page)]) == 0
    assert main([str(page), "--check"]) == 0
    assert page.read_text() == f"# x\n\n{CLI_BEGIN}\n{cli_markdown()}\n{CLI_END}\n"


# ---------------------------------------------------------------- the README and the tested pages

def test_readme_is_short_and_keeps_the_quick_start() -> None:
    text = README.read_text()
    assert len(text.splitlines()) <= 150
    assert "canarm run" in text
    assert db.quick_start(README) == QUICK_START
    (install,) = [b for b in db.blocks((DOCS / "getting-started.md").read_text()) if b.code == QUICK_START]
    assert install.kind == "not-run"  # .ci/run runs it on a clean clone (it installs)


def test_every_command_the_readme_names_is_in_a_block_that_runs() -> None:
    text = README.read_text()
    run = "\n".join(b.opts.get("test", "") + "\n" + b.code for b in db.blocks(text) if b.kind == "run")
    for span in re.findall(r"`([^`\n]+)`", text):
        if re.match(r"(\.venv/bin/)?(canarm|python|pip|mkdocs)\b", span):
            assert span in run, f"README: `{span}` is in no block that a test runs"


def test_readme_links_and_picture_resolve() -> None:
    text = README.read_text()
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
        if not target.startswith("http"):
            assert (ROOT / target).exists(), target


@pytest.mark.parametrize("page", TESTED, ids=lambda p: p.name)
def test_every_pasteable_block_runs_or_says_why_not(page: Path) -> None:
    for b in db.shell_blocks(page.read_text()):
        assert b.kind == "run" or (b.kind == "not-run" and b.opts["reason"]), \
            f"{page.name}:{b.line}: a {b.lang} block with no <!-- run --> or <!-- not-run: why --> marker"
    names = [b.opts.get("name") for b in db.blocks(page.read_text()) if b.kind == "run" and "name" in b.opts]
    assert len(names) == len(set(names))
    for name in db.shown(page.read_text()):
        assert name in names, f"{page.name}: output {name!r} of no run"


@pytest.mark.parametrize("page", TESTED, ids=lambda p: p.name)
def test_page_commands_run_and_print_what_the_page_shows(page: Path, tmp_path: Path) -> None:
    if db.needs_net(page.read_text()):
        from tests.test_realtime import IN_PRIVATE_NET, needs_netns  # noqa: F401

        pytest.importorskip("msgpack")
        if needs_netns.mark.args[0]:
            pytest.skip(needs_netns.mark.kwargs.get("reason", "no private network namespace"))
    text = page.read_text()
    results = db.run(page, tmp_path)
    for r in results:
        assert r["ok"], f"{page.name}:{r['line']}: exit {r['status']}\n{r['code']}\n{r['stdout'][-2000:]}{r['stderr'][-3000:]}"
    by_name = {r["name"]: r for r in results if r["name"]}
    for b in db.blocks(text):
        if b.kind == "output":
            extra = b.opts.get("mask", "")
            assert db.mask(b.code, extra) == db.mask(by_name[b.opts["name"]][db.stream(b)], extra), \
                f"{page.name}:{b.line}: the output shown is stale: run scripts/docs-outputs"
    if page.name == "getting-started.md":
        _check_plots(tmp_path, by_name["first"]["stdout"])


def _check_plots(cwd: Path, first_run: str) -> None:
    """The plots the docs show are the first run's: the same bytes, where the libraries that
    draw them are the versions that drew the committed ones (another matplotlib renders the
    same figure with other pixels, which is not staleness)."""
    img = DOCS / "img"
    if (img / "generated-with.txt").read_text() != db.plot_versions():
        warnings.warn(f"docs/img was drawn with {(img / 'generated-with.txt').read_text().strip()}, "
                      f"this is {db.plot_versions().strip()}: the plots are not compared")
        return
    (run_dir,) = re.findall(r"^outputs: (\S+)/ ", first_run, re.M)
    for name in ("estimates.png", "servo_error.png"):
        assert (cwd / run_dir / name).read_bytes() == (img / name).read_bytes(), \
            f"docs/img/{name} is stale: run scripts/docs-outputs"
    db.compose(cwd / run_dir / "estimates.png", cwd / run_dir / "servo_error.png", cwd / "default-run.png")
    assert (cwd / "default-run.png").read_bytes() == (img / "default-run.png").read_bytes(), \
        "docs/img/default-run.png is stale: run scripts/docs-outputs"


# ---------------------------------------------------------------- what a newcomer reads first

def _table(text: str, header: str) -> list[list[str]]:
    """The rows of the Markdown table whose header row starts with ``header``."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split(" | ")])
    return rows


def test_the_home_page_leads_to_every_part_of_the_site() -> None:
    """The home page's "What you can do" table links every top-level entry of the nav (a
    section by its first page): canarm analyze's page included."""
    import yaml

    nav = yaml.safe_load((ROOT / "mkdocs.yml").read_text())["nav"]
    tops = []
    for entry in nav:
        (value,) = entry.values()
        first = value[0] if isinstance(value, list) else value
        tops.append(first if isinstance(first, str) else next(iter(first.values())))
    table = "\n".join(" ".join(r) for r in _table((DOCS / "index.md").read_text(), "| you want to |"))
    for page in tops:
        if page != "index.md":
            assert f"]({page})" in table, f"the home page's table has no row for {page}"
    assert "`canarm analyze`" in table


def test_the_extras_table_is_pyprojects() -> None:
    """Getting started's extras table lists every extra of pyproject.toml, and the `test` row
    names exactly the extras whose requirements `test` installs."""
    import tomllib

    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    rows = {r[0].strip("`"): r for r in _table((DOCS / "getting-started.md").read_text(), "| extra |")}
    assert set(rows) == set(extras)
    test = set(extras["test"])
    named = set(re.findall(r"`(\w+)`", rows["test"][2]))
    assert named == {name for name, reqs in extras.items() if name != "test" and set(reqs) <= test}
    assert named == set(extras) - {"test"}, "the test extra no longer installs every other extra"
    own = {re.split(r"[<>=\[]", r)[0] for r in test - {x for n in named for x in extras[n]}}
    for req in own:
        assert req in rows["test"][2], f"the test row does not name {req}"
    assert "mcap" in rows and "--mcap" in rows["mcap"][1]


def test_the_cli_reference_reads_as_prose() -> None:
    ref = cli_markdown()
    assert not re.search(r"in about --\w", ref), "a help text names a flag where it means a time"
