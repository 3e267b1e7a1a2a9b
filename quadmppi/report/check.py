"""Checks of a rendered report page: ``python -m quadmppi.report check PAGE.html`` (and ``sections A B``).

The page's structure (tables, images, links, the network, sections) is checked here; the paper's content
rules (size, no development history, captioned figures and tables, no missing values, a conclusion per
section, one source per number) in :mod:`quadmppi.report.content_checks`.
"""

from __future__ import annotations

from pathlib import Path

from quadmppi.report.content_checks import (
    MAX_APPENDIX_BYTES,
    MAX_MAIN_BYTES,
    appendix_pages,
    check_content,
    is_appendix,
    page_limit,
)

__all__ = ["MAX_APPENDIX_BYTES", "MAX_MAIN_BYTES", "appendix_pages", "check_content", "check_html", "check_pages",
           "compare_sections", "is_appendix", "main", "page_limit", "section_headings"]


def check_html(path: str | Path, required_sections: list[str] | None = None,
               required_pages: list[str] | None = None, build_dir: str | Path | None = None,
               content: bool = True) -> list[str]:
    """Problems with a rendered report page.

    No table, no images (both only on the main page: an appendix page, ``appendix-*.html``, may hold
    either alone), broken local links or images, content that needs the network (scripts/styles/images
    from http(s) URLs, and any http(s) URL inside an inline script or a CSS ``url()``/``@import``:
    ``import("https://…")``, ``fetch(…)``, a ``src`` built in JS), missing sections and, with ``content``
    (the default), the paper's content rules (:func:`quadmppi.report.content_checks.check_content`).

    ``required_sections``: words that must each appear in a section heading (<h2>, case-insensitive);
    ``required_pages``: local pages the page must link to. Both default (when neither is given) to
    what the stages that ran require, read from their completion stamps in ``build_dir`` (default
    ``<page's folder>/../build``; see ``quadmppi.pipeline.stamps.page_requirements``): e.g. a dataset
    stage that ran needs a 'Datasets' heading and a link to its own page.
    """
    import re
    from html.parser import HTMLParser

    path = Path(path)
    if not path.exists():
        return [f"{path} does not exist"]
    text = path.read_text(encoding="utf-8")
    if required_sections is None and required_pages is None:
        from quadmppi.pipeline.stamps import page_requirements

        required_sections, required_pages = page_requirements(path, build_dir)
    url = re.compile(r"""https?://[^\s"'`<>)\\]+""", re.I)
    css_url = re.compile(r"""(?:url\(|@import)\s*["']?\s*(https?://[^\s"')]+)""", re.I)

    class P(HTMLParser):
        def __init__(self) -> None:
            super().__init__()
            self.links, self.imgs, self.tables, self.remote = [], [], 0, []
            self.headings, self._in = [], None

        def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
            """Count tables; note images, links, remote sources and the script/style/<h2> being entered."""
            a = dict(attrs)
            if tag == "table":
                self.tables += 1
            if tag == "img":
                self.imgs.append(a.get("src", ""))
            if tag == "a" and a.get("href"):
                self.links.append(a["href"])
            if tag in ("script", "img", "iframe") and re.match(r"\s*(https?:)?//", a.get("src") or ""):
                self.remote.append(a["src"])
            if tag == "link" and re.match(r"\s*(https?:)?//", a.get("href") or ""):
                self.remote.append(a["href"])
            if tag in ("script", "style"):
                self._in = tag
            if tag == "h2":
                self._in = "h2"
                self.headings.append(a.get("id") or "")

        def handle_endtag(self, tag: str) -> None:
            """Leave the script, style or <h2> that ``tag`` closes."""
            if tag == self._in:
                self._in = None

        def handle_data(self, data: str) -> None:
            """Note http(s) URLs inside an inline script or a style; add <h2> text to its heading."""
            if self._in == "script":
                self.remote += [f"{u} (in an inline script)" for u in url.findall(data)]
            elif self._in == "style":
                self.remote += [f"{u} (in a style)" for u in css_url.findall(data)]
            elif self._in == "h2":
                self.headings[-1] += " " + data

    p = P()
    p.feed(text)
    p.close()
    problems = []
    if p.tables == 0 and not is_appendix(path):
        problems.append("no <table> in the page")
    if not p.imgs and not is_appendix(path):
        problems.append("no <img> in the page")
    for src in p.imgs:
        if not src.startswith("data:") and not (path.parent / src).exists():
            problems.append(f"image {src!r} does not exist")
    for href in p.links:
        if re.match(r"[a-z]+:", href) or href.startswith("#"):
            continue
        if not (path.parent / href.split("#")[0]).exists():
            problems.append(f"broken local link {href!r}")
    problems += [f"needs the network: {u}" for u in dict.fromkeys(p.remote)]
    heads = [h.replace("-", " ").lower() for h in p.headings]
    for word in required_sections or ():
        if not any(word.lower() in h for h in heads):
            problems.append(f"missing section: no <h2> heading mentions {word!r}")
    for page in required_pages or ():
        if page not in {h.split("#")[0] for h in p.links}:
            problems.append(f"missing stage page: no link to {page!r}")
    if content:
        problems += [q for q in check_content(path) if q not in problems]
    return problems


def check_pages(path: str | Path, content: bool = True) -> dict[Path, list[str]]:
    """``{page: problems}`` for a page and every appendix page it links (``appendix-*.html``, same folder).

    The page gets :func:`check_html` with the requirements from the build stamps; each appendix page
    :func:`check_html` without required sections or pages. Linked appendix pages that do not exist are
    left out (the page's broken link is reported).
    """
    path = Path(path)
    out = {path: check_html(path, content=content)}
    if path.exists():
        for page in appendix_pages(path):
            if page.exists():
                out[page] = check_html(page, required_sections=[], required_pages=[], content=content)
    return out


def section_headings(path: str | Path) -> list[str]:
    """The text of every section heading (<h2>) of a rendered page, in order (¶ anchors dropped)."""
    from html.parser import HTMLParser

    class _H2(HTMLParser):
        def __init__(self) -> None:
            super().__init__()
            self.out: list[str] = []
            self.cur: list[str] | None = None

        def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
            """Start collecting the text of an <h2>."""
            if tag == "h2":
                self.cur = []

        def handle_endtag(self, tag: str) -> None:
            """Close the current <h2>."""
            if tag == "h2" and self.cur is not None:
                self.out.append(" ".join("".join(self.cur).replace("¶", "").split()))
                self.cur = None

        def handle_data(self, data: str) -> None:
            """Collect heading text."""
            if self.cur is not None:
                self.cur.append(data)

    p = _H2()
    p.feed(Path(path).read_text(encoding="utf-8"))
    return p.out


def compare_sections(built: str | Path, committed: str | Path) -> list[str]:
    """Differences between the section headings of two report pages (empty: the same sections in order).

    CI compares a fresh smoke build with the committed ``report/index.html``, so the committed page
    holds exactly the sections that ``make report`` builds.
    """
    a, b = section_headings(built), section_headings(committed)
    if a == b:
        return []
    only = [f"only in {built}: {h!r}" for h in a if h not in b]
    only += [f"only in {committed}: {h!r}" for h in b if h not in a]
    return only or [f"same sections in another order: {a} vs {b}"]


def main(argv: list[str] | None = None) -> int:
    """``python -m quadmppi.report check PAGE.html`` or ``... sections BUILT.html COMMITTED.html``.

    ``check`` lists the problems of a rendered page and of every appendix page it links, one line per
    problem (``PAGE: problem``); ``sections`` the differences between two pages'
    section headings. Exit 1 on problems, 2 on bad usage.
    """
    import sys

    args = sys.argv[1:] if argv is None else argv
    if len(args) == 3 and args[0] == "sections":
        diffs = compare_sections(args[1], args[2])
        for d in diffs:
            print(f"sections differ: {d}", file=sys.stderr)
        if not diffs:
            print(f"{args[1]} and {args[2]}: the same {len(section_headings(args[1]))} sections")
        return 1 if diffs else 0
    if len(args) != 2 or args[0] != "check":
        print("usage: python -m quadmppi.report check PAGE.html | sections BUILT.html COMMITTED.html", file=sys.stderr)
        return 2
    results = check_pages(args[1])
    for page, problems in results.items():
        for p in problems:
            print(f"{page}: {p}", file=sys.stderr)
        if not problems:
            print(f"{page}: ok (tables, images, links, network, sections, size, captions, conclusions, "
                  f"numbers; no development history or missing values)")
    return 1 if any(results.values()) else 0


if __name__ == "__main__":
    raise SystemExit(main())
