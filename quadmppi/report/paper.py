"""Building blocks of the report's pages: numbered figures, tables and videos with captions, conclusions, appendices.

The main page is notebook 04 rendered by nbconvert; its figures and tables are emitted as HTML by a :class:`Page`
(``emit=IPython.display``), so every image carries an alt text and sits in a ``<figure>`` whose caption starts with
its number ("Figure 3."), and every table has a ``<caption>`` ("Table 2.") and no index column. The appendix pages
are :class:`Page` objects written as standalone HTML files (``appendix-<name>.html``) beside the main page, their
numbers prefixed "A" ("Figure A4."). The markup is what :mod:`quadmppi.report.check` checks.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from quadmppi.core.errors import ConfigError
from quadmppi.core.io import atomic_write_text
from quadmppi.report.tables import fmt_sig

if TYPE_CHECKING:
    from matplotlib.figure import Figure

PNG_DPI = 80
"""Resolution of the embedded figures (dots per inch): enough to read, small enough for a 3 MB page."""
MISSING = "—"
"""What a table shows where a value is missing (a PID has no ms per MPPI step; the paper reports three rows)."""

BLOCK_CSS = """
figure { margin: 1.2em 0; } figure img { max-width: 100%; }
figcaption, caption { font-size: 0.92em; color: #333; text-align: left; padding: 0.3em 0; }
caption { caption-side: top; }
table.qm-table { border-collapse: collapse; font-size: 0.88em; margin: 0.8em 0; }
table.qm-table th, table.qm-table td { border-bottom: 1px solid #ddd; padding: 0.25em 0.6em; text-align: right; }
table.qm-table th { background: #f4f4f4; }
table.qm-table td { white-space: nowrap; }
div.qm-scroll { overflow-x: auto; max-width: 100%; }
table.qm-table td:first-child, table.qm-table th:first-child { text-align: left; }
p.conclusion { background: #f3f7fb; border-left: 3px solid #4a7fb5; padding: 0.4em 0.8em; }
"""
"""The style of the blocks a :class:`Page` makes (figures, captions, tables, conclusions), on every page."""
CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; max-width: 1100px; margin: 2em auto;
       padding: 0 1em; line-height: 1.5; color: #222; }
""" + BLOCK_CSS
"""The appendix pages' style: one column, then :data:`BLOCK_CSS`."""


def markdown_html(text: str, inline: bool = False) -> str:
    """Markdown → HTML (mistune, the renderer nbconvert uses); ``inline`` drops the enclosing paragraph."""
    import mistune

    out = mistune.html(text).strip()
    if inline and out.startswith("<p>") and out.endswith("</p>") and out.count("<p>") == 1:
        out = out[3:-4]
    return out


def fmt_number(value: object, digits: int = 3) -> str:
    """A table cell's text: a number as ``fmt_sig`` writes it everywhere in the report, a boolean as yes / no.

    A missing value (None, NaN, 'nan') is :data:`MISSING`.
    """
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, str):
        return MISSING if value.lower() in ("nan", "none", "") else value
    return fmt_sig(value, digits)


def fmt_percent(value: object, digits: int = 3) -> str:
    """A fraction as a percentage to ``digits`` significant figures, without trailing zeros ('12.5 %', '6 %').

    :data:`MISSING` for None/NaN.
    """
    if value is None or not np.isfinite(float(value)):
        return MISSING
    text = fmt_sig(100.0 * float(value), digits)
    if "." in text and "e" not in text:
        text = text.rstrip("0").rstrip(".")
    return f"{text} %"


def format_table(df: pd.DataFrame, percent: Iterable[str] = (), digits: int = 3,
                 formats: dict[str, Callable[[object], str]] | None = None) -> pd.DataFrame:
    """Every cell as display text: numbers to ``digits`` significant figures, ``percent`` columns as %, missing as —.

    ``formats``: a formatter per column that overrides both.
    """
    percent, formats = set(percent), formats or {}
    out = pd.DataFrame(index=range(len(df)))
    for c in df.columns:
        f = formats.get(c)
        if f is None:
            f = (lambda v: fmt_percent(v, digits)) if c in percent else (lambda v: fmt_number(v, digits))
        out[c] = [f(v) for v in df[c].tolist()]
    return out


class Page:
    """One page of the report: numbered figures, tables and videos, conclusions, and (for appendices) headings.

    Args:
        title: the page's title (the HTML ``<title>`` and, for an appendix, its ``<h1>``).
        prefix: the label prefix of its numbers ('' on the main page, 'A' on the appendices).
        emit: where each block goes as it is made (``IPython.display.display`` of an ``HTML`` on the main page);
            None: the blocks are kept and :meth:`write` writes them as a standalone page.
        counters: shared numbering (the appendix pages share one, so their numbers do not repeat).
    """

    def __init__(self, title: str, prefix: str = "", emit: Callable[[str], None] | None = None,
                 counters: dict[str, int] | None = None) -> None:
        self.title, self.prefix, self.emit = title, prefix, emit
        self.counters = counters if counters is not None else {"Figure": 0, "Table": 0, "Video": 0}
        self.parts: list[str] = []

    def _out(self, block: str) -> None:
        if self.emit is not None:
            self.emit(block)
        else:
            self.parts.append(block)

    def label(self, kind: str) -> str:
        """The next number of ``kind`` ('Figure', 'Table', 'Video'), e.g. 'Figure A3'."""
        if kind not in self.counters:
            raise ConfigError(f"kind={kind!r} unknown; allowed: {tuple(self.counters)}")
        self.counters[kind] += 1
        return f"{kind} {self.prefix}{self.counters[kind]}"

    def heading(self, text: str, anchor: str, level: int = 2) -> None:
        """A section heading (appendix pages; the main page's come from its markdown cells)."""
        self._out(f'<h{level} id="{html.escape(anchor)}">{html.escape(text)}</h{level}>')

    def markdown(self, text: str) -> None:
        """A paragraph (or more) of markdown."""
        self._out(markdown_html(text))

    def conclusion(self, text: str) -> None:
        """The section's conclusion, set off: what a reader should take away (markdown)."""
        self._out(f'<p class="conclusion"><strong>Conclusion.</strong> {markdown_html(text, inline=True)}</p>')

    def figure(self, fig: Figure, caption: str, alt: str, dpi: int = PNG_DPI) -> str:
        """A matplotlib figure as an embedded PNG with its alt text and numbered caption (the figure is closed)."""
        import matplotlib.pyplot as plt

        if not alt.strip():
            raise ConfigError("a figure needs an alt text that says what it shows")
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
        plt.close(fig)
        label = self.label("Figure")
        b64 = base64.b64encode(buf.getvalue()).decode()
        self._out(f'<figure class="qm-figure"><img alt="{html.escape(alt)}" src="data:image/png;base64,{b64}"/>'
                  f"<figcaption><strong>{label}.</strong> {markdown_html(caption, inline=True)}</figcaption></figure>")
        return label

    def video(self, gif: bytes, caption: str, alt: str) -> str:
        """An animated GIF with its alt text and numbered caption."""
        label = self.label("Video")
        b64 = base64.b64encode(gif).decode()
        self._out(f'<figure class="qm-video" style="display:inline-block;margin:4px">'
                  f'<img alt="{html.escape(alt)}" src="data:image/gif;base64,{b64}"/>'
                  f"<figcaption><strong>{label}.</strong> {markdown_html(caption, inline=True)}</figcaption></figure>")
        return label

    def table(self, df: pd.DataFrame, caption: str, percent: Sequence[str] = (), digits: int = 3,
              formats: dict[str, Callable[[object], str]] | None = None) -> str:
        """A table with its numbered caption, no index column, human text in every cell (:func:`format_table`)."""
        label = self.label("Table")
        shown = format_table(df.reset_index(drop=True), percent, digits, formats)
        body = shown.to_html(index=False, escape=True, border=0, classes="qm-table", na_rep=MISSING)
        cap = f"<caption><strong>{label}.</strong> {markdown_html(caption, inline=True)}</caption>"
        body = body.replace(">", ">" + cap, 1) if body.startswith("<table") else body
        self._out(f'<div class="qm-scroll">{body}</div>')
        return label

    def raw(self, block: str) -> None:
        """Any HTML block as it is (links, lists)."""
        self._out(block)

    def document(self, back: str | None = "index.html") -> str:
        """The standalone page: its title, a link back to the main page, the blocks."""
        nav = f'<p><a href="{back}">← the report</a></p>' if back else ""
        return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"/><title>{html.escape(self.title)}'
                f"</title><style>{CSS}</style></head><body>{nav}<h1>{html.escape(self.title)}</h1>\n"
                + "\n".join(self.parts) + "\n</body></html>\n")

    def write(self, path: str | Path, back: str | None = "index.html") -> Path:
        """Write the standalone page atomically; returns its path."""
        path = Path(path)
        atomic_write_text(path, self.document(back))
        return path


def link_list(pages: Sequence[tuple[str, str]]) -> str:
    """A bulleted list of links: (file name, what it holds)."""
    items = "".join(f'<li><a href="{html.escape(f)}">{html.escape(f)}</a>: {markdown_html(d, inline=True)}</li>'
                    for f, d in pages)
    return f"<ul>{items}</ul>"
