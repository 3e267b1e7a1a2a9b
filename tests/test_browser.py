"""The browser check of a rendered page (quadmppi.report.browser): its pure parts (which requests leave the
page's folder, the page's weight, the required sections) without a browser, and one end-to-end run in
headless Chromium on tiny generated pages (skipped without /usr/bin/chromium or playwright)."""

from __future__ import annotations

import http.server
import json
import threading
from pathlib import Path

import pytest

from quadmppi.report import browser

PNG = ("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mP8z8BQDwAEhQGAhKmMIQAAAABJRU5ErkJggg==")
GOOD = f'<html><body><h2>Table 1</h2><img src="data:image/png;base64,{PNG}"></body></html>'
BAD = (f'<html><body><h2>Table 1</h2><img src="data:image/png;base64,{PNG}"><img src="missing.png">'
       '<script>console.error("x")</script><img src="https://example.com/a.png"></body></html>')


# -- which requests leave the page's folder ------------------------------------------------------------
def test_data_and_in_page_urls_stay(tmp_path):
    assert browser.request_problem(f"data:image/png;base64,{PNG}", tmp_path) is None
    assert browser.request_problem("blob:file:///1234", tmp_path) is None
    assert browser.request_problem("about:blank", tmp_path) is None


def test_files_under_the_folder_stay_and_files_outside_leave(tmp_path):
    page = tmp_path / "report"
    (page / "sub").mkdir(parents=True)
    assert browser.request_problem((page / "index.html").as_uri(), page) is None
    assert browser.request_problem((page / "sub" / "a b.png").as_uri() + "?v=1#x", page) is None
    assert browser.request_problem((page / "sub" / "a%20b.png").as_uri(), page) is None
    assert "outside" in browser.request_problem((tmp_path / "secret.txt").as_uri(), page)
    assert "outside" in browser.request_problem((page / ".." / "x.png").as_uri(), page)
    assert "outside" in browser.request_problem("file:///etc/passwd", page)
    # a sibling folder whose name starts like the page's is outside
    assert browser.request_problem((tmp_path / "report2" / "a.png").as_uri(), page) is not None


def test_http_and_https_leave_unless_they_are_the_local_server(tmp_path):
    for url in ("https://example.com/a.png", "http://example.com/a.png", "http://127.0.0.1:8000/a.png",
                "https://cdnjs.cloudflare.com/ajax/libs/mermaid/11.10.0/mermaid.esm.min.mjs", "ws://localhost/x"):
        assert browser.request_problem(url, tmp_path) is not None, url
    own = "http://127.0.0.1:8123"
    assert browser.request_problem(f"{own}/index.html", tmp_path, own) is None
    assert browser.request_problem("http://127.0.0.1:8124/index.html", tmp_path, own) is not None
    assert "https" in browser.request_problem("https://127.0.0.1:8123/a", tmp_path, own)


# -- the page's weight ---------------------------------------------------------------------------------
def test_page_size_counts_the_html_and_the_local_files_it_references_once(tmp_path):
    (tmp_path / "img").mkdir()
    (tmp_path / "img" / "a b.png").write_bytes(b"x" * 100)
    (tmp_path / "s.css").write_bytes(b"y" * 10)
    (tmp_path / "v.mp4").write_bytes(b"z" * 1000)
    (tmp_path / "other.html").write_bytes(b"w" * 5000)  # only linked: not part of this page's weight
    (tmp_path / "loaded.json").write_bytes(b"j" * 7)
    html = (f'<img src="img/a%20b.png"><img src="img/a b.png"><img src="{(tmp_path / "img" / "a b.png").as_uri()}">'
            '<link rel="stylesheet" href="s.css"><video poster="missing.png" src="v.mp4"></video>'
            f'<img src="data:image/png;base64,{PNG}"><img src="https://example.com/a.png">'
            '<a href="other.html">next</a><a href="#top">top</a>')
    page = tmp_path / "index.html"
    page.write_text(html)
    n, files = browser.page_size(page)
    assert n == len(html) + 100 + 10 + 1000
    assert {f.name for f in files} == {"index.html", "a b.png", "s.css", "v.mp4"}
    n2, files2 = browser.page_size(page, loaded=[tmp_path / "loaded.json", tmp_path / "s.css", tmp_path / "gone"])
    assert n2 == n + 7 and len(files2) == 5


def test_the_size_limit_is_the_static_checks_rule_3_mb_main_6_mb_appendix(tmp_path):
    from quadmppi.report import check

    assert (browser.MAX_MAIN_BYTES, browser.MAX_APPENDIX_BYTES) == (check.MAX_MAIN_BYTES, check.MAX_APPENDIX_BYTES) \
        == (3_000_000, 6_000_000)
    main, appendix = tmp_path / "index.html", tmp_path / "appendix-videos.html"
    assert browser.size_problem(main, 3_000_000, 1) is None
    assert browser.size_problem(main, 4_000_000, 2) == "page too large: 4.0 MB > 3 MB (2 files: the HTML and what " \
        "it references)"
    assert browser.size_problem(appendix, 4_000_000, 2) is None
    assert browser.size_problem(appendix, 6_500_000, 1).startswith("page too large: 6.5 MB > 6 MB (1 file:")
    assert browser.size_problem(appendix, 20, 1, max_bytes=10).startswith("page too large")


def test_with_appendices_the_command_line_opens_every_linked_appendix_page(tmp_path, monkeypatch, capsys):
    (tmp_path / "appendix-a.html").write_text(GOOD)
    (tmp_path / "appendix-b.html").write_text(GOOD)
    page = tmp_path / "index.html"
    page.write_text(GOOD + '<a href="appendix-a.html">A</a><a href="appendix-b.html#x">B</a>'
                    '<a href="./appendix-a.html">again</a><a href="other.html">o</a>'
                    '<a href="https://example.com/appendix-c.html">c</a>')
    calls = []

    def fake(p, screenshots=None, required=None, serve=False, max_bytes=None, executable=browser.CHROMIUM):
        calls.append((Path(p).name, required, max_bytes))
        shot = Path(screenshots) / f"{Path(p).stem}.png"
        problems = ["console error: x"] if Path(p).name == "appendix-b.html" else []
        return browser.BrowserResult(problems=problems, screenshots=[shot], size_bytes=10)

    monkeypatch.setattr(browser, "check_page", fake)
    shots = tmp_path / "shots"
    assert browser.main([str(page), "--screenshots", str(shots), "--require", "Table 1"]) == 0
    assert calls == [("index.html", ["Table 1"], None)]
    capsys.readouterr()
    calls.clear()
    assert browser.main([str(page), "--screenshots", str(shots), "--appendices", "--max-mb", "2"]) == 1
    assert calls == [("index.html", None, 2_000_000), ("appendix-a.html", [], 2_000_000),
                     ("appendix-b.html", [], 2_000_000)]
    out, err = capsys.readouterr()
    assert err.strip().splitlines() == [f"{tmp_path / 'appendix-b.html'}: console error: x"]
    for name in ("index", "appendix-a", "appendix-b"):
        assert f"screenshot: {shots / name}.png" in out
    assert f"{tmp_path / 'appendix-a.html'}: ok in Chromium" in out and f"{page}: ok in Chromium" in out


def test_missing_sections_and_the_default_from_the_stamps(tmp_path):
    assert browser.missing_sections(["Table 1, extended¶", "Provenance"], ["table 1", "Provenance", "Abstract"]) \
        == ["Abstract"]
    report, build = tmp_path / "report", tmp_path / "build"
    report.mkdir()
    build.mkdir()
    (report / "index.html").write_text(GOOD)
    assert browser.default_sections(report / "index.html") == []
    stamp = {"format": 1, "stage": "03_evaluate", "html": str((report / "03_evaluate.html").resolve())}
    (build / "03_evaluate.done").write_text(json.dumps(stamp))
    from quadmppi.pipeline.stamps import sections_for

    # the evaluation stage's words (stamps.SECTIONS, e.g. "Table 1"), read from its stamp
    assert "Table 1" in browser.default_sections(report / "index.html")
    assert browser.default_sections(report / "index.html") == list(sections_for("03_evaluate"))


def test_without_playwright_the_module_imports_and_the_check_says_what_to_install(tmp_path, monkeypatch, capsys):
    import subprocess
    import sys

    code = "import sys; sys.modules['playwright'] = None; import quadmppi.report.browser"
    subprocess.run([sys.executable, "-c", code], check=True)
    monkeypatch.setitem(sys.modules, "playwright", None)
    monkeypatch.setitem(sys.modules, "playwright.sync_api", None)
    page = tmp_path / "index.html"
    page.write_text(GOOD)
    with pytest.raises(RuntimeError, match="pip install -r environment.lock"):
        browser.check_page(page)
    assert browser.main([str(page)]) == 2
    assert "playwright is not installed" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        browser.main([])
    assert exc.value.code == 2


# -- in headless Chromium ------------------------------------------------------------------------------
def _need_browser() -> None:
    if not Path(browser.CHROMIUM).exists():
        pytest.skip(f"{browser.CHROMIUM} not installed (apt-get install -y chromium)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError as exc:
        pytest.skip(f"playwright does not import: {exc}")


class _Counter(http.server.BaseHTTPRequestHandler):
    hits: list[str] = []

    def do_GET(self):
        _Counter.hits.append(self.path)
        self.send_response(404)
        self.end_headers()

    def log_message(self, *args):
        pass


def test_in_chromium_a_good_page_passes_and_a_bad_page_reports_its_three_problems(tmp_path, capsys):
    _need_browser()
    (tmp_path / "good").mkdir()
    (tmp_path / "bad").mkdir()
    good, bad = tmp_path / "good" / "index.html", tmp_path / "bad" / "index.html"
    good.write_text(GOOD)
    bad.write_text(BAD)

    shots = tmp_path / "shots"
    assert browser.main([str(good), "--screenshots", str(shots), "--require", "Table 1"]) == 0
    out = capsys.readouterr().out
    for name in ("index.png", "index-top.png"):
        assert f"screenshot: {shots / name}" in out
        assert (shots / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "ok in Chromium" in out

    res = browser.check_page(bad, required=["Table 1"])
    assert len(res.problems) == 3, res.problems
    assert any(p.startswith("console error: x") for p in res.problems)
    assert "image does not decode: missing.png" in res.problems
    assert any(p.startswith("request blocked") and "https://example.com/a.png" in p for p in res.problems)
    # the https request was aborted by the route: it never got a response
    assert res.blocked == ["https://example.com/a.png"]
    assert not [u for u in res.responses if u.startswith("https:")]
    assert browser.main([str(bad), "--require", "Table 1", "--require", "Provenance"]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 4 and "'Provenance'" in err

    # a blocked request is not sent: a server on 127.0.0.1 that the page points at sees nothing
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Counter)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        port = server.server_address[1]
        leak = tmp_path / "good" / "leak.html"
        leak.write_text(f'<h2>Table 1</h2><img src="http://127.0.0.1:{port}/a.png">'
                        f'<script>fetch("http://127.0.0.1:{port}/f").catch(() => {{}})</script>')
        res = browser.check_page(leak, required=["Table 1"])
    finally:
        server.shutdown()
        server.server_close()
    assert _Counter.hits == []
    assert sorted(res.blocked) == [f"http://127.0.0.1:{port}/a.png", f"http://127.0.0.1:{port}/f"]
    assert len(res.problems) == 2, res.problems

    # served from a local http.server instead of file://, with a size limit the page exceeds
    res = browser.check_page(good, required=["Table 1"], serve=True, max_bytes=10)
    assert res.blocked == [] and len(res.problems) == 1 and res.problems[0].startswith("page too large")
