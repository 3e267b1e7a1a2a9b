"""The notebook pipeline: parameters, validation, atomic outputs, the rendered page."""

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import nbformat
import pytest

from quadmppi.core.errors import ConfigError
from quadmppi.core.io import file_hash
from quadmppi.pipeline import runner as pipeline
from quadmppi.pipeline import stamps
from quadmppi.pipeline import verify as verify_mod
from quadmppi.report import check as report

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


def _make_commands(profile: str) -> list[str]:
    out = subprocess.run(["make", "-n", "-B", "report", f"PROFILE={profile}", "ART=/tmp/quadmppi-dry",
                          "OUT=/tmp/quadmppi-dry/report"],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [line for line in out.replace("\\\n", " ").splitlines() if "quadmppi.pipeline" in line]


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


def test_stages_side_by_side_lose_no_timing(tmp_path):
    import multiprocessing as mp

    path = tmp_path / "t.csv"
    procs = [mp.get_context("fork").Process(target=_record_many, args=(path, w)) for w in "xy"]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    rows = path.read_text().splitlines()[1:]
    assert sorted(r.split(",")[0] for r in rows) == sorted(f"{w}{i}" for w in "xy" for i in range(25))


def _record_many(path, who: str) -> None:
    for i in range(25):
        pipeline.record_timing(path, f"{who}{i}", float(i))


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
    assert report.check_html(good, content=False) == []  # the content rules: tests/test_check_report.py
    bad = tmp_path / "bad.html"
    bad.write_text('<p>no table</p><a href="missing.html">m</a><script src="https://cdn.example/x.js"></script>')
    problems = report.check_html(bad)
    assert any("no <table>" in p for p in problems)
    assert any("no <img>" in p for p in problems)
    assert any("missing.html" in p for p in problems)
    assert any("network" in p for p in problems)


# -- completion stamps: a stage killed part-way is rerun -------------------------------------------------
TINY_STAGE = '''\
from pathlib import Path
import os, signal
out = Path(out_dir)
out.mkdir(parents=True, exist_ok=True)
(out / "first.txt").write_text("first artifact")
if die == "raise":
    raise RuntimeError("stage died after its first artifact")
if die == "exit":
    os._exit(9)
if die == "kill-once" and not (out / "killed-once").exists():
    (out / "killed-once").write_text("")
    os.kill(os.getppid(), signal.SIGKILL)  # kill -9 of the stage's runner (the kernel's parent)
    os._exit(9)
if die == "sigint-once" and not (out / "killed-once").exists():
    import time
    (out / "killed-once").write_text("")
    os.kill(os.getppid(), signal.SIGINT)  # Ctrl-C of the stage's runner
    time.sleep(30)
(out / "second.txt").write_text("second artifact")
'''


def _tiny_notebook(path: Path) -> Path:
    nb = nbformat.v4.new_notebook()
    params = nbformat.v4.new_code_cell('out_dir = "out"\ndie = ""')
    params.metadata["tags"] = ["parameters"]
    nb.cells = [nbformat.v4.new_markdown_cell("## Tiny stage"), params, nbformat.v4.new_code_cell(TINY_STAGE)]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.metadata["language_info"] = {"name": "python"}
    nbformat.write(nb, str(path))
    return path


@pytest.mark.parametrize("die", ["raise", "exit"])
def test_stage_dying_after_its_first_artifact_leaves_no_stamp(tmp_path, die):
    nb = _tiny_notebook(tmp_path / "tiny.ipynb")
    out, done = tmp_path / "out", tmp_path / "build" / "tiny.done"
    kw = {"html": tmp_path / "tiny.html", "stage": "tiny", "done": done,
          "artifacts": [out / "first.txt", out / "second.txt"]}
    pipeline.run_stage(nb, tmp_path / "tiny.ipynb.out", {"out_dir": str(out)}, **kw)
    assert stamps.read_done(done)["stage"] == "tiny"  # a finished run leaves its stamp
    (out / "second.txt").unlink()
    with pytest.raises(Exception):  # noqa: B017 - papermill's execution error or DeadKernelError
        pipeline.run_stage(nb, tmp_path / "tiny.ipynb.out", {"out_dir": str(out), "die": die}, **kw)
    assert (out / "first.txt").exists() and not (out / "second.txt").exists()
    assert not done.exists()  # the old stamp is gone: the rerun is not mistaken for finished


def test_declared_artifact_missing_means_no_stamp(tmp_path):
    nb = _tiny_notebook(tmp_path / "tiny.ipynb")
    done = tmp_path / "tiny.done"
    with pytest.raises(ConfigError, match="never.txt"):
        pipeline.run_stage(nb, tmp_path / "x.ipynb", {"out_dir": str(tmp_path / "out")}, done=done,
                           artifacts=[tmp_path / "never.txt"])
    assert not done.exists()


@pytest.mark.parametrize("die", ["kill-once", "sigint-once"])
def test_stage_killed_in_the_gap_is_rerun_by_make(tmp_path, die):
    """kill -9 (or Ctrl-C) of the stage after it wrote its first artifact (the old Make target): make
    must not consider the stage done; the next make reruns it and only then is it up to date."""
    nb = _tiny_notebook(tmp_path / "tiny.ipynb")
    out, build = tmp_path / "out", tmp_path / "build"
    (tmp_path / "Makefile").write_text(
        f"{build}/tiny.done: {nb}\n"
        f"\t{sys.executable} -m quadmppi.pipeline {nb} {build}/tiny.ipynb --html {tmp_path}/tiny.html --stage tiny "
        f"--done $@ --artifact {out}/first.txt --artifact {out}/second.txt -p out_dir {out} -p die {die}\n")

    def make(*args):
        return subprocess.run(["make", "-C", str(tmp_path), *args], capture_output=True, text=True)

    first = make()
    assert first.returncode != 0
    assert (out / "killed-once").exists() and (out / "first.txt").exists() and not (out / "second.txt").exists()
    assert not (build / "tiny.done").exists()
    assert make("-q").returncode == 1  # still out of date
    second = make()
    assert second.returncode == 0, second.stderr
    stamp = stamps.read_done(build / "tiny.done")
    assert stamp["stage"] == "tiny" and stamp["parameters"] == {"out_dir": str(out), "die": die}
    assert stamp["outputs"][f"{out}/second.txt"] == file_hash(out / "second.txt")
    assert set(stamp["outputs"]) == {f"{out}/first.txt", f"{out}/second.txt", f"{tmp_path}/tiny.html",
                                     f"{build}/tiny.ipynb"}
    assert make("-q").returncode == 0


# -- the Makefile: targets are the stamps, reruns exactly what changed ----------------------------------------
def _dry(art: Path, *args: str) -> list[str]:
    res = subprocess.run(["make", "-n", f"ART={art}", f"OUT={art}/report", *args], cwd=ROOT, capture_output=True,
                         text=True)
    assert res.returncode == 0, res.stderr
    return [line for line in res.stdout.replace("\\\n", " ").splitlines() if "-m quadmppi.pipeline " in line]


def _stage(cmd: str) -> str:
    return re.search(r"--stage (\S+)", cmd).group(1)


def test_stage_targets_are_completion_stamps(tmp_path):
    cmds = _dry(tmp_path, "-B", "report")
    assert len(cmds) >= 11
    for cmd in cmds:
        assert re.search(rf"--done {tmp_path}/build/{re.escape(_stage(cmd))}\.done( |$)", cmd), cmd
    arts = {a for c in cmds for a in re.findall(r"--artifact (\S+)", c)}
    assert {f"{tmp_path}/data/explicit.parquet", f"{tmp_path}/models/explicit-mlp-residual.pt",
            f"{tmp_path}/results/table1.csv", f"{tmp_path}/results/sweep.csv"} <= arts
    # the artifacts are no longer targets of their own
    for old in ("data/explicit.parquet", "models/explicit-mlp-residual.pt", "results/table1.csv"):
        res = subprocess.run(["make", "-n", f"ART={tmp_path}", f"{tmp_path}/{old}"], cwd=ROOT, capture_output=True,
                             text=True)
        assert res.returncode != 0 and "No rule to make target" in res.stderr, old
    # a training stage needs exactly its dataset stage
    one = _dry(tmp_path, "-B", f"{tmp_path}/build/02_train-explicit-mlp-residual.done")
    assert [_stage(c) for c in one] == ["01_dataset-explicit", "02_train-explicit-mlp-residual"]


def test_closed_loop_stage_trains_its_network_in_nanobench_only(tmp_path):
    """Notebook 06 needs notebook 05 and the mlp-residual of `nanobench` (dataset, training), and nothing of Table 1."""
    closed = _dry(tmp_path, "-B", f"{tmp_path}/build/06_closed_loop.done")
    assert sorted(_stage(c) for c in closed) == ["01_dataset-nanobench", "02_train-nanobench-mlp-residual",
                                                 "05_real_flights", "06_closed_loop"]
    assert f"-p models_dir {tmp_path}/models" in closed[-1]
    train = next(c for c in closed if _stage(c) == "02_train-nanobench-mlp-residual")
    assert f"--artifact {tmp_path}/models/nanobench-mlp-residual.pt" in train
    # no Table 1 row of it: the evaluation neither waits for it nor is told of it
    table1 = {_stage(c) for c in _dry(tmp_path, "-B", f"{tmp_path}/build/03_evaluate.done")}
    assert not {s for s in table1 if "nanobench" in s}
    # with the staged worlds, nanobench's rules are theirs (one rule per stage: make warns of a second recipe)
    res = subprocess.run(["make", "-n", "-B", f"ART={tmp_path}", "STAGED=1", f"{tmp_path}/build/06_closed_loop.done"],
                         cwd=ROOT, capture_output=True, text=True, check=True)
    assert "overriding recipe" not in res.stderr and "ignoring old recipe" not in res.stderr, res.stderr
    assert "--stage 02_train-nanobench-mlp-residual" in res.stdout


def test_make_reruns_exactly_the_stages_that_changed(tmp_path):
    art = tmp_path
    cmds = _dry(art, "-B", "report")  # writes the parameter stamps
    order = {"00": 0, "01": 0, "02": 1, "03": 2, "04": 3, "05": 0, "06": 2}

    def finish_all():
        """Pretend every stage ran, in order: outputs, then stamps (all newer than the sources)."""
        _dry(art, "-B", "report")  # restores the parameter files' text
        now = time.time()
        for p in (art / "build").glob("*.params"):
            os.utime(p, (now - 5, now - 5))
        for cmd in cmds:
            outs = re.findall(r"--artifact (\S+)", cmd) + [re.search(r"--html (\S+)", cmd).group(1),
                                                           cmd.split("-m quadmppi.pipeline ")[1].split()[1]]
            for o in outs:
                Path(o).parent.mkdir(parents=True, exist_ok=True)
                Path(o).write_text("x")
                os.utime(o, (now - 4, now - 4))
            done = Path(re.search(r"--done (\S+)", cmd).group(1))
            done.write_text("{}")
            t = now - 3 + order[_stage(cmd)[:2]] * 0.5
            os.utime(done, (t, t))

    finish_all()
    assert _dry(art, "report") == []
    assert [_stage(c) for c in _dry(art, "report", "VIDEO_FRAMES=7")] == ["04_report"]
    finish_all()
    assert sorted(_stage(c) for c in _dry(art, "report", "EVAL_K=99")) == ["03_evaluate", "04_report"]
    finish_all()
    assert sorted(_stage(c) for c in _dry(art, "report", "CLOSED_K=99")) == ["04_report", "06_closed_loop"]
    finish_all()
    stages = {_stage(c) for c in _dry(art, "report", "DATA_EPISODES=7")}
    assert "00_simulator" not in stages and {"01_dataset-explicit", "02_train-pybullet-mlp-paper"} <= stages
    finish_all()
    (art / "build" / "01_dataset-pybullet.done").unlink()  # killed part-way
    assert sorted(_stage(c) for c in _dry(art, "report")) == [
        "01_dataset-pybullet", "02_train-pybullet-mlp-paper", "02_train-pybullet-mlp-residual", "03_evaluate",
        "04_report"]
    finish_all()
    (art / "models" / "explicit-mlp-paper.pt").unlink()  # an output deleted by hand
    assert sorted(_stage(c) for c in _dry(art, "report")) == ["02_train-explicit-mlp-paper", "03_evaluate",
                                                               "04_report"]


def test_makefile_exports_thread_settings_and_has_verify(tmp_path):
    for cmd in _dry(tmp_path, "-B", "report"):
        assert "OMP_WAIT_POLICY=PASSIVE" in cmd and "QUADMPPI_THREADS" not in cmd
    assert all("QUADMPPI_THREADS=3 " in c for c in _dry(tmp_path, "-B", "report", "QUADMPPI_THREADS=3"))
    res = subprocess.run(["make", "-n", "verify"], cwd=ROOT, capture_output=True, text=True, check=True)
    assert "-m quadmppi.pipeline.verify --physics" in res.stdout
    assert "make verify" in (ROOT / ".ci" / "run").read_text()
    restricted = _dry(tmp_path, "-B", f"{tmp_path}/build/03_evaluate.done", "PHYSICS=explicit")
    assert {_stage(c) for c in restricted} == {"01_dataset-explicit", "02_train-explicit-mlp-paper",
                                               "02_train-explicit-mlp-residual", "03_evaluate"}
    assert "-p physics \"['explicit']\"" in restricted[-1]


# -- the page: no network, and the sections of the stages that ran -------------------------------------------
NETWORK_SCRIPTS = [
    'const m = (await import("https://cdn.example/mermaid.esm.min.mjs")).default;',
    "fetch('https://api.example/data.json').then(r => r.json());",
    "var s = document.createElement('script'); s.src = \"http://cdn.example/x.js\";",
]


@pytest.mark.parametrize("js", NETWORK_SCRIPTS)
def test_check_html_finds_urls_inside_inline_scripts(tmp_path, js):
    page = tmp_path / "index.html"
    base = '<table></table><img src="data:image/png;base64,AAA"/>'
    page.write_text(base + '<script type="module">\n  document.addEventListener("x", async () => {\n    ' + js
                    + "\n  });\n</script>")
    problems = report.check_html(page)
    assert [p for p in problems if "needs the network" in p and "inline script" in p], problems
    stripped = tmp_path / "stripped.html"
    stripped.write_text(pipeline.strip_remote_scripts(page.read_text()))
    assert report.check_html(stripped, content=False) == []
    page.write_text(base + "<script>var x = 1; // no URL</script>"
                    '<style>a { background: url("https://cdn.example/bg.png") }</style>'
                    '<link rel="stylesheet" href="https://cdn.example/a.css">')
    assert pipeline.strip_remote_scripts(page.read_text()).count("<script>") == 1  # a harmless one stays
    assert sorted(p.split(": ", 1)[1] for p in report.check_html(page, content=False)) == [
        "https://cdn.example/a.css", "https://cdn.example/bg.png (in a style)"]


def test_rendered_page_has_no_network_script(tmp_path):
    nb = _tiny_notebook(tmp_path / "tiny.ipynb")
    pipeline.run_stage(nb, tmp_path / "tiny.out.ipynb", {"out_dir": str(tmp_path / "out")}, html=tmp_path / "t.html")
    text = (tmp_path / "t.html").read_text()
    scripts = re.findall(r"<script\b([^>]*)>(.*?)</script>", text, re.S | re.I)
    assert not [s for s in scripts if re.search(r"https?://", s[0] + s[1])]
    assert "mermaid.esm" not in text
    assert not [p for p in report.check_html(tmp_path / "t.html") if "network" in p]


def _page(folder: Path, headings: list[str], links: list[str]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    body = "".join(f'<h2 id="{h.replace(" ", "-")}">{h}<a class="anchor-link" href="#{h}">¶</a></h2>'
                   '<p class="conclusion"><strong>Conclusion.</strong> As shown.</p>' for h in headings)
    body += "".join(f'<a href="{n}">{n}</a>' for n in links)
    for n in links:
        (folder / n).write_text("")
    page = folder / "index.html"
    page.write_text('<table><caption>Table 1. Rows.</caption><tr><th>a</th></tr><tr><td>x</td></tr></table>'
                    '<figure><img alt="a plot" src="data:image/png;base64,AAA"/><figcaption>Figure 1. A plot.'
                    f'</figcaption></figure>{body}')
    return page


def test_check_html_required_sections(tmp_path):
    page = _page(tmp_path, ["Table 1, extended"], [])
    assert report.check_html(page, required_sections=["table 1"]) == []
    problems = report.check_html(page, required_sections=["Datasets", "Table 1"], required_pages=["03_evaluate.html"])
    assert problems == ["missing section: no <h2> heading mentions 'Datasets'",
                        "missing stage page: no link to '03_evaluate.html'"]


def test_check_html_requires_the_sections_of_the_stages_that_ran(tmp_path):
    report_dir, build = tmp_path / "report", tmp_path / "build"
    page = _page(report_dir, ["Key results", "2 · Reproduction: Table 1", "6 · Compute", "8 · Provenance"],
                 ["03_evaluate.html"])
    assert report.check_html(page) == []  # no stamps: nothing required
    nb = _tiny_notebook(tmp_path / "tiny.ipynb")
    for stage in ("01_dataset-explicit", "03_evaluate", "04_report"):
        html = report_dir / ("index.html" if stage == "04_report" else f"{stage}.html")
        if not html.exists():
            html.write_text("")
        stamps.write_done(build / f"{stage}.done", stage, nb, {}, html=html)
    assert report.check_html(page) == [  # the dataset stage ran, but the page lacks its rows
        "missing section: no <h2> heading mentions 'Setup'",
        "missing stage page: no link to '01_dataset-explicit.html'"]
    page = _page(report_dir, ["Key results", "1 · Setup", "2 · Reproduction: Table 1", "6 · Compute",
                              "8 · Provenance"],
                 ["01_dataset-explicit.html", "03_evaluate.html"])
    assert report.check_html(page) == []
    assert report.check_html(page, build_dir=tmp_path / "elsewhere") == []
    # the command line reads the same stamps
    res = subprocess.run([sys.executable, "-m", "quadmppi.report", "check", str(page)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    html = report_dir / "02_train-explicit-mlp-paper.html"
    (build / "02_train-explicit-mlp-paper.done").write_text(json.dumps({"stage": html.stem, "html": str(html)}))
    res = subprocess.run([sys.executable, "-m", "quadmppi.report", "check", str(page)], capture_output=True, text=True)
    assert res.returncode == 1 and "02_train-explicit-mlp-paper.html" in res.stderr


# -- make verify's comparison ------------------------------------------------------------------------------
def _fake_run(run: Path, table: str, weight: float, wall: float) -> None:
    import torch

    (run / "results").mkdir(parents=True)
    (run / "models").mkdir()
    (run / "results" / "table1.csv").write_text(table)
    torch.save({"state_dict": {"w": torch.tensor([1.0, weight])}, "history": {"epoch": [0, 1], "wall_s": [wall, 2.0]}},
               run / "models" / "explicit-mlp-paper.pt")
    nb = _tiny_notebook(run / "tiny.ipynb")
    stamps.write_done(run / "build" / "02.done", "02", nb, {}, [run / "models" / "explicit-mlp-paper.pt"])
    stamps.write_done(run / "build" / "03.done", "03", nb, {}, [run / "results" / "table1.csv"])


def test_verify_ignores_wall_clock_fields_and_prints_the_first_difference(tmp_path, capsys):
    header = "physics,model,pos_err_mean,ms_per_step\n"
    _fake_run(tmp_path / "run-a", header + "explicit,analytical,0.25,1.5\n", 2.0, 0.1)
    _fake_run(tmp_path / "run-b", header + "explicit,analytical,0.25,1.7\n", 2.0, 0.3)
    assert verify_mod.main(["--dir", str(tmp_path), "--compare-only"]) == 0
    out = capsys.readouterr().out
    assert "same       models/explicit-mlp-paper.pt" in out and "same       results/table1.csv" in out
    (tmp_path / "run-b").rename(tmp_path / "old-b")
    _fake_run(tmp_path / "run-b", header + "explicit,analytical,0.26,1.5\n", 2.5, 0.1)
    assert verify_mod.main(["--dir", str(tmp_path), "--compare-only"]) == 1
    out = capsys.readouterr().out
    assert "DIFFERENT  results/table1.csv" in out
    assert "row 0 (physics=explicit, model=analytical), column 'pos_err_mean': 0.25 vs 0.26" in out
    assert "DIFFERENT  models/explicit-mlp-paper.pt" in out and "['state_dict']['w'][1]: 2.0 vs 2.5" in out


def test_an_interrupt_the_executor_swallows_still_fails_the_stage(tmp_path, monkeypatch):
    """If papermill catches the Ctrl-C (to interrupt its kernel) and returns, the stage is still not done."""
    import signal

    import papermill as pm

    def swallowing(src, dst, **kw):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)  # the handler raises here
        except KeyboardInterrupt:
            pass
        Path(dst).write_text(Path(src).read_text())

    monkeypatch.setattr(pm, "execute_notebook", swallowing)
    nb = _tiny_notebook(tmp_path / "tiny.ipynb")
    done = tmp_path / "tiny.done"
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt, match="interrupted"):
        pipeline.run_stage(nb, tmp_path / "x.ipynb", {"out_dir": str(tmp_path / "out")}, done=done)
    assert not done.exists() and not (tmp_path / "x.ipynb").exists()
    assert signal.getsignal(signal.SIGINT) is before  # the handler was put back


def test_rendered_stage_page_has_no_progress_bars_and_no_machine_path(tmp_path):
    """stderr (tqdm bars, warnings naming the venv's path) stays in the terminal; results keep their stdout."""
    from quadmppi.pipeline.runner import render_html

    nb = nbformat.v4.new_notebook()
    cell = nbformat.v4.new_code_cell("x = 1")
    cell.outputs = [nbformat.v4.new_output("stream", name="stderr", text="100%|##########| 30/30 [00:01<00:00]\n"),
                    nbformat.v4.new_output("stream", name="stdout", text=f"table written to {Path.cwd()}/results\n")]
    nb.cells.append(cell)
    src, html = tmp_path / "e.ipynb", tmp_path / "e.html"
    nbformat.write(nb, str(src))
    render_html(src, html)
    text = html.read_text()
    assert "30/30" not in text and "table written to ./results" in text and str(Path.cwd()) not in text
