"""Completion stamps: ``build/<stage>.done``, the Make target of each notebook stage.

A stage writes its outputs one after another (02: the checkpoint, then the prediction CSVs, then
the executed notebook and its HTML), so an output file existing says nothing about whether the
stage finished. The runner (``python -m quadmppi.pipeline ... --done build/<stage>.done``) removes
a stage's stamp before it starts and writes it atomically as its very last step, after the notebook
ran to the end, the HTML was rendered and every declared output (``--artifact``) exists. A stage
killed at any point therefore leaves no stamp and the next ``make`` reruns it.

A stamp is JSON: the stage name, the notebook and its sha256, the parameters, and the sha256 of
every output (the declared artifacts, the executed notebook and the HTML page).
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable
from pathlib import Path

from quadmppi.core.errors import ConfigError
from quadmppi.core.io import atomic_write_text, file_hash

SUFFIX = ".done"
FORMAT = 1

SECTIONS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("00_simulator", ()),
    ("01_dataset", ("Setup",)),
    ("02_train", ("Setup",)),
    ("03_evaluate", ("Table 1", "Compute")),
    ("04_report", ("Key results", "Provenance")),
    ("05_real_flights", ("Real flights",)),
    ("06_closed_loop", ("Closed loop",)),
)
"""Per stage-name prefix, the words that must appear in a section heading (<h2>) of the report page
once that stage has run (matched case-insensitively against the heading's text)."""


def remove_done(path: str | Path) -> None:
    """Remove a stage's stamp (before it runs: a run that dies part-way must not leave the old one)."""
    Path(path).unlink(missing_ok=True)


def write_done(path: str | Path, stage: str, notebook: str | Path, parameters: dict[str, object],
               artifacts: Iterable[str | Path] = (), executed: str | Path | None = None,
               html: str | Path | None = None, wall_s: float | None = None) -> Path:
    """Write the stamp atomically; ConfigError (and no stamp) if an output does not exist.

    Outputs: the declared ``artifacts``, the ``executed`` notebook and the ``html`` page.
    """
    outputs = [Path(p) for p in (*artifacts, executed, html) if p is not None]
    missing = [str(p) for p in outputs if not p.is_file()]
    if missing:
        raise ConfigError(f"stage {stage} finished but did not write {missing}; no completion stamp written")
    payload = {
        "format": FORMAT,
        "stage": stage,
        "notebook": str(notebook),
        "notebook_sha256": file_hash(notebook),
        "parameters": {k: v if isinstance(v, str | int | float | bool | type(None) | list | dict) else repr(v)
                       for k, v in parameters.items()},
        "outputs": {str(p): file_hash(p) for p in outputs},
        "html": None if html is None else str(Path(html).resolve()),
        "wall_s": None if wall_s is None else round(wall_s, 2),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    return atomic_write_text(path, json.dumps(payload, indent=1, default=repr) + "\n")


def read_done(path: str | Path) -> dict:
    """A stamp's content; ConfigError if it is not one."""
    try:
        payload = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path} is not a readable completion stamp: {exc}") from None
    if not isinstance(payload, dict) or "stage" not in payload:
        raise ConfigError(f"{path} is not a completion stamp (no 'stage')")
    return payload


def done_stamps(build_dir: str | Path) -> list[dict]:
    """Every completion stamp in ``build_dir`` (sorted by stage name; unreadable ones skipped)."""
    out = []
    for p in sorted(Path(build_dir).glob(f"*{SUFFIX}")):
        if p.name.startswith("."):  # an atomic write's temporary file
            continue
        try:
            out.append(read_done(p))
        except ConfigError:
            continue
    return sorted(out, key=lambda s: s["stage"])


def sections_for(stage: str) -> tuple[str, ...]:
    """The heading words the report page must hold once ``stage`` has run."""
    for prefix, words in SECTIONS:
        if stage.startswith(prefix):
            return words
    return ()


def page_requirements(page: str | Path, build_dir: str | Path | None = None) -> tuple[list[str], list[str]]:
    """``(sections, pages)`` the report page ``page`` must hold, from the stamps of the stages that ran.

    ``build_dir`` defaults to ``<page's folder>/../build`` (``report/`` beside ``build/``; ``smoke/report``
    beside ``smoke/build``). Only stages whose HTML was rendered into the page's folder count. ``sections``:
    heading words (see :data:`SECTIONS`); ``pages``: the file names of those stages' HTML pages, which the
    page must link to (itself and the report stage's page excluded).
    """
    page = Path(page)
    build = Path(build_dir) if build_dir is not None else page.resolve().parent.parent / "build"
    folder = page.resolve().parent
    sections: list[str] = []
    pages: list[str] = []
    for s in done_stamps(build):
        html = Path(s["html"]) if s.get("html") else None
        if html is None or html.parent != folder:
            continue
        for w in sections_for(s["stage"]):
            if w not in sections:
                sections.append(w)
        if html.name != page.name and not s["stage"].startswith("04_report"):  # the report links the others
            pages.append(html.name)
    return sections, sorted(set(pages))
