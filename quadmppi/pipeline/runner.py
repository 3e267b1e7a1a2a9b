"""Run one notebook stage: validate parameters, execute with papermill, render HTML, time it.

Used by the Makefile::

    python -m quadmppi.pipeline NOTEBOOK EXECUTED.ipynb [--html OUT.html] [--stage NAME]
        [--timings results/timings.csv] [--done build/NAME.done [--artifact FILE ...]] [-p name value ...]

Unknown parameter names are an error (papermill itself only warns). The executed notebook and
the HTML are written under temporary names and renamed only when the run succeeded, so a failed
stage never leaves an output that looks finished. A notebook writes its own outputs (a dataset, a
checkpoint) part-way through, though, so the Make target of a stage is its completion stamp
``--done``: removed when the stage starts, written atomically as the very last step (after the HTML)
with the stage, its parameters and the sha256 of its outputs (``quadmppi.pipeline.stamps``). A stage
killed anywhere leaves no stamp, and the next ``make`` reruns it. The notebook's kernel starts with the
SIMD pins of :mod:`quadmppi.core.isa` (AVX2 kernels on any x86-64 CPU), so a stage's numbers do not depend on
the machine's instruction set.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import csv
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TextIO

from quadmppi.core import isa
from quadmppi.core.errors import ConfigError
from quadmppi.core.io import atomic_write, atomic_write_text


def notebook_parameters(notebook: str | Path) -> dict[str, object]:
    """Names and default values of a notebook's cell tagged ``parameters``."""
    import nbformat

    nb = nbformat.read(str(notebook), as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code" and "parameters" in cell.metadata.get("tags", []):
            out: dict[str, object] = {}
            for node in ast.parse(cell.source).body:
                if isinstance(node, ast.Assign | ast.AnnAssign):
                    targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                    for t in targets:
                        if isinstance(t, ast.Name):
                            out[t.id] = ast.literal_eval(node.value) if node.value is not None else None
            return out
    raise ConfigError(f"{notebook} has no code cell tagged 'parameters'")


def check_parameters(notebook: str | Path, given: dict[str, object]) -> None:
    """Raise ConfigError if a given parameter name is not in the notebook's parameters cell."""
    known = notebook_parameters(notebook)
    unknown = sorted(set(given) - set(known))
    if unknown:
        raise ConfigError(f"{notebook}: unknown parameter(s) {unknown}; the parameters cell defines {sorted(known)}")


def _coerce(value: str) -> object:
    """Parse a command-line value like papermill's ``-p`` (numbers, bools, lists) or keep the string."""
    try:
        return ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return value


def previous_wall(path: str | Path | None, stage: str) -> float | None:
    """The wall time (s) ``stage`` took in the build whose ``stage, wall_s`` CSV is at ``path``; None: unknown."""
    if path is None or not Path(path).exists():
        return None
    try:
        with Path(path).open() as f:
            rows = {r["stage"]: r["wall_s"] for r in csv.DictReader(f)}
        return float(rows[stage]) if stage in rows else None
    except (OSError, ValueError, KeyError):
        return None


def record_timing(path: str | Path, stage: str, wall_s: float) -> None:
    """Set the wall time of ``stage`` in a ``stage, wall_s`` CSV (atomic rewrite).

    Stages run side by side (``make -j``) update the file under an exclusive lock on ``.<name>.lock`` beside it, so
    that no stage's row is lost to another's rewrite.
    """
    import fcntl

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(f".{path.name}.lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        rows: dict[str, str] = {}
        if path.exists():
            with path.open() as f:
                rows = {r["stage"]: r["wall_s"] for r in csv.DictReader(f)}
        rows[stage] = f"{wall_s:.2f}"

        def write(tmp: Path) -> None:
            with tmp.open("w", newline="") as f:
                w = csv.writer(f)
                w.writerow(["stage", "wall_s"])
                w.writerows(rows.items())

        atomic_write(path, write)


def strip_remote_scripts(html: str) -> str:
    """Drop every <script> that could reach the network.

    That is ``src="http..."`` tags (nbconvert's require.js and MathJax CDN links) and inline scripts
    that mention an http(s) URL (nbconvert's mermaid loader, which would ``import()`` mermaid from a
    CDN if a diagram appeared). The page is self-contained and must show everything offline.
    """
    import re

    def keep(m: re.Match) -> str:
        attrs, body = m.group(1), m.group(2)
        if re.search(r"""\bsrc\s*=\s*["']?\s*(https?:)?//""", attrs, re.I) or re.search(r"https?://", body, re.I):
            return ""
        return m.group(0)

    return re.sub(r"<script\b([^>]*)>(.*?)</script\s*>", keep, html, flags=re.S | re.I)


def quiet_outputs(nb: object) -> object:
    """The notebook without what only a terminal needs: stderr streams (progress bars, warnings), in place.

    A stage's progress goes to the terminal as it runs; the rendered page shows results, not the machine it ran on.
    """
    for cell in nb.cells:
        if cell.get("cell_type") == "code":
            cell.outputs = [o for o in cell.get("outputs", [])
                            if not (o.get("output_type") == "stream" and o.get("name") == "stderr")]
    return nb


def render_html(executed: str | Path, html: str | Path) -> None:
    """Render an executed notebook to self-contained HTML with the code cells and stderr outputs hidden.

    The repository's absolute path, where a result still prints it, is written as ``.``.
    """
    import nbformat
    from nbconvert import HTMLExporter

    exporter = HTMLExporter()
    exporter.exclude_input = True
    exporter.exclude_input_prompt = True
    exporter.exclude_output_prompt = True
    body, _ = exporter.from_notebook_node(quiet_outputs(nbformat.read(str(executed), as_version=4)))
    body = body.replace(str(Path.cwd().resolve()) + "/", "./")
    atomic_write_text(html, strip_remote_scripts(body))


class ProgressForward:
    """A file-like sink for a notebook's stderr: the lines of ``core.progress`` go to ``out`` as ``stage: text``.

    Everything else on stderr (warnings, progress bars) is dropped here; the executed notebook keeps it and the
    rendered page shows none of it (:func:`quiet_outputs`).
    """

    def __init__(self, stage: str, out: TextIO | None = None) -> None:
        """See the class (``out`` None: this process's stdout at the time of writing)."""
        self.stage, self.out, self._partial = stage, out, ""

    def write(self, text: str) -> int:
        """Take a chunk of stderr text; forward each complete marked line."""
        from quadmppi.core.progress import MARK

        lines = (self._partial + text).split("\n")
        self._partial = lines.pop()
        out = self.out or sys.stdout
        for line in lines:
            at = line.find(MARK)  # a text progress bar redraws with "\r" and no newline: the line may follow one
            if at >= 0:
                out.write(f"{self.stage}: {line[at + len(MARK):]}\n")
        out.flush()
        return len(text)

    def flush(self) -> None:
        """Nothing is held but a partial line."""


@contextlib.contextmanager
def _isa_pinned() -> Iterator[None]:
    """Within the block, ``os.environ`` holds :func:`quadmppi.core.isa.pinned`'s variables (for the kernel it starts).

    Afterwards the ones it added are removed.
    """
    added = {k: v for k, v in isa.pinned(os.environ).items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


@contextlib.contextmanager
def _interrupts_remembered() -> Iterator[list[int]]:
    """Within the block, SIGINT raises KeyboardInterrupt as usual and is also recorded in the yielded list.

    The notebook executor may catch a KeyboardInterrupt (to interrupt its kernel) and finish the cell; the
    record lets the caller refuse to call that stage done. Outside the main thread: nothing is recorded.
    """
    seen: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield seen
        return

    def handler(signum: int, frame: object) -> None:
        seen.append(signum)
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGINT, handler)
    try:
        yield seen
    finally:
        signal.signal(signal.SIGINT, old)


def run_stage(
    notebook: str | Path,
    executed: str | Path,
    parameters: dict[str, object],
    html: str | Path | None = None,
    stage: str | None = None,
    timings: str | Path | None = None,
    done: str | Path | None = None,
    artifacts: tuple[str | Path, ...] | list[str | Path] = (),
) -> float:
    """Execute ``notebook`` with ``parameters`` into ``executed``; returns the wall time (s).

    ``done``: the completion stamp, removed first and written last (see the module docstring); it
    fails (ConfigError, no stamp) if one of ``artifacts`` was not written.
    """
    import papermill as pm

    from quadmppi.pipeline import stamps

    check_parameters(notebook, parameters)
    if done is not None:
        stamps.remove_done(done)
    executed = Path(executed)
    executed.parent.mkdir(parents=True, exist_ok=True)
    tmp = executed.with_name(executed.stem + ".tmp.ipynb")
    t0 = time.perf_counter()
    try:
        with _interrupts_remembered() as interrupted, _isa_pinned():
            pm.execute_notebook(str(notebook), str(tmp), parameters=parameters, kernel_name="python3",
                                progress_bar=False, cwd=str(Path.cwd()),
                                stderr_file=ProgressForward(stage or Path(notebook).stem))
        if interrupted:  # a Ctrl-C that the notebook executor swallowed still means the stage did not finish
            raise KeyboardInterrupt(f"stage {stage or Path(notebook).stem} was interrupted (SIGINT)")
    except BaseException:
        failed = executed.with_name(executed.stem + ".failed.ipynb")
        if tmp.exists():
            os.replace(tmp, failed)
            print(f"stage failed; the partial notebook is at {failed}", file=sys.stderr)
        raise
    wall = time.perf_counter() - t0
    os.replace(tmp, executed)
    if html is not None:
        render_html(executed, html)
    if timings is not None:
        record_timing(timings, stage or Path(notebook).stem, wall)
    if done is not None:
        stamps.write_done(done, stage or Path(notebook).stem, notebook, parameters, artifacts,
                          executed=executed, html=html, wall_s=wall)
    return wall


def main(argv: list[str] | None = None) -> int:
    """Command line: run one stage; exit 0, 1 (the notebook failed) or 2 (a bad parameter or output)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("notebook")
    ap.add_argument("executed")
    ap.add_argument("--html")
    ap.add_argument("--stage")
    ap.add_argument("--timings")
    ap.add_argument("--done", help="completion stamp to write as the last step (the stage's Make target)")
    ap.add_argument("--artifact", action="append", default=[], help="an output the stage must have written")
    ap.add_argument("-p", nargs=2, action="append", default=[], metavar=("NAME", "VALUE"))
    args = ap.parse_args(argv)
    params = {k: _coerce(v) for k, v in args.p}
    name = args.stage or Path(args.notebook).stem
    before = previous_wall(args.timings, name)  # progress for the terminal only: nothing of it reaches a page
    print(f"{name}: started" + (f" (the last build took {before:.0f} s)" if before is not None else ""), flush=True)
    try:
        wall = run_stage(args.notebook, args.executed, params, args.html, args.stage, args.timings,
                         done=args.done, artifacts=args.artifact)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # papermill's PapermillExecutionError carries the cell's traceback
        print(f"error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    print(f"{name}: {wall:.1f} s" + (f" (last build {before:.0f} s)" if before is not None else ""), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
