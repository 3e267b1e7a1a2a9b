"""The evaluation's per-setup cache (``evaluation.cache``) and the progress lines for the terminal (``core.progress``).

A rebuild with a cache must give the bits a build from scratch gives: here a small Table 1 (the PID, MPPI with the
analytical model and with a learned checkpoint) is built, one checkpoint is retrained, and the rebuild — which
flies only that checkpoint's setup — is compared with a clean build of the same inputs.
"""

from __future__ import annotations

import io
import shutil
from dataclasses import asdict, replace
from pathlib import Path

import pandas as pd
import pytest

from quadmppi.control.mppi import MPPIConfig
from quadmppi.core.progress import MARK, Eta, duration, progress_line
from quadmppi.data.dataset import DatasetConfig, generate_dataset, load_dataset
from quadmppi.evaluation import runner
from quadmppi.evaluation.cache import SetupCache, source_hash
from quadmppi.evaluation.runner import Setup, TableRun, run_tables
from quadmppi.learning.checkpoints import get_model, model_inputs, save_model
from quadmppi.learning.training import TrainConfig, train_model
from quadmppi.pipeline.runner import ProgressForward

CFG = MPPIConfig(K=32, T=8)
SETUPS = [Setup("explicit", "none", "pid", "none"), Setup("explicit", "analytical", "mppi", "controlled"),
          Setup("explicit", "mlp-paper", "mppi", "controlled")]
TIMING = ["ms_per_step"]  # wall-clock columns: the only ones a clean build may differ in


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A tiny dataset and a one-epoch mlp-paper checkpoint trained on it."""
    root = tmp_path_factory.mktemp("cache_world")
    data, models = root / "data", root / "models"
    ds = load_dataset(generate_dataset(DatasetConfig(n_episodes=3, n_drones=2, seed=1), data, progress=False,
                                       workers=1))
    train(ds, models, seed=0)
    return ds, data, models


def train(ds, models: Path, seed: int) -> Path:
    model, hist = train_model("mlp-paper", ds, TrainConfig(epochs=1, seed=seed), progress=False)
    return save_model(models / "explicit-mlp-paper.pt", model, ds, TrainConfig(epochs=1, seed=seed), hist)


def build(data: Path, models: Path, cache_dir: Path | None, flown: list | None = None, cfg: MPPIConfig = CFG,
          trace_dir: Path | None = None, **kw):
    """notebook 03's call on the small table: (episodes, times) of one group, two episodes of 0.4 s."""
    cache = None if cache_dir is None else SetupCache(
        cache_dir, inputs=lambda s: model_inputs(s.physics, s.model, models, data))
    evaluate = runner.evaluate

    def spy(physics, controller, trajs, model=None, **kw):
        if flown is not None:
            flown.append((physics, controller, None if model is None else type(model).__name__))
        return evaluate(physics, controller, trajs, model=model, **kw)

    runner.evaluate = spy
    try:
        kw = {"max_duration_s": 0.4, "progress": False, **kw}
        [(ep, tm)] = run_tables([TableRun(SETUPS, 2, cfg, trace_dir)], lambda ph, m: get_model(ph, m, models, data),
                                cache=cache, **kw)
    finally:
        runner.evaluate = evaluate
    return ep, tm


def test_a_rebuild_with_nothing_changed_reads_every_setup_back_bit_for_bit(world, tmp_path):
    _, data, models = world
    first_flown, again_flown = [], []
    first = build(data, models, tmp_path / "cache", first_flown)
    again = build(data, models, tmp_path / "cache", again_flown)
    assert len(first_flown) == 3 and again_flown == []
    pd.testing.assert_frame_equal(first[0], again[0], check_exact=True)  # timings included: they are read back
    pd.testing.assert_frame_equal(first[1], again[1], check_exact=True)


def test_a_changed_checkpoint_reflies_only_its_setup_and_equals_a_clean_build(world, tmp_path):
    ds, data, models = world
    mine = tmp_path / "models"
    shutil.copytree(models, mine)
    build(data, mine, tmp_path / "cache")
    before = (mine / "explicit-mlp-paper.pt").read_bytes()
    train(ds, mine, seed=7)  # retrained: other weights
    assert (mine / "explicit-mlp-paper.pt").read_bytes() != before
    flown = []
    rebuilt, _ = build(data, mine, tmp_path / "cache", flown)
    assert [f[:2] for f in flown] == [("explicit", "mppi")] and flown[0][2] != "AnalyticalModel"
    clean, _ = build(data, mine, None)
    pd.testing.assert_frame_equal(rebuilt.drop(columns=TIMING), clean.drop(columns=TIMING), check_exact=True)


def test_every_part_of_the_key_changes_it(world, tmp_path):
    _, data, models = world
    cache = SetupCache(tmp_path, inputs=lambda s: model_inputs(s.physics, s.model, models, data))
    s, settings = SETUPS[2], {"threads": 1, "flush_denormal": True}
    run = {"n_episodes": 2, "seed": 5, "mppi_cfg": {"K": 32}}
    base = cache.key(cache.key_parts(s, settings, **run))
    assert cache.key(cache.key_parts(s, settings, **run)) == base  # deterministic
    others = [cache.key_parts(SETUPS[1], settings, **run),
              cache.key_parts(s, {**settings, "threads": 2}, **run),
              cache.key_parts(s, settings, **{**run, "n_episodes": 3}),
              cache.key_parts(s, settings, **{**run, "seed": 6}),
              cache.key_parts(s, settings, **{**run, "mppi_cfg": {"K": 64}})]
    assert len({cache.key(p) for p in others} | {base}) == 6
    # the bytes of an input file, and the evaluation's source
    moved = tmp_path / "models"
    shutil.copytree(models, moved)
    other = SetupCache(tmp_path, inputs=lambda s: [moved / "explicit-mlp-paper.pt", data / "explicit.json"])
    same = cache.key(other.key_parts(s, settings, **run))
    (moved / "explicit-mlp-paper.pt").write_bytes(b"x" + (moved / "explicit-mlp-paper.pt").read_bytes())
    assert cache.key(other.key_parts(s, settings, **run)) != same
    src = tmp_path / "pkg"
    shutil.copytree(Path(runner.__file__).parents[1], src, ignore=shutil.ignore_patterns("__pycache__"))
    assert source_hash(src) == source_hash()
    (src / "control" / "mppi.py").write_text((src / "control" / "mppi.py").read_text() + "\n# edited\n")
    source_hash.cache_clear()
    assert source_hash(src) != source_hash()
    src2 = tmp_path / "pkg2"
    shutil.copytree(src, src2)
    (src2 / "report" / "findings.py").write_text("# the report is not part of the evaluation\n")
    (src2 / "evaluation" / "closed_loop.py").write_text("# nor is notebook 06's driver\n")
    assert source_hash(src2) == source_hash(src)


def test_no_evaluated_module_imports_what_the_key_leaves_out():
    """``NOT_EVALUATED`` may leave a module out of the key only if no module of the evaluated subpackages imports it."""
    import re

    from quadmppi.evaluation.cache import NOT_EVALUATED, SOURCE_PACKAGES

    root = Path(runner.__file__).parents[1]
    for left_out in NOT_EVALUATED:
        module = "quadmppi." + left_out.removesuffix(".py").replace("/", ".")
        stem = module.rsplit(".", 1)[1]
        package = module.rsplit(".", 1)[0]
        pattern = re.compile(rf"{re.escape(module)}\b|from {re.escape(package)} import[^\n]*\b{stem}\b"
                             rf"|from \.{stem}\b|from \. import[^\n]*\b{stem}\b")
        for pkg in SOURCE_PACKAGES:
            for f in (root / pkg).glob("*.py"):
                if f"{pkg}/{f.name}" not in NOT_EVALUATED:
                    assert not pattern.search(f.read_text()), f"{pkg}/{f.name} imports {module}"


def test_an_unreadable_or_foreign_entry_is_flown_again(world, tmp_path):
    _, data, models = world
    first = build(data, models, tmp_path)
    entries = sorted(tmp_path.glob("*.pkl"))
    assert len(entries) == 3
    entries[0].write_bytes(entries[0].read_bytes()[:100])  # truncated
    flown = []
    again = build(data, models, tmp_path, flown)
    assert len(flown) == 1
    pd.testing.assert_frame_equal(first[0].drop(columns=TIMING), again[0].drop(columns=TIMING), check_exact=True)
    cache = SetupCache(tmp_path)
    parts = cache.key_parts(SETUPS[0], {"threads": 1})
    cache.put(parts, ("value",))
    assert cache.get(parts) == ("value",)
    assert cache.get({**parts, "setup": "other"}) is None


def test_progress_lines_count_setups_and_say_what_was_read_back(world, tmp_path, capsys):
    _, data, models = world
    build(data, models, tmp_path)
    first = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith(MARK)]
    build(data, models, tmp_path)
    again = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith(MARK)]
    assert len(first) == len(again) == 3
    assert first[0].startswith(MARK + "setup 1 of 3 (") and "2 episodes) flown in" in first[0]
    assert all("read back from the cache" in ln for ln in again) and again[-1].endswith("done")
    assert "pos" not in "".join(first)  # counts and times only, never a result


def test_the_stage_runner_forwards_only_progress_lines_with_the_stage_name():
    out = io.StringIO()
    fwd = ProgressForward("03_evaluate", out)
    fwd.write("a warning\n" + MARK + "setup 1 of 2 (x)")
    assert out.getvalue() == ""  # the progress line is not complete yet
    fwd.write(" flown in 3 s\n\rbar 50%|#####\n" + MARK + "setup 2 of 2\n")
    assert out.getvalue() == "03_evaluate: setup 1 of 2 (x) flown in 3 s\n03_evaluate: setup 2 of 2\n"


def test_the_stage_runner_finds_progress_lines_behind_a_text_progress_bar():
    """tqdm without widgets redraws with a carriage return and no newline; the marked line follows it."""
    from tqdm import tqdm

    sink = io.StringIO()
    fwd = ProgressForward("01_dataset-explicit", io.StringIO())
    bar = tqdm(total=3, file=sink, mininterval=0)
    for k in range(3):
        bar.update()
        sink.write(MARK + f"dataset explicit: {k + 1} of 3 episodes\n")
    bar.close()
    fwd.write(sink.getvalue())
    assert fwd.out.getvalue().splitlines() == [f"01_dataset-explicit: dataset explicit: {k} of 3 episodes"
                                               for k in (1, 2, 3)]


def test_eta_extrapolates_the_paid_units_only():
    eta = Eta(10.0, started=0.0)
    assert eta.left_s() is None
    eta.done(4.0, free=True)  # read back: no rate yet
    assert eta.left_s() is None
    eta.done(2.0)  # the elapsed time is perf_counter's since 0; the rate: elapsed / 2 paid units
    left, elapsed = eta.left_s(), eta.elapsed_s()
    assert left == pytest.approx(elapsed * 4.0 / 2.0, rel=1e-3)
    assert [duration(s) for s in (42, 210, 3900)] == ["42 s", "3.5 min", "1 h 05 min"]


def test_progress_line_goes_to_stderr_on_one_line(capsys):
    progress_line("two\nlines")
    err = capsys.readouterr().err
    assert err == MARK + "two lines\n"


def test_an_mppi_setting_reflies_the_mppi_setups_only(world, tmp_path):
    """A setting the key holds (here K) is not read back from an entry of another setting; the PID ignores it."""
    _, data, models = world
    build(data, models, tmp_path)
    flown = []
    build(data, models, tmp_path, flown, cfg=replace(CFG, K=24))
    assert [f[1] for f in flown] == ["mppi", "mppi"]


def test_a_stage_prints_its_progress_to_the_terminal_and_not_into_its_page(tmp_path, capsys):
    import nbformat

    nb = nbformat.v4.new_notebook(metadata={"kernelspec": {"name": "python3", "language": "python",
                                                           "display_name": "Python 3"}})
    params = nbformat.v4.new_code_cell("n = 2")
    params.metadata["tags"] = ["parameters"]
    nb.cells = [params, nbformat.v4.new_code_cell(
        "from quadmppi.core.progress import progress_line\n"
        "for k in range(n):\n    progress_line(f'unit {k + 1} of {n}')\nprint('the result')")]
    src = tmp_path / "probe.ipynb"
    nbformat.write(nb, str(src))
    from quadmppi.pipeline.runner import run_stage

    run_stage(src, tmp_path / "probe.out.ipynb", {"n": 3}, html=tmp_path / "probe.html", stage="probe")
    out = capsys.readouterr().out
    assert "probe: unit 1 of 3\nprobe: unit 2 of 3\nprobe: unit 3 of 3\n" in out
    page = (tmp_path / "probe.html").read_text()
    assert "the result" in page and "unit 1 of 3" not in page


@pytest.mark.parametrize("change", [{"sim_seed": 1}, {"max_duration_s": 0.3}, {"seed": 7}, {"trace": True},
                                    {"task_set": "gen-tune"}])
def test_every_argument_of_the_evaluation_is_in_the_runners_key(world, tmp_path, change):
    _, data, models = world
    build(data, models, tmp_path / "cache")
    flown = []
    kw = dict(change)
    trace = tmp_path / "traces" if kw.pop("trace", False) else None
    build(data, models, tmp_path / "cache", flown, trace_dir=trace, **kw)
    assert len(flown) == 3, change


def test_a_regenerated_dataset_reflies_the_identified_analytical_model(world, tmp_path):
    _, data, models = world
    mine = tmp_path / "data"
    shutil.copytree(data, mine)
    build(mine, models, tmp_path / "cache")
    meta = mine / "explicit.json"
    meta.write_text(meta.read_text().replace('"wall_s"', '"wall_s_"'))  # its metadata changed (not its hash)
    flown = []
    build(mine, models, tmp_path / "cache", flown)
    assert sorted(f[2] or "pid" for f in flown) != [] and ("explicit", "pid", None) not in flown
    assert len(flown) == 2  # the analytical model reads the dataset, the learned one is checked against it


def test_forked_workers_mix_flown_and_read_back_setups_bit_for_bit(world, tmp_path):
    _, data, models = world
    serial, _ = build(data, models, None)
    build(data, models, tmp_path / "cache", cfg=CFG)
    (next(iter(sorted((tmp_path / "cache").glob("*.pkl"))))).unlink()  # one setup to fly again
    mixed, _ = build(data, models, tmp_path / "cache", executor="processes")
    pd.testing.assert_frame_equal(serial.drop(columns=TIMING), mixed.drop(columns=TIMING), check_exact=True)


def test_a_failed_setup_is_named_among_all_with_the_read_back_ones_kept(world, tmp_path):
    from quadmppi.core.executor import TasksFailed

    _, data, models = world
    build(data, models, tmp_path / "cache")
    for f in sorted((tmp_path / "cache").glob("*.pkl")):
        f.unlink()
        break
    evaluate = runner.evaluate
    runner.evaluate = lambda *a, **k: (_ for _ in ()).throw(RuntimeError("boom"))
    try:
        with pytest.raises(TasksFailed) as err:
            run_tables([TableRun(SETUPS, 2, CFG)], lambda ph, m: get_model(ph, m, models, data), max_duration_s=0.4,
                       progress=False, cache=SetupCache(tmp_path / "cache", inputs=lambda s: model_inputs(
                           s.physics, s.model, models, data)), executor="processes")
    finally:
        runner.evaluate = evaluate
    e = err.value
    assert str(e).startswith("1 of 3 tasks failed") and len(e.failures) == 1
    ep, _ = e.tables[0]
    lost = SETUPS[e.failures[0].index]  # the setup whose entry was removed: flown, and it failed
    assert e.failures[0].label == " ".join(asdict(lost).values())
    assert len(ep) == 4 and set(zip(ep.model, ep.controller, strict=True)) == {
        (s.model, s.controller) for s in SETUPS if s != lost}


def test_an_unwritable_cache_costs_the_cache_not_the_evaluation(world, tmp_path, capsys):
    _, data, models = world
    blocked = tmp_path / "file"
    blocked.write_text("a file where the cache folder should be")
    ep, _ = build(data, models, blocked / "cache")
    assert len(ep) == 6
    assert "cache: not stored" in capsys.readouterr().err
