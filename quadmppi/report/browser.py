"""``python -m quadmppi.report.browser PAGE.html --screenshots DIR [--appendices]``: check pages in a real browser.

The static check (:func:`quadmppi.report.check.check_html`) reads the HTML; this one opens the page in
headless Chromium (Debian's ``/usr/bin/chromium``, driven by Playwright's sync API) and fails on what only
a browser sees:

- a console error (``console`` messages of type ``error``) or an uncaught exception (``pageerror``);
- an ``<img>`` (a figure or a GIF animation) that does not decode (``naturalWidth == 0`` once the page
  loaded and the network went idle), and a ``<video>`` whose media failed;
- a request leaving the page's folder: anything but a ``file://`` URL under the folder (or the local
  ``http.server`` with ``--serve``), a ``data:``/``blob:``/``about:`` URL. Such requests are aborted by a
  route, so nothing is sent;
- a missing section: an ``<h2>`` heading holding each required word (default: what the stages that ran
  require, :func:`quadmppi.pipeline.stamps.page_requirements`; ``--require WORDS`` replaces that list);
- a page over its limit (the HTML plus the local files it references or loads): 3 MB for the main page
  (:data:`~quadmppi.report.check.MAX_MAIN_BYTES`), 6 MB for an appendix page ``appendix-*.html``
  (:data:`~quadmppi.report.check.MAX_APPENDIX_BYTES`), the rule of the static check.

It saves a full-page screenshot ``DIR/<page>.png`` and one of the top of the page (the viewport)
``DIR/<page>-top.png``, and prints their paths. With ``--appendices`` it then opens every appendix page the
page links (``<a href="appendix-<name>.html">``, same folder) the same way (no sections required of them).
One line per problem on stderr, ``PAGE: problem``; exit 1 on problems, 2 when the browser cannot be started
(no playwright, no chromium) or on bad usage.

Playwright is imported inside :func:`check_page`, so the package imports without it.
"""

from __future__ import annotations

import argparse
import sys
import threading
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit
from urllib.request import url2pathname

from quadmppi.report.check import MAX_APPENDIX_BYTES, MAX_MAIN_BYTES, appendix_pages, page_limit

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = (
    "--headless",
    "--no-sandbox",  # root in a container
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    # without these Chromium phones home at start-up and this machine's closed network refuses it
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)
"""Flags for Chromium. Playwright's ``launch`` gives every browser a fresh, empty temporary profile
(``--user-data-dir``), removed when the browser closes."""
VIEWPORT = {"width": 1280, "height": 900}
TIMEOUT_MS = 60_000
LOCAL_SCHEMES = ("data:", "blob:", "about:")
"""URLs that never leave the page: inline data, in-page objects, the empty document."""
RESOURCE_ATTRS = {"src", "poster", "data"}
"""Attributes naming a file a page loads (``href`` counts on ``<link>`` only: ``<a href>`` is a link)."""


@dataclass
class BrowserResult:
    """What one browser visit found.

    Attributes:
        problems: one line per problem (empty: the page passed).
        screenshots: the PNG files written.
        blocked: URLs of requests that were aborted before being sent (they left the page's folder).
        responses: URLs that got a response (a blocked URL never does).
        size_bytes: the page's weight (HTML plus local files referenced or loaded).
    """

    problems: list[str] = field(default_factory=list)
    screenshots: list[Path] = field(default_factory=list)
    blocked: list[str] = field(default_factory=list)
    responses: list[str] = field(default_factory=list)
    size_bytes: int = 0


def file_url_path(url: str) -> Path | None:
    """The local path a ``file://`` URL names (query and fragment dropped), or None for another URL."""
    parts = urlsplit(url)
    if parts.scheme != "file":
        return None
    return Path(url2pathname(unquote(parts.path)))


def _under(path: Path, folder: Path) -> bool:
    """Whether ``path`` (resolved, symlinks followed) lies inside ``folder``."""
    return path.resolve().is_relative_to(folder.resolve())


def request_problem(url: str, folder: str | Path, origin: str | None = None) -> str | None:
    """Why a request for ``url`` leaves a page in ``folder`` (None: it stays).

    Args:
        url: the requested URL.
        folder: the page's folder; ``file://`` URLs under it stay.
        origin: the local server's origin (``http://127.0.0.1:PORT``) when the page is served; its URLs stay.

    Returns:
        None for ``data:``/``blob:``/``about:`` URLs, files under ``folder`` and the local server's URLs;
        otherwise a short reason.
    """
    if url.startswith(LOCAL_SCHEMES):
        return None
    path = file_url_path(url)
    if path is not None:
        return None if _under(path, folder) else "a file outside the page's folder"
    if origin is not None:
        parts, own = urlsplit(url), urlsplit(origin)
        if (parts.scheme, parts.netloc) == (own.scheme, own.netloc):
            return None
    scheme = urlsplit(url).scheme or "?"
    return f"a {scheme} request leaving the page's folder"


class _Refs(HTMLParser):
    """Collects the resource URLs of a page (``src``, ``poster``, ``<object data>``, ``<link href>``)."""

    def __init__(self) -> None:
        super().__init__()
        self.urls: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        """Note the resource attributes of a tag."""
        for name, value in attrs:
            if value and (name in RESOURCE_ATTRS or (tag == "link" and name == "href")):
                self.urls.append(value.strip())


def local_references(page: str | Path) -> list[Path]:
    """The existing local files ``page`` references as resources (each once, in page order).

    Relative URLs resolve against the page's folder and ``file://`` URLs name their file; ``data:``,
    ``http(s):``, fragments and other schemes are no files. Files outside the folder count too (their
    request is a problem of its own).
    """
    page = Path(page)
    parser = _Refs()
    parser.feed(page.read_text(encoding="utf-8", errors="replace"))
    out: list[Path] = []
    for url in parser.urls:
        parts = urlsplit(url)
        if parts.scheme == "file":
            path = Path(url2pathname(unquote(parts.path)))
        elif parts.scheme or parts.netloc or not parts.path:  # data:, http(s):, //host, '#frag'
            continue
        else:
            path = page.parent / url2pathname(unquote(parts.path))
        path = path.resolve()
        if path.is_file() and path != page.resolve() and path not in out:
            out.append(path)
    return out


def page_size(page: str | Path, loaded: Iterable[str | Path] = ()) -> tuple[int, list[Path]]:
    """``(bytes, files)``: the page's HTML plus every local file it references or ``loaded``, each once.

    Args:
        page: the HTML file.
        loaded: further local files the browser fetched (e.g. from a script); missing ones are skipped.
    """
    page = Path(page).resolve()
    files = [page, *local_references(page)]
    for f in loaded:
        p = Path(f).resolve()
        if p.is_file() and p not in files:
            files.append(p)
    return sum(f.stat().st_size for f in files), files


def missing_sections(headings: Sequence[str], required: Iterable[str]) -> list[str]:
    """The required words that no heading holds (case-insensitive substring match)."""
    low = [h.lower() for h in headings]
    return [w for w in required if not any(w.lower() in h for h in low)]


def default_sections(page: str | Path) -> list[str]:
    """The section words the stages that ran require of ``page`` (from the stamps in the ``build/`` beside it)."""
    from quadmppi.pipeline.stamps import page_requirements

    return page_requirements(page)[0]


@contextmanager
def _serve(folder: Path) -> Iterator[str]:
    """Serve ``folder`` on ``127.0.0.1`` (a free port) in a thread; yields the origin ``http://127.0.0.1:PORT``."""
    from functools import partial
    from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer

    class Quiet(SimpleHTTPRequestHandler):
        def log_message(self, format: str, *args: object) -> None:
            """Log nothing."""

    server = ThreadingHTTPServer(("127.0.0.1", 0), partial(Quiet, directory=str(folder)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


# Runs in the page: make lazy images load, wait (bounded) for every image to decode, then list the
# images that did not and the media elements that failed.
_IMAGES_JS = """
async () => {
  const imgs = Array.from(document.images);
  for (const img of imgs) { if (img.loading === "lazy") img.loading = "eager"; }
  const settle = img => img.complete && img.naturalWidth > 0 ? Promise.resolve()
      : img.decode().catch(() => {});
  await Promise.race([Promise.all(imgs.map(settle)), new Promise(r => setTimeout(r, 15000))]);
  const broken = imgs.filter(img => img.naturalWidth === 0).map(img => ({
      src: img.currentSrc || img.src || "", attr: img.getAttribute("src") || ""}));
  const media = Array.from(document.querySelectorAll("video, audio")).filter(m => m.error)
      .map(m => ({src: m.currentSrc || m.src || "", attr: "media error " + m.error.code}));
  return {broken, media, total: imgs.length};
}
"""


def _short(url: str, limit: int = 120) -> str:
    """A URL cut to ``limit`` characters (data: URLs are long)."""
    return url if len(url) <= limit else url[: limit - 1] + "…"


def check_page(page: str | Path, screenshots: str | Path | None = None, required: Sequence[str] | None = None,
               serve: bool = False, max_bytes: int | None = None, executable: str = CHROMIUM) -> BrowserResult:
    """Open ``page`` in headless Chromium and list its problems (see the module docstring).

    Args:
        page: the HTML file.
        screenshots: folder for ``<page>.png`` (full page) and ``<page>-top.png`` (viewport); None: none.
        required: words that must each appear in an ``<h2>``; None: :func:`default_sections`.
        serve: load the page from a local ``http.server`` on 127.0.0.1 (bound to the page's folder) instead
            of a ``file://`` URL.
        max_bytes: the heaviest page allowed; None: :func:`~quadmppi.report.check.page_limit` (3 MB for the
            main page, 6 MB for an ``appendix-*.html`` page).
        executable: the Chromium binary.

    Returns:
        The problems, the screenshots written and the requests blocked.

    Raises:
        RuntimeError: playwright is not installed or the browser does not start.
    """
    try:
        from playwright.sync_api import Error as PlaywrightError
        from playwright.sync_api import sync_playwright
    except ImportError as exc:
        raise RuntimeError(f"playwright is not installed ({exc}); run: .venv/bin/pip install -r environment.lock") \
            from None
    page = Path(page).resolve()
    folder = page.parent
    result = BrowserResult()
    if not page.is_file():
        result.problems.append("the page does not exist (build it first: make report, or make smoke)")
        return result
    if not Path(executable).exists():
        raise RuntimeError(f"{executable} not found; install Debian's chromium: apt-get install -y chromium")
    required = list(default_sections(page) if required is None else required)

    with _serve(folder) if serve else _nothing() as origin:
        url = f"{origin}/{page.name}" if origin else page.as_uri()
        console: list[tuple[str, str]] = []  # (text, url of its location)
        errors: list[str] = []
        loaded: list[Path] = []

        def on_route(route: object) -> None:
            """Abort a request leaving the folder (nothing is sent); let the others through."""
            req_url = route.request.url
            why = request_problem(req_url, folder, origin)
            if why is None:
                route.continue_()
                return
            result.blocked.append(req_url)
            result.problems.append(f"request blocked ({why}): {_short(req_url)}")
            route.abort("blockedbyclient")

        def on_request(request: object) -> None:
            """Note the local files the page loads (for the size)."""
            path = file_url_path(request.url)
            if path is None and origin and request.url.startswith(origin + "/"):
                path = folder / url2pathname(unquote(urlsplit(request.url).path.lstrip("/")))
            if path is not None:
                loaded.append(path)

        def on_console(msg: object) -> None:
            """Keep the console errors."""
            if msg.type == "error":
                console.append((msg.text, (msg.location or {}).get("url", "")))

        with sync_playwright() as pw:
            try:
                browser = pw.chromium.launch(executable_path=executable, args=list(CHROMIUM_ARGS), headless=True)
            except PlaywrightError as exc:
                raise RuntimeError(f"chromium ({executable}) did not start: {str(exc).splitlines()[0]}") from None
            try:
                context = browser.new_context(viewport=VIEWPORT, service_workers="block")
                tab = context.new_page()
                # registered on the context: also covers requests from workers and frames
                context.route("**/*", on_route)
                tab.on("request", on_request)
                tab.on("response", lambda r: result.responses.append(r.url))
                tab.on("console", on_console)
                tab.on("pageerror", lambda exc: errors.append(str(exc).splitlines()[0] if str(exc) else repr(exc)))
                tab.goto(url, wait_until="load", timeout=TIMEOUT_MS)
                try:
                    tab.wait_for_load_state("networkidle", timeout=TIMEOUT_MS)
                except PlaywrightError:
                    result.problems.append(f"the network did not go idle within {TIMEOUT_MS // 1000} s")
                images = tab.evaluate(_IMAGES_JS)
                headings = tab.eval_on_selector_all("h2", "els => els.map(e => e.textContent || '')")
                if screenshots is not None:
                    out = Path(screenshots)
                    out.mkdir(parents=True, exist_ok=True)
                    full, top = out / f"{page.stem}.png", out / f"{page.stem}-top.png"
                    tab.screenshot(path=str(full), full_page=True, timeout=TIMEOUT_MS)
                    tab.evaluate("window.scrollTo(0, 0)")
                    tab.screenshot(path=str(top), full_page=False, timeout=TIMEOUT_MS)
                    result.screenshots += [full, top]
            finally:
                browser.close()

    blocked = set(result.blocked)
    broken_urls = {b["src"] for b in images["broken"] + images["media"]}
    for b in images["broken"] + images["media"]:
        if b["src"] in blocked:  # reported as a blocked request
            continue
        what = b["attr"] if b["attr"] and not b["attr"].startswith("data:") else _short(b["src"] or "(no src)", 60)
        result.problems.append(f"image does not decode: {what}")
    for text, where in console:
        if text.startswith("Failed to load resource") and (where in blocked or where in broken_urls):
            continue  # the failed load of a blocked request or a broken image, already reported
        result.problems.append(f"console error: {text.strip()}" + (f" ({_short(where)})" if where else ""))
    result.problems += [f"uncaught exception: {e}" for e in errors]
    result.problems += [f"missing section: no <h2> heading holds {w!r}" for w in missing_sections(headings, required)]
    result.size_bytes, files = page_size(page, loaded)
    too_large = size_problem(page, result.size_bytes, len(files), max_bytes)
    if too_large:
        result.problems.append(too_large)
    return result


def size_problem(page: str | Path, size: int, files: int, max_bytes: int | None = None) -> str | None:
    """The problem of a page weighing ``size`` bytes in ``files`` files (None: within its limit).

    Args:
        page: the HTML file (its name picks the limit).
        size: the weight of the HTML plus the local files it references or loads.
        files: how many files that is.
        max_bytes: the limit; None: :func:`~quadmppi.report.check.page_limit` (3 MB for the main page, 6 MB for
            an ``appendix-*.html`` page).
    """
    limit = page_limit(page) if max_bytes is None else max_bytes
    if size <= limit:
        return None
    return (f"page too large: {size / 1e6:.1f} MB > {limit / 1e6:g} MB "
            f"({files} file{'s' if files != 1 else ''}: the HTML and what it references)")


@contextmanager
def _nothing() -> Iterator[None]:
    """A context that yields None (no local server)."""
    yield None


def main(argv: Sequence[str] | None = None) -> int:
    """The command line: problems on stderr (``PAGE: problem``), the screenshots' paths on stdout.

    Args:
        argv: the arguments (default ``sys.argv[1:]``).

    Returns:
        0 if every page passed, 1 on problems, 2 when the browser could not be run.
    """
    ap = argparse.ArgumentParser(prog="python -m quadmppi.report.browser",
                                 description="Check a rendered report page (and its appendix pages) in headless "
                                             "Chromium.")
    ap.add_argument("page", help="the HTML page, e.g. smoke/report/index.html")
    ap.add_argument("--screenshots", metavar="DIR", help="write <page>.png and <page>-top.png here (for each page)")
    ap.add_argument("--require", action="append", metavar="WORDS",
                    help="an <h2> of the page must hold WORDS (repeatable; replaces the default from the build "
                         "stamps; appendix pages need none)")
    ap.add_argument("--serve", action="store_true", help="load the page from a 127.0.0.1 http.server, not file://")
    ap.add_argument("--max-mb", type=float, default=None,
                    help=f"largest page in MB, for every page (default {MAX_MAIN_BYTES / 1e6:g} for the main page, "
                         f"{MAX_APPENDIX_BYTES / 1e6:g} for an appendix-*.html page)")
    ap.add_argument("--appendices", action="store_true",
                    help="also open every appendix page the page links (appendix-<name>.html in its folder)")
    args = ap.parse_args(sys.argv[1:] if argv is None else list(argv))
    pages: list[tuple[str, list[str] | None]] = [(args.page, args.require)]
    if args.appendices and Path(args.page).is_file():
        pages += [(str(p), []) for p in appendix_pages(args.page)]
    max_bytes = None if args.max_mb is None else int(args.max_mb * 1e6)
    failed = False
    for page, required in pages:
        try:
            res = check_page(page, args.screenshots, required, serve=args.serve, max_bytes=max_bytes)
        except RuntimeError as exc:
            print(f"{page}: {exc}", file=sys.stderr)
            return 2
        for shot in res.screenshots:
            print(f"screenshot: {shot}")
        for p in res.problems:
            print(f"{page}: {p}", file=sys.stderr)
        if not res.problems:
            print(f"{page}: ok in Chromium ({res.size_bytes / 1e6:.1f} MB, no console errors, every image "
                  f"decodes, no request leaves its folder)")
        failed = failed or bool(res.problems)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
