"""The notebook pipeline: parameters, validation, atomic outputs, the rendered page."""

import json
import re
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

from quadmppi.core.errors import ConfigError
from quadmppi.pipeline import runner as pipeline
from quadmppi.report import tables as report

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


def _make_commands(profile: str) -> list[str]:
    out = subprocess.run(["make", "-n", "-B", "report", f"PROFILE={profile}", "ART=/tmp/quadmppi-dry",
                          "OUT=/tmp/quadmppi-dry/report"],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [line for line in out.splitlines() if "quadmppi.pipeline" in line]


@pytest.mark.parametrize("profile", ["full", "smoke"])
def test_every_makefile_parameter_exists_in_its_notebook(profile):
    cmds = _make_commands(profile)
    assert len(cmds) >= 11  # 00, 3 datasets, 6 trainings, 03, 04
    for cmd in cmds:
        nb = re.search(r"(notebooks/\S+\.ipynb)", cmd).group(1)
        names = re.findall(r"-p (\w+) ", cmd + " ")
        known = pipeline.notebook_parameters(ROOT / nb)
        assert names, cmd
        missing = set(names) - set(known)
        assert not missing, f"{nb}: Makefile passes {missing}, not in its parameters cell"


def test_notebooks_are_committed_without_outputs():
    for nb in NOTEBOOKS:
        data = json.loads(nb.read_text())
        for cell in data["cells"]:
            if cell["cell_type"] == "code":
                assert not cell.get("outputs") and not cell.get("execution_count"), nb.name


def test_every_notebook_has_a_parameters_cell():
    for nb in NOTEBOOKS:
        assert pipeline.notebook_parameters(nb), nb.name


def test_unknown_parameter_is_refused_before_running():
    with pytest.raises(ConfigError, match="episodez"):
        pipeline.check_parameters(ROOT / "notebooks" / "01_dataset.ipynb", {"n_episodez": 3})


def test_timings_are_upserted(tmp_path):
    path = tmp_path / "t.csv"
    pipeline.record_timing(path, "a", 1.0)
    pipeline.record_timing(path, "b", 2.0)
    pipeline.record_timing(path, "a", 3.0)
    assert path.read_text().splitlines() == ["stage,wall_s", "a,3.00", "b,2.00"]


@pytest.mark.parametrize(("params", "message"), [
    ({"physics": "bogus"}, "physics='bogus'"),
    ({"n_episodes": -3}, "n_episodes=-3"),
])
def test_bad_parameter_fails_first_cell_and_leaves_no_finished_output(tmp_path, params, message):
    out = tmp_path / "run.ipynb"
    args = [sys.executable, "-m", "quadmppi.pipeline", str(ROOT / "notebooks" / "01_dataset.ipynb"), str(out),
            "--html", str(tmp_path / "run.html"), "-p", "data_dir", str(tmp_path / "data")]
    for k, v in params.items():
        args += ["-p", k, str(v)]
    res = subprocess.run(args, cwd=ROOT, capture_output=True, text=True)
    assert res.returncode != 0
    assert message in res.stderr
    assert not out.exists() and not (tmp_path / "run.html").exists()
    failed = nbformat.read(tmp_path / "run.failed.ipynb", as_version=4)
    code = [c for c in failed.cells if c.cell_type == "code"]
    errored = [i for i, c in enumerate(code) if any(o.get("output_type") == "error" for o in c.get("outputs", []))]
    assert errored and errored[0] <= 2  # the injected parameters, the defaults, then the check cell
    assert not (tmp_path / "data").exists()


def test_simulator_notebook_runs_and_renders(tmp_path):
    out, html = tmp_path / "00.ipynb", tmp_path / "00.html"
    pipeline.run_stage(ROOT / "notebooks" / "00_simulator.ipynb", out,
                       {"results_dir": str(tmp_path), "duration_s": 0.5}, html=html, stage="00",
                       timings=tmp_path / "timings.csv")
    text = html.read_text()
    assert "data:image/png;base64" in text
    assert "HOVER_RPM" in text
    assert "import numpy" not in text  # inputs hidden
    assert (tmp_path / "timings.csv").exists()


def test_check_html_finds_problems(tmp_path):
    good = tmp_path / "index.html"
    (tmp_path / "other.html").write_text("x")
    good.write_text('<table></table><img src="data:image/png;base64,AAA"/><a href="other.html">o</a>')
    assert report.check_html(good) == []
    bad = tmp_path / "bad.html"
    bad.write_text('<p>no table</p><a href="missing.html">m</a><script src="https://cdn.example/x.js"></script>')
    problems = report.check_html(bad)
    assert any("no <table>" in p for p in problems)
    assert any("no <img>" in p for p in problems)
    assert any("missing.html" in p for p in problems)
    assert any("network" in p for p in problems)
