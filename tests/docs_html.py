"""The built site read back with the standard library (html.parser): its tables, its table
cells' attributes, and its links, resolved as a browser resolves them on a site opened from
files (``file://.../site/index.html``, no server)."""

from __future__ import annotations

from dataclasses import dataclass, field
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

#: Attributes that hold a URL the page loads or links to.
_URL_ATTRS = {("a", "href"), ("link", "href"), ("script", "src"), ("img", "src"), ("source", "src")}


@dataclass
class Table:
    header: list[str] = field(default_factory=list)
    rows: list[list[str]] = field(default_factory=list)


class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.tables: list[Table] = []
        self.cells: list[tuple[str, list[tuple[str, str | None]]]] = []
        self.links: list[str] = []
        self.ids: set[str] = set()
        self._row: list[str] | None = None
        self._cell: list[str] | None = None
        self._head = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for k, v in attrs:
            if k in ("id", "name") and v:
                self.ids.add(v)
            if (tag, k) in _URL_ATTRS and v is not None:
                self.links.append(v)
        if tag == "table":
            self.tables.append(Table())
        elif tag == "tr":
            self._row = []
        elif tag in ("td", "th"):
            self.cells.append((tag, attrs))
            self._cell = []
            self._head = tag == "th"

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None and self._row is not None:
            self._row.append(" ".join("".join(self._cell).split()))
            self._cell = None
        elif tag == "tr" and self._row is not None and self.tables:
            t = self.tables[-1]
            if self._head and not t.header:
                t.header = self._row
            else:
                t.rows.append(self._row)
            self._row = None

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)


def parse(page: Path) -> _Page:
    p = _Page()
    p.feed(page.read_text(encoding="utf-8"))
    p.close()
    return p


def tables(page: Path) -> list[Table]:
    """Every table of the page: its header cells and each row's cells, as text (whitespace
    collapsed, entities decoded, tags dropped)."""
    return parse(page).tables


def cells(page: Path) -> list[tuple[str, list[tuple[str, str | None]]]]:
    """Every ``<td>`` and ``<th>`` of the page, with its attributes."""
    return parse(page).cells


def links(page: Path) -> list[str]:
    """Every URL the page links to or loads (a href, link href, script/img src)."""
    return parse(page).links


def resolve(site: Path, page: Path, url: str) -> str | None:
    """What is wrong with ``url`` on ``page`` when the site is opened from files, or None: an
    internal link must name a file that exists (not a directory: a browser shows its listing),
    and its #fragment an id on the page it names.  External URLs are not followed."""
    u = urlsplit(url)
    if u.scheme or u.netloc:
        return None  # http(s), mailto, data, javascript: not the site's
    target = page if not u.path else (page.parent / unquote(u.path)).resolve()
    try:
        target.relative_to(site.resolve())
    except ValueError:
        if target != page:
            return "outside the site"
    if target.is_dir():
        return "a directory (a file:// browser shows its listing)"
    if not target.is_file():
        return "no such file"
    if u.fragment and target.suffix == ".html" and unquote(u.fragment) not in parse(target).ids:
        return f"no id {u.fragment!r} on {target.name}"
    return None
