"""The paper's content rules for a rendered report page: :func:`check_content` (used by ``check_html``).

A page is the main page (``index.html``, any name not ``appendix-*.html``) or an appendix page
(``appendix-<name>.html`` in the same folder, linked from the main page). Each check returns one
human-readable line per problem, naming the offending text or element:

1. :func:`size_problems`: the page weighs at most :data:`MAX_MAIN_BYTES` (main) or :data:`MAX_APPENDIX_BYTES`
   (appendix): the HTML plus the local files it references (see :func:`quadmppi.report.browser.page_size`).
2. :func:`history_problems`: no development history: the word "session(s)" or an internal issue number
   ("issue" followed by a number, with or without "#") in the visible text, an ``alt``/``title`` or an ``id``.
3. :func:`image_problems`: every ``<img>`` has a real ``alt`` (not nbconvert's default) and sits in a
   ``<figure>`` whose ``<figcaption>`` starts "Figure 3." / "Figure A2:" / "Video 1.".
4. :func:`table_problems`: every ``<table>`` has a ``<caption>`` (or a ``<figure>``'s ``<figcaption>``)
   starting "Table 2." and no bare integer index column (pandas' RangeIndex: an empty header, 0, 1, 2, …).
5. :func:`missing_value_problems`: no ``None``, ``nan`` or ``NaN`` word in the visible text.
6. :func:`conclusion_problems`: every ``<h2>`` section holds an element of class ``conclusion``
   (headings with "Contents" exempt).
7. :func:`number_problems`: two tables showing a number for the same row and column show the same text.

Parsing: BeautifulSoup (a dependency of nbconvert) over the standard library's ``html.parser``.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import unquote, urlsplit

if TYPE_CHECKING:
    from bs4 import BeautifulSoup, NavigableString, Tag

MAX_MAIN_BYTES = 3_000_000
"""The heaviest main page: 3 MB (the HTML plus the local files it references)."""
MAX_APPENDIX_BYTES = 6_000_000
"""The heaviest appendix page (``appendix-*.html``): 6 MB."""
DEFAULT_ALT = "No description has been provided for this image"
"""The ``alt`` nbconvert gives every image output."""
FIGURE_LABEL = re.compile(r"^(Figure|Video) [A-Z]?\d+[.:]")
TABLE_LABEL = re.compile(r"^Table [A-Z]?\d+[.:]")
HISTORY = re.compile(r"(?<![A-Za-z])(?:sessions?(?![A-Za-z])(?:[\s_#-]*\d+)?|issues?[\s_-]*#?\s*\d+(?:\s*[–-]\s*\d+)?)"
                     r"(?![A-Za-z])", re.I)
"""Development history: "session", "sessions" (with a number when one follows), "issue" or "issues" followed by a
number (with or without "#", or a range). Letters bound the word, so ``cell_session12`` and ``session-12`` match,
"obsessions" does not."""
MISSING = re.compile(r"(?<!\w)(?:None|nan|NaN)(?!\w)")
"""A missing value printed as text (whole words, case-sensitive: "Nanobench", "none" and "nano" pass)."""
NUMBER = re.compile(r"^[<>≤≥≈~]?\s?[±+\-−]?\s?(?:\d[\d,]*(?:\.\d+)?|\.\d+)(?:[eE][+\-−]?\d+)?"
                    r"(?:$|[\s%×±–—/()\[\],;:*†‡]|[A-Za-zµμ°Ω]{1,5}(?:$|[\s/)]))")
"""A cell that shows a number: a number first, then nothing, a unit, %, ×, ± …, a range or a note."""
INVISIBLE = ("script", "style", "template")
BLOCKS = ("tr", "p", "li", "caption", "figcaption", "h1", "h2", "h3", "h4", "h5", "h6", "dt", "dd", "pre")
"""Elements whose text places a short match (a table cell: its row)."""


def page_limit(path: str | Path) -> int:
    """The largest weight allowed for the page ``path``: appendix pages (``appendix-*.html``) 6 MB, others 3 MB."""
    return MAX_APPENDIX_BYTES if is_appendix(path) else MAX_MAIN_BYTES


def is_appendix(path: str | Path) -> bool:
    """Whether ``path`` names an appendix page (``appendix-<name>.html``)."""
    name = Path(path).name
    return name.startswith("appendix-") and name.endswith(".html")


def appendix_pages(path: str | Path) -> list[Path]:
    """The appendix pages ``path`` links to (``<a href="appendix-<name>.html">`` in its folder), each once.

    Pages that do not exist are listed too (a broken link is reported by ``check_html``).
    """
    from html.parser import HTMLParser

    path = Path(path)
    hrefs: list[str] = []

    class _A(HTMLParser):
        def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
            """Note the ``href`` of a link."""
            href = dict(attrs).get("href")
            if tag == "a" and href:
                hrefs.append(href.strip())

    parser = _A()
    parser.feed(path.read_text(encoding="utf-8", errors="replace"))
    parser.close()
    out: list[Path] = []
    for href in hrefs:
        parts = urlsplit(href)
        name = unquote(parts.path).removeprefix("./")
        if parts.scheme or parts.netloc or "/" in name or not is_appendix(name):
            continue
        page = path.parent / name
        if page.resolve() != path.resolve() and page not in out:
            out.append(page)
    return out


def check_content(path: str | Path) -> list[str]:
    """Every content problem of the rendered page ``path`` (the checks of the module docstring, in order).

    Args:
        path: the HTML page.

    Returns:
        One line per problem (empty: the page follows the paper's rules).
    """
    from bs4 import BeautifulSoup

    path = Path(path)
    if not path.is_file():
        return [f"{path} does not exist"]
    soup = BeautifulSoup(path.read_text(encoding="utf-8", errors="replace"), "html.parser")
    problems = size_problems(path)
    problems += history_problems(soup)
    problems += image_problems(soup)
    problems += table_problems(soup)
    problems += missing_value_problems(soup)
    problems += conclusion_problems(soup)
    problems += number_problems(soup)
    return list(dict.fromkeys(problems))


# -- helpers -------------------------------------------------------------------------------------------
def _text(node: Tag) -> str:
    """The text of an element, whitespace collapsed, heading anchors (¶) dropped."""
    return " ".join(node.get_text(" ").replace("¶", "").split())


def _short(text: str, limit: int = 70) -> str:
    """``text`` cut to ``limit`` characters."""
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _context(text: str, start: int, end: int, width: int = 30) -> str:
    """The words around ``text[start:end]``, whitespace collapsed, cut with "…"."""
    before, after = text[max(0, start - width):start], text[end:end + width]
    return ("…" if start > width else "") + " ".join((before + text[start:end] + after).split()) + \
        ("…" if end + width < len(text) else "")


def visible_strings(soup: BeautifulSoup) -> Iterator[NavigableString]:
    """The text nodes a reader sees: outside ``<script>``/``<style>``/``<template>``, comments excluded."""
    from bs4.element import PreformattedString

    for node in soup.find_all(string=True):
        if isinstance(node, PreformattedString):  # comments, CDATA, doctype, declarations
            continue
        if any(p.name in INVISIBLE for p in node.parents):
            continue
        yield node


def _grouped(found: list[tuple[str, str]], what: str, verb: str) -> list[str]:
    """One line per distinct match: ``{what} {verb} "{match}": "{context}"`` (and how many more)."""
    seen: dict[str, list[str]] = {}
    for match, where in found:
        seen.setdefault(match, []).append(where)
    out = []
    for match, wheres in seen.items():
        more = f" (and {len(wheres) - 1} more)" if len(wheres) > 1 else ""
        out.append(f'{what} {verb} "{match}": "{wheres[0]}"{more}')
    return out


def _matches(pattern: re.Pattern[str], strings: Iterator[NavigableString]) -> list[tuple[str, str]]:
    """``(match, context)`` for every match of ``pattern`` in ``strings``.

    The context is the words around the match; for a short text (a table cell), the text of the row,
    paragraph or item that holds it.
    """
    found = []
    for s in strings:
        for m in pattern.finditer(s):
            context = _context(s, m.start(), m.end())
            if len(s.strip()) < 20:
                block = next((p for p in s.parents if p.name in BLOCKS), None)
                context = _short(_text(block), 80) if block is not None else context
            found.append((" ".join(m.group(0).split()), context))
    return found


def _figure_caption(node: Tag) -> str | None:
    """The ``<figcaption>`` text of the nearest ``<figure>`` around ``node`` (None: no figure, or no caption)."""
    fig = node.find_parent("figure")
    if fig is None:
        return None
    for cap in fig.find_all("figcaption"):
        if cap.find_parent("figure") is fig:
            return _text(cap)
    return None


# -- 1. size -------------------------------------------------------------------------------------------
def size_problems(path: str | Path) -> list[str]:
    """The page over its limit (:func:`page_limit`): the HTML plus the local files it references."""
    from quadmppi.report.browser import page_size

    size, files = page_size(path)
    limit = page_limit(path)
    if size <= limit:
        return []
    kind = "an appendix page" if is_appendix(path) else "the main page"
    return [f"page too large: {size / 1e6:.1f} MB > {limit / 1e6:.0f} MB for {kind} "
            f"({len(files)} file{'s' if len(files) > 1 else ''}: the HTML and what it references)"]


# -- 2. development history ----------------------------------------------------------------------------
def history_problems(soup: BeautifulSoup) -> list[str]:
    """"session(s)" or an issue number in the visible text, an ``alt``/``title`` attribute or an ``id``."""
    out = _grouped(_matches(HISTORY, visible_strings(soup)), "visible text", "mentions")
    for tag in soup.find_all(True):
        if any(p.name in INVISIBLE for p in tag.parents) or tag.name in INVISIBLE:
            continue
        for attr in ("alt", "title", "id"):
            value = tag.get(attr)
            if not isinstance(value, str):
                continue
            for m in HISTORY.finditer(value):
                where = f'id "{_short(value)}"' if attr == "id" else f"{attr} of <{tag.name}>"
                out.append(f'{where} mentions "{" ".join(m.group(0).split())}"'
                           + ("" if attr == "id" else f': "{_short(" ".join(value.split()))}"'))
    return out


# -- 3. images -----------------------------------------------------------------------------------------
def image_problems(soup: BeautifulSoup) -> list[str]:
    """Images without a real ``alt`` or outside a ``<figure>`` captioned "Figure N." / "Video N."."""
    out = []
    for i, img in enumerate(soup.find_all("img"), 1):
        src = (img.get("src") or "").strip()
        caption = _figure_caption(img)
        where = f"img {_short(src, 40) or '(no src)'}" + (f', caption "{_short(caption)}"' if caption else "")
        alt = " ".join((img.get("alt") or "").split())
        if not alt:
            out.append(f"figure {i} has no alt text ({where})")
        elif alt == DEFAULT_ALT:
            out.append(f'figure {i} has the default alt text "{DEFAULT_ALT}" ({where})')
        if caption is None:
            out.append(f"figure {i} is not in a <figure> with a <figcaption> ({where})")
        elif not FIGURE_LABEL.match(caption):
            out.append(f'figure {i} has no numbered caption: its <figcaption> "{_short(caption)}" does not start '
                       f'like "Figure 3." or "Video 1." ({where})')
    return out


# -- 4. tables -----------------------------------------------------------------------------------------
@dataclass
class Table:
    """A parsed ``<table>``: its caption and its cells, spans expanded.

    Attributes:
        number: its place among the page's tables (1, 2, …).
        caption: the ``<caption>`` text (or the ``<figcaption>`` of the ``<figure>`` around it); None: none.
        header: the header rows (``<thead>``, else the leading rows of ``<th>`` only), as ``(text, is_th)``.
        body: the other rows.
    """

    number: int
    caption: str | None
    header: list[list[tuple[str, bool]]]
    body: list[list[tuple[str, bool]]]

    @property
    def name(self) -> str:
        """How problems name it: its caption's label ("Table 2") or its place ("table 4")."""
        m = TABLE_LABEL.match(self.caption or "")
        return m.group(0)[:-1] if m else f"table {self.number}"

    @property
    def title(self) -> str:
        """Its caption, quoted and cut (``table "Table 2. …"``), or its place (``table 4``)."""
        return f'table "{_short(self.caption)}"' if self.caption else f"table {self.number}"

    def column_keys(self) -> list[str]:
        """Each column's header text (the non-empty header cells above it, joined by " / ")."""
        width = max((len(r) for r in self.header + self.body), default=0)
        keys = []
        for j in range(width):
            parts: list[str] = []
            for row in self.header:
                if j < len(row) and row[j][0] and (not parts or parts[-1] != row[j][0]):
                    parts.append(row[j][0])
            keys.append(" / ".join(parts))
        return keys


def _span(cell: Tag, attr: str) -> int:
    """A cell's ``rowspan``/``colspan`` (1 when absent or malformed; at most 1000)."""
    try:
        return min(max(int(str(cell.get(attr, 1)).strip()), 1), 1000)
    except ValueError:
        return 1


def _grid(rows: list[Tag]) -> list[list[tuple[str, bool]]]:
    """The cells of ``rows`` as ``(text, is_th)`` per column, ``colspan`` repeated and ``rowspan`` carried down."""
    out: list[list[tuple[str, bool]]] = []
    pending: dict[int, tuple[tuple[str, bool], int]] = {}  # column -> (cell, rows left)
    for tr in rows:
        row: list[tuple[str, bool]] = []
        cells = tr.find_all(["td", "th"], recursive=False)
        k = 0
        while k < len(cells) or len(row) in pending:
            if len(row) in pending:  # a cell from a row above spans this one
                value, left = pending.pop(len(row))
                if left > 1:
                    pending[len(row)] = (value, left - 1)
                row.append(value)
                continue
            cell, k = cells[k], k + 1
            value = (_text(cell), cell.name == "th")
            rowspan = _span(cell, "rowspan")
            for _ in range(_span(cell, "colspan")):
                if rowspan > 1:
                    pending[len(row)] = (value, rowspan - 1)
                row.append(value)
        out.append(row)
    return out


def parse_tables(soup: BeautifulSoup) -> list[Table]:
    """Every ``<table>`` of the page (nested tables too, each on its own), in page order."""
    tables = []
    for i, table in enumerate(soup.find_all("table"), 1):
        caption = next((_text(c) for c in table.find_all("caption") if c.find_parent("table") is table), None)
        if caption is None:
            caption = _figure_caption(table)
        rows = [tr for tr in table.find_all("tr") if tr.find_parent("table") is table]
        head = [tr for tr in rows if tr.parent is not None and tr.parent.name == "thead"]
        if not head:
            for tr in rows:
                cells = tr.find_all(["td", "th"], recursive=False)
                if not cells or any(c.name != "th" for c in cells):
                    break
                head.append(tr)
        body = [tr for tr in rows if tr not in head]
        tables.append(Table(i, caption, _grid(head), _grid(body)))
    return tables


def bare_index(table: Table) -> bool:
    """Whether the first column is pandas' RangeIndex: no header text, and the body cells 0, 1, 2, … in order."""
    if not table.body or (table.column_keys() or [""])[0]:
        return False
    return all(row and row[0][0] == str(i) for i, row in enumerate(table.body))


def table_problems(soup: BeautifulSoup) -> list[str]:
    """Tables without a "Table N." caption, and tables with a bare integer index column."""
    out = []
    for t in parse_tables(soup):
        cols = ", ".join(f'"{_short(c, 30)}"' for c in t.column_keys()[:4] if c)
        where = f" (columns {cols})" if cols else ""
        if t.caption is None:
            out.append(f'table {t.number} has no caption: give it a <caption> (or a <figure> with a <figcaption>) '
                       f'starting like "Table 2."{where}')
        elif not TABLE_LABEL.match(t.caption):
            out.append(f'table {t.number} has no numbered caption: "{_short(t.caption)}" does not start like '
                       f'"Table 2."{where}')
        if bare_index(t):
            out.append(f"{t.title} has a bare integer index column (0, 1, 2, …: pandas' RangeIndex; "
                       f"render it with index=False)")
    return out


# -- 5. missing values ---------------------------------------------------------------------------------
def missing_value_problems(soup: BeautifulSoup) -> list[str]:
    """``None``, ``nan`` or ``NaN`` (whole words) in the visible text."""
    return _grouped(_matches(MISSING, visible_strings(soup)), "visible text", "shows a missing value")


# -- 6. conclusions ------------------------------------------------------------------------------------
def conclusion_problems(soup: BeautifulSoup) -> list[str]:
    """``<h2>`` sections (up to the next ``<h2>``) without an element of class ``conclusion``."""
    sections: list[list] = []  # [heading, has a conclusion]
    for tag in soup.find_all(True):
        if tag.name == "h2":
            sections.append([_text(tag), False])
        elif sections and "conclusion" in (tag.get("class") or []):
            sections[-1][1] = True
    return [f'section "{_short(h)}" has no conclusion (no element of class "conclusion" before the next <h2>)'
            for h, ok in sections if not ok and "contents" not in h.lower()]


# -- 7. one source per number --------------------------------------------------------------------------
def is_number(text: str) -> bool:
    """Whether a cell shows a number (possibly with ±, %, ×, a unit, a range or a note after it)."""
    return bool(NUMBER.match(text))


def table_numbers(table: Table) -> dict[tuple[str, str], str]:
    """``{(row key, column key): cell text}`` for the numeric cells of a table.

    Row key: the leading non-numeric cells of the row joined by " · " (e.g. "explicit · analytical ·
    controlled"); column key: the header text. Tables without a header row, rows with an empty key, cells
    without a column header and keys that occur twice in the table are left out.
    """
    if not table.header:
        return {}
    cols = table.column_keys()
    out: dict[tuple[str, str], str] = {}
    twice: set[tuple[str, str]] = set()
    for row in table.body:
        lead = 0
        while lead < len(row) and not is_number(row[lead][0]):
            lead += 1
        key = " · ".join(text for text, _ in row[:lead] if text)
        if not key:
            continue
        for j in range(lead, len(row)):
            text = row[j][0].replace("−", "-")
            if j >= len(cols) or not cols[j] or not is_number(text):
                continue
            if (key, cols[j]) in out:
                twice.add((key, cols[j]))
            out[(key, cols[j])] = text
    return {k: v for k, v in out.items() if k not in twice}


def number_problems(soup: BeautifulSoup) -> list[str]:
    """Numbers two tables show for the same row and column, with different text."""
    first: dict[tuple[str, str], tuple[str, str]] = {}  # (row, column) -> (value, table name)
    out = []
    for t in parse_tables(soup):
        for (row, col), value in table_numbers(t).items():
            if (row, col) not in first:
                first[(row, col)] = (value, t.name)
            elif first[(row, col)][0] != value:
                v0, name0 = first[(row, col)]
                out.append(f'"{row}" / "{col}": {v0} in {name0} but {value} in {t.name}')
    return out
