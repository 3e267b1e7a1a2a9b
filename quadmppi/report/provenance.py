"""Provenance of a report page: the commit, the machine, package versions and every stage's parameters."""

from __future__ import annotations

import json
import os
import platform
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path

import pandas as pd

from quadmppi.core import io, isa


def stage_links_html(report_dir: str | Path) -> str:
    """A paragraph linking every rendered stage page (``0*.html``) in ``report_dir``."""
    links = " · ".join(f'<a href="{p.name}">{p.stem}</a>' for p in sorted(Path(report_dir).glob("0*.html")))
    return f"<p>Executed notebooks: {links}</p>"


def git_commit(short: bool = False) -> str:
    """The code's commit, marked '(with uncommitted changes)' unless only report/ differs.

    See ``core.io.git_commit``.
    """
    return io.git_commit(short=short, dirty_check=True)


def machine() -> dict[str, str]:
    """The machine the report was built on.

    CPU model, core count, the SIMD level NumPy and torch use (AVX2 under the runner's pins, ``core.isa``), Python
    version and platform.
    """
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    simd = isa.in_use()
    return {"cpu": cpu, "cores": str(os.cpu_count()), "simd": f"NumPy {simd['numpy']}, torch {simd['torch']}",
            "python": platform.python_version(), "platform": platform.platform()}


def package_versions(names: Iterable[str] = ("quadmppi", "torch", "pybullet", "numpy", "scipy", "pandas", "pyarrow",
                                             "matplotlib", "gymnasium", "papermill", "nbconvert", "pytorch-mppi"),
                     ) -> dict[str, str]:
    """The installed version of each package in ``names``, by name ('not installed' where it is not)."""
    out = {}
    for n in names:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:
            out[n] = "not installed"
    return out


def stage_parameters(build_dir: str | Path) -> pd.DataFrame:
    """Every executed notebook's papermill parameters (from its metadata)."""
    rows = []
    for nb in sorted(Path(build_dir).glob("*.ipynb")):
        if nb.name.endswith((".tmp.ipynb", ".failed.ipynb")):
            continue
        try:
            params = json.loads(nb.read_text())["metadata"].get("papermill", {}).get("parameters", {})
        except (OSError, json.JSONDecodeError):
            continue
        shown = []
        for k, v in params.items():
            text = f"{k}={v!r}"
            if k == "epochs" and v == 0:  # the Makefile's 0 means the model's own budget
                text += " (the model's default: TrainConfig.default)"
            shown.append(text)
        rows.append({"stage": nb.stem, "parameters": ", ".join(shown)})
    return pd.DataFrame(rows)


