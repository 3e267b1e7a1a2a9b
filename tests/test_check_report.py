"""The report's content checks (quadmppi.report.content_checks, through quadmppi.report.check): a small page
that follows the paper's rules passes every check, and for each check a page that breaks it fails with the
problem named."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from quadmppi.report import check as report
from quadmppi.report import content_checks as cc

PNG = "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mP8z8BQDwAEhQGAhKmMIQAAAABJRU5ErkJggg=="
CONCLUSION = '<p class="conclusion"><strong>Conclusion.</strong> The learned model tracks as well.</p>'


def figure(caption: str = "Figure 1. Tracking error over time.", alt: str = "position error against time",
           src: str = f"data:image/png;base64,{PNG}") -> str:
    return f'<figure><img alt="{alt}" src="{src}"/><figcaption>{caption}</figcaption></figure>'


def table(caption: str | None = "Table 1. Mean position error.", rows: list[tuple[str, ...]] | None = None,
          header: tuple[str, ...] = ("physics", "model", "mean pos. error (m)")) -> str:
    rows = rows if rows is not None else [("explicit", "mlp-paper", "1.09"), ("explicit", "analytical", "0.50")]
    cap = f"<caption>{caption}</caption>" if caption is not None else ""
    head = "".join(f"<th>{h}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def page(body: str) -> str:
    return (f"<!DOCTYPE html><html><head><title>MPPI with learned dynamics</title><style>p {{ margin: 0 }}</style>"
            f"</head><body><main>{body}</main><script>var x = null;</script></body></html>")


GOOD_MAIN = page(
    '<h1>MPPI with learned dynamics</h1><h2 id="Contents">Contents</h2><ul><li><a href="#Results">Results</a></li></ul>'
    '<h2 id="Results">1 · Results<a class="anchor-link" href="#Results">¶</a></h2>'
    f'<p>NanoBench flights, Nanobench logs and nano drones; none crashed.</p>{table()}{CONCLUSION}'
    f'<h2 id="Figure-8">2 · Figure-8 tracking</h2><div class="jp-Cell" id="cell-id=9130e3ad">{figure()}</div>'
    f'<div>{CONCLUSION}</div><p>Details: <a href="appendix-datasets.html">Appendix A</a>.</p>')
GOOD_APPENDIX = page(f'<h2>A · Datasets</h2>{figure("Figure A1: The dataset.")}{CONCLUSION}')


def write(folder: Path, html: str, name: str = "index.html") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(html, encoding="utf-8")
    return path


def content(tmp_path: Path, body: str, name: str = "index.html") -> list[str]:
    """The content problems of a page holding ``body``."""
    return cc.check_content(write(tmp_path / "report", page(body), name))


def one_of(problems: list[str], text: str) -> str:
    hits = [p for p in problems if text in p]
    assert hits, f"{text!r} not among {problems}"
    return hits[0]


@pytest.fixture
def good(tmp_path: Path) -> Path:
    """The good main page and its appendix page in tmp_path/report (no build stamps beside it)."""
    write(tmp_path / "report", GOOD_APPENDIX, "appendix-datasets.html")
    return write(tmp_path / "report", GOOD_MAIN)


# -- a good page passes everything -------------------------------------------------------------------------
def test_a_good_page_and_its_appendix_pass_every_check(good, capsys):
    assert cc.check_content(good) == []
    assert report.check_html(good) == []
    assert report.check_content(good.parent / "appendix-datasets.html") == []
    assert report.appendix_pages(good) == [good.parent / "appendix-datasets.html"]
    assert report.main(["check", str(good)]) == 0
    out = capsys.readouterr().out
    assert f"{good}: ok" in out and f"{good.parent / 'appendix-datasets.html'}: ok" in out


def test_the_command_line_checks_every_linked_appendix_page(good, capsys):
    appendix = good.parent / "appendix-datasets.html"
    write(good.parent, page("<h2>A · Datasets</h2><p>No conclusion here.</p>"), appendix.name)  # no table, no img
    assert report.main(["check", str(good)]) == 1
    captured = capsys.readouterr()
    assert captured.err.strip().splitlines() == [
        f'{appendix}: section "A · Datasets" has no conclusion (no element of class "conclusion" before the next <h2>)']
    assert f"{good}: ok" in captured.out
    # a linked appendix page that is missing is the main page's broken link
    appendix.unlink()
    problems = report.check_pages(good)
    assert problems == {good: ["broken local link 'appendix-datasets.html'"]}
    res = subprocess.run([sys.executable, "-m", "quadmppi.report", "check", str(good)], capture_output=True, text=True)
    assert res.returncode == 1 and "broken local link 'appendix-datasets.html'" in res.stderr


def test_check_html_runs_the_content_checks_unless_told_not_to(good):
    path = write(good.parent, GOOD_MAIN.replace(CONCLUSION, "", 1))
    problem = 'section "1 · Results" has no conclusion'
    assert one_of(report.check_html(path), problem)
    assert not [p for p in report.check_html(path, content=False) if problem in p]
    assert report.check_html(path, content=False) == []


# -- 1. page size --------------------------------------------------------------------------------------
def test_a_main_page_over_3_mb_fails_and_an_appendix_page_may_weigh_6_mb(tmp_path):
    big = "A" * 3_100_000
    assert one_of(content(tmp_path, figure(src=f"data:image/png;base64,{big}")),
                  "page too large: 3.1 MB > 3 MB for the main page (1 file:")
    # local files the page references count: a 4 MB image is too much for the main page, not for an appendix
    folder = tmp_path / "report"
    (folder / "flight.gif").write_bytes(b"\0" * 4_000_000)
    problems = content(tmp_path, figure(src="flight.gif"))
    assert one_of(problems, "page too large: 4.0 MB > 3 MB for the main page (2 files:")
    assert not [p for p in content(tmp_path, figure(src="flight.gif"), "appendix-videos.html") if "too large" in p]
    (folder / "flight.gif").write_bytes(b"\0" * 6_100_000)
    assert one_of(content(tmp_path, figure(src="flight.gif"), "appendix-videos.html"),
                  "page too large: 6.1 MB > 6 MB for an appendix page")
    assert (cc.page_limit(folder / "index.html"), cc.page_limit(folder / "appendix-videos.html")) == (
        report.MAX_MAIN_BYTES, report.MAX_APPENDIX_BYTES) == (3_000_000, 6_000_000)


# -- 2. no development history --------------------------------------------------------------------------
def test_session_in_the_visible_text_fails(tmp_path):
    problems = content(tmp_path, "<p>As measured in ses" "sion 12, the error halves.</p>")
    assert one_of(problems, 'visible text mentions "ses' 'sion 12"')
    assert one_of(content(tmp_path, "<p>Two Sessions later it was fixed.</p>"), 'visible text mentions "Sessions"')


def test_session_in_an_alt_or_a_title_or_a_cell_id_fails(tmp_path):
    problems = content(tmp_path, figure(alt="the error of ses" "sion 12"))
    assert one_of(problems, 'alt of <img> mentions "ses' 'sion 12"')
    problems = content(tmp_path, '<p title="from ses' 'sion 3">x</p>')
    assert one_of(problems, 'title of <p> mentions "ses' 'sion 3"')
    problems = content(tmp_path, '<div class="jp-Cell" id="cell-id=realistic-session16">x</div>')
    assert one_of(problems, 'id "cell-id=realistic-session16" mentions "session16"')


def test_an_issue_number_fails(tmp_path):
    assert one_of(content(tmp_path, "<p>The 1.25× target of iss" "ue 13 is met.</p>"),
                  'visible text mentions "iss' 'ue 13"')
    assert one_of(content(tmp_path, "<p>(see iss" "ue #7)</p>"), 'visible text mentions "iss' 'ue #7"')
    assert one_of(content(tmp_path, "<p>Iss" "ues 13–16 added rows.</p>"), 'visible text mentions "Iss' 'ues 13–16"')
    assert one_of(content(tmp_path, '<h3 id="issue-13-rows">Rows</h3>'), 'id "issue-13-rows" mentions "issue-13"')


def test_history_words_that_are_not_shown_or_are_other_words_pass(tmp_path):
    body = ("<p>An obsession with tiss" "ue 3 samples; a known issue; Sessile drops.</p><!-- ses" "sion 12 -->"
            "<script>const scope = 'session'; // iss" "ue 13</script><style>.session-12 { color: red }</style>")
    assert [p for p in content(tmp_path, body) if "mentions" in p] == []


# -- 3. images -----------------------------------------------------------------------------------------
def test_the_default_alt_text_fails(tmp_path):
    problems = content(tmp_path, figure() + figure("Figure 2. Another.", alt=cc.DEFAULT_ALT))
    assert one_of(problems, "figure 2 has the default alt text")
    assert not [p for p in problems if p.startswith("figure 1 ")]
    assert one_of(content(tmp_path, figure(alt="  ")), "figure 1 has no alt text")
    assert one_of(content(tmp_path, f'<figure><img src="data:image/png;base64,{PNG}"><figcaption>Figure 1. x'
                                    '</figcaption></figure>'), "figure 1 has no alt text")


def test_an_image_without_a_numbered_caption_fails(tmp_path):
    bare = f'<div class="jp-RenderedImage"><img alt="a plot" src="data:image/png;base64,{PNG}"></div>'
    assert one_of(content(tmp_path, bare), "figure 1 is not in a <figure> with a <figcaption>")
    assert one_of(content(tmp_path, figure("Tracking error over time.")),
                  'figure 1 has no numbered caption: its <figcaption> "Tracking error over time."')
    assert one_of(content(tmp_path, figure("Figure three. x")), "figure 1 has no numbered caption")
    for ok in ("Figure 3. x", "Figure A2: x", "Video 1. A flight.", "Figure 12. x"):
        assert [p for p in content(tmp_path, figure(ok)) if "figure 1" in p] == [], ok


# -- 4. tables -----------------------------------------------------------------------------------------
def test_a_table_without_a_numbered_caption_fails(tmp_path):
    assert one_of(content(tmp_path, table(caption=None)), 'table 1 has no caption: give it a <caption>')
    assert one_of(content(tmp_path, table(caption="Mean position error.")),
                  'table 1 has no numbered caption: "Mean position error."')
    # a <figure> whose <figcaption> is the table's label also captions it
    fig = f"<figure><figcaption>Table B3. Errors.</figcaption>{table(caption=None)}</figure>"
    assert [p for p in content(tmp_path, fig) if "table 1" in p] == []


def _pandas(df_html: str, label: str = "Table 2. Per-episode errors.") -> str:
    return f"<figure><figcaption>{label}</figcaption>{df_html}</figure>"


def test_a_pandas_range_index_column_fails_and_index_false_passes(tmp_path):
    df = pd.DataFrame({"episode seed": [7, 8, 9], "mean pos. error (m)": [0.011, 0.012, 0.013]})
    problems = content(tmp_path, _pandas(df.to_html()))
    assert one_of(problems, 'table "Table 2. Per-episode errors." has a bare integer index column')
    assert content(tmp_path, _pandas(df.to_html(index=False))) == [], "index=False must pass"
    # the same through a Styler (its own <caption>), and an index with labels passes
    assert one_of(content(tmp_path, df.style.set_caption("Table 3. Styled.").to_html()),
                  'table "Table 3. Styled." has a bare integer index column')
    assert content(tmp_path, df.style.set_caption("Table 3. Styled.").hide(axis="index").to_html()) == []
    assert content(tmp_path, _pandas(df.set_index("episode seed").to_html())) == []


# -- 5. None / nan -------------------------------------------------------------------------------------
def test_nan_or_none_in_the_visible_text_fails(tmp_path):
    rows = [("explicit", "mlp-paper", "nan"), ("explicit", "analytical", "0.50")]
    problems = content(tmp_path, table(rows=rows))
    assert one_of(problems, 'visible text shows a missing value "nan"')
    assert one_of(content(tmp_path, "<p>The ratio is NaN here.</p>"), '"NaN": "The ratio is NaN here."')
    assert one_of(content(tmp_path, "<p>Q: None</p>"), 'visible text shows a missing value "None"')
    ok = "<p>NanoBench, Nanobench, nano, nanoseconds, none, Nonetheless.</p><script>var y = NaN, z = None;</script>"
    assert content(tmp_path, ok) == []


# -- 6. a conclusion per section -----------------------------------------------------------------------
def test_a_section_without_a_conclusion_fails(tmp_path):
    body = f"<h2>Contents</h2><p>1 · Results</p><h2>1 · Results</h2><p>Text.</p><h2>2 · Discussion</h2>{CONCLUSION}"
    problems = content(tmp_path, body)
    assert problems == ['section "1 · Results" has no conclusion (no element of class "conclusion" before the '
                        'next <h2>)']
    # the next section's conclusion does not count for this one, and a nested one does
    assert content(tmp_path, f"<h2>1 · Results</h2><div><div>{CONCLUSION}</div></div><h2>2 · More</h2>{CONCLUSION}") \
        == []
    assert one_of(content(tmp_path, f"<h2>Table of contents</h2><h2>Results</h2>{CONCLUSION}<h2>Tail</h2>"),
                  'section "Tail" has no conclusion')


# -- 7. one source per number --------------------------------------------------------------------------
def _multiindex_table(value: float, label: str = "Table 1. Tracking.") -> str:
    df = pd.DataFrame({"physics": ["explicit", "explicit"], "model": ["mlp-paper", "analytical"],
                       "mean pos. error (m)": [value, 0.5]}).set_index(["physics", "model"])
    return _pandas(df.to_html(float_format="%.2f"), label)


def test_two_tables_disagreeing_on_a_number_fail(tmp_path):
    body = _multiindex_table(1.09) + table("Table 7. The same rows, again.",
                                           [("explicit", "mlp-paper", "1.06"), ("explicit", "analytical", "0.50")])
    problems = content(tmp_path, body)
    assert problems == ['"explicit · mlp-paper" / "mean pos. error (m)": 1.09 in Table 1 but 1.06 in Table 7']


def test_two_tables_agreeing_pass_and_what_is_not_compared(tmp_path):
    agree = _multiindex_table(1.09) + table("Table 7. Again.", [("explicit", "mlp-paper", "1.09"),
                                                                 ("explicit", "analytical", " 0.50 ")])
    assert content(tmp_path, agree) == []
    # units, ± and ranges are numbers (compared as text); names, dashes and empty cells are not
    units = ("4.8 ms", "1.09 ± 0.02", "12 %", "3×", "0.0126–0.0817", "−0.5", "1e-3", "1,024", "≈2")
    assert all(cc.is_number(u) for u in units)
    assert not any(cc.is_number(u) for u in ("mlp-paper", "2-layer", "—", "", "True", "none", "explicit"))
    ms = [table(f"Table {i}. a.", [("explicit", "mppi", v)], ("physics", "controller", "ms / step"))
          for i, v in ((1, "4.8 ms"), (2, "4.8  ms"))]
    assert content(tmp_path, "".join(ms)) == []
    ms[1] = ms[1].replace("4.8  ms", "4.9 ms")
    assert content(tmp_path, "".join(ms)) == [
        '"explicit · mppi" / "ms / step": 4.8 ms in Table 1 but 4.9 ms in Table 2']
    # a row whose key is empty (it starts with a number), a table without a header row, a key twice in a table
    skipped = (table("Table 1. a.", [("1", "2")], ("K", "x")) + table("Table 2. b.", [("1", "3")], ("K", "x"))
               + '<table><caption>Table 3. c.</caption><tr><td>explicit</td><td>mlp-paper</td><td>9.9</td></tr></table>'
               + table("Table 4. d.", [("explicit", "mlp-paper", "5.0"), ("explicit", "mlp-paper", "6.0")])
               + _multiindex_table(1.09, "Table 5. e."))
    assert content(tmp_path, skipped) == []
