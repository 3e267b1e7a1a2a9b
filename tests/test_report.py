"""What notebooks 00, 01 and 04 show: the abstract beside the paper, the collected prediction error,
the traces, the Q-preset comparison, the dataset summaries, the result tables (quadmppi.report.tables)
and the simulator demo's summary (quadmppi.evaluation.demo). None of the readers writes a file."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.data.dataset import DatasetConfig, generate_dataset, load_dataset
from quadmppi.evaluation import demo
from quadmppi.models import registry
from quadmppi.report import provenance, summary_figures, tables
from quadmppi.report import tables as report

COLS = ["physics", "model", "controller", "q_preset", "n_episodes", "pos_err_mean", "pos_err_std", "rot_err_mean",
        "rot_err_std", "crash_rate", "ms_per_step"]


def _table1(rows=None) -> pd.DataFrame:
    """A fake Table 1: (physics, model, controller, q, pos, rot) with n_episodes 5 and std 0.01."""
    rows = rows if rows is not None else [
        ("explicit", "none", "pid", "none", 0.05, 0.02),
        ("explicit", "analytical", "mppi", "controlled", 0.111, 0.222),
        ("explicit", "mlp-paper", "mppi", "controlled", 0.333, 0.444),
        ("explicit", "mlp-residual", "mppi", "controlled", 0.121, 0.232),
        ("explicit", "analytical", "mppi", "aggressive", 0.0123, 1.5),
        ("explicit", "analytical", "mppi", "hand-tuned", 0.0234, 0.0456),
        ("pybullet", "analytical", "mppi", "controlled", 0.141, 0.25),
        ("pybullet", "mlp-residual", "mppi", "controlled", 0.151, 0.26),
        ("pybullet-aero", "analytical", "mppi", "controlled", 0.2, 0.3),
        ("pybullet-aero", "mlp-residual", "mppi", "controlled", 0.1, 0.3),
        ("pybullet-aero", "oracle", "mppi", "controlled", 0.05, 0.3),
    ]
    return pd.DataFrame([(ph, m, c, q, 5, p, 0.01, r, 0.01, 0.0, 1.0) for ph, m, c, q, p, r in rows], columns=COLS)


def _files(root) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in root.rglob("*")}


# -- the abstract ---------------------------------------------------------------------------------
def test_paper_row():
    assert tables.paper_row("explicit", "mlp-paper").paper_pos_err_mean == pytest.approx(0.6054)
    assert tables.paper_row("pybullet-aero", "oracle") is None


# -- prediction error -----------------------------------------------------------------------------
def _pred(physics, learned, extra=("analytical",), scale=1.0):
    rows = [{"horizon_s": h, "pos_err_m": scale * h, "att_err_rad": scale * h / 10, "n_windows": 40,
             "physics": physics, "model": m, "n_episodes": 3} for m in (learned, *extra) for h in (0.1, 0.5)]
    return pd.DataFrame(rows)


def test_load_prediction_errors_collects_the_registered_files_read_only(tmp_path):
    d = tmp_path / "prediction"
    d.mkdir()
    _pred("explicit", "mlp-paper").to_csv(d / "explicit-mlp-paper.csv", index=False)
    # the second file of a physics repeats its analytical rows (with other numbers here)
    _pred("explicit", "mlp-residual", scale=9.0).to_csv(d / "explicit-mlp-residual.csv", index=False)
    aero = _pred("pybullet-aero", "mlp-residual", ("analytical", "oracle"))
    aero.to_csv(d / "pybullet-aero-mlp-residual.csv", index=False)
    mse = pd.DataFrame({"physics": ["explicit"], "model": ["mlp-paper"], "ax": [1.0]})
    mse.to_csv(d / "explicit-mlp-paper-mse.csv", index=False)
    _pred("moon", "mlp-paper").to_csv(d / "moon-mlp-paper.csv", index=False)  # not a registered physics
    before = _files(tmp_path)
    pred = tables.load_prediction_errors(tmp_path)
    assert _files(tmp_path) == before  # reads only: no prediction_error.csv
    assert list(pred.columns) == tables.PREDICTION_COLUMNS
    assert not pred.duplicated(["physics", "model", "horizon_s"]).any()
    got = pred.groupby(["physics", "model"], sort=False).size()
    assert list(got.index) == [("explicit", "mlp-paper"), ("explicit", "analytical"), ("explicit", "mlp-residual"),
                               ("pybullet-aero", "mlp-residual"), ("pybullet-aero", "analytical"),
                               ("pybullet-aero", "oracle")]
    assert (got == 2).all()
    ana = pred[(pred.physics == "explicit") & (pred.model == "analytical")]
    assert list(ana.pos_err_m) == [0.1, 0.5]  # the first file's rows


def test_load_prediction_errors_without_files(tmp_path):
    pred = tables.load_prediction_errors(tmp_path)
    assert pred.empty and list(pred.columns) == tables.PREDICTION_COLUMNS


# -- traces ---------------------------------------------------------------------------------------
def _trace(path, offset=0.0, roll=0.0, n=6):
    t = np.arange(n) / 48
    ref = np.zeros((n, 12))
    ref[:, 0] = t
    states = np.zeros((n, 13))
    states[:, 0] = t + offset * np.linspace(0, 1, n)
    states[:, 3:7] = rotations.rpy_to_quat(np.array([roll, 0.0, 0.0]))
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, t=t, states=states, rpm=np.zeros((n - 1, 4)), ref=ref, duration=t[-1])


def test_load_traces_takes_the_model_names_from_the_registry(tmp_path, monkeypatch):
    tr = tmp_path / "traces"
    for m in ("oracle", "analytical", "mlp-residual"):
        _trace(tr / f"explicit-{m}-mppi-controlled.npz")
    _trace(tr / "explicit-analytical-mppi-hand-tuned.npz", offset=1.0)
    _trace(tr / "explicit-none-pid-none.npz")
    _trace(tr / "pybullet-analytical-mppi-controlled.npz")
    before = _files(tmp_path)
    got = tables.load_traces(tmp_path, "explicit")
    assert list(got) == [m for m in registry.MODEL_NAMES if m in ("analytical", "mlp-residual", "oracle")]
    assert set(got["analytical"]) == {"t", "states", "rpm", "ref", "duration"}
    assert list(tables.load_traces(tmp_path, "explicit", pid=True)) == ["pid", *got]
    assert list(tables.load_traces(tmp_path, "explicit", q="hand-tuned")) == ["analytical"]
    assert list(tables.load_traces(tmp_path, "explicit", models=["oracle", "mlp-paper"])) == ["oracle"]
    assert tables.load_traces(tmp_path, "pybullet-aero") == {}
    monkeypatch.setattr(registry, "MODEL_NAMES", ("oracle", "analytical"))
    assert list(tables.load_traces(tmp_path, "explicit")) == ["oracle", "analytical"]
    assert _files(tmp_path) == before


def test_preset_comparison_from_table1_and_the_traces(tmp_path):
    t1 = _table1()
    _trace(tmp_path / "traces" / "explicit-analytical-mppi-controlled.npz", offset=0.25, roll=0.1)
    _trace(tmp_path / "traces" / "explicit-analytical-mppi-aggressive.npz", offset=0.5, roll=-0.4)
    # no trace for "hand-tuned": left out; a trace without a table row: left out
    _trace(tmp_path / "traces" / "explicit-analytical-mppi-extreme.npz")
    before = _files(tmp_path)
    cmp = tables.preset_comparison(t1, tmp_path)
    assert list(cmp.index) == ["controlled", "aggressive"]
    assert cmp.loc["controlled", "mean position error, all episodes (m)"] == 0.111
    assert cmp.loc["aggressive", "rotation error, all episodes (rad)"] == 1.5
    assert cmp.loc["controlled", "this episode: max error (m)"] == pytest.approx(0.25)
    assert cmp.loc["aggressive", "this episode: max error (m)"] == pytest.approx(0.5)
    assert cmp.loc["aggressive", "max |roll|, |pitch| (rad)"] == pytest.approx(0.4, abs=1e-3)
    assert list(tables.preset_traces(t1, tmp_path)) == ["controlled", "aggressive"]
    assert tables.preset_comparison(t1, tmp_path, physics="pybullet").empty
    assert _files(tmp_path) == before


# -- datasets -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("data")
    generate_dataset(DatasetConfig(physics="explicit", n_episodes=2, n_drones=2, seed=0), d, progress=False, workers=1)
    return d


def test_dataset_card(data_dir):
    path = data_dir / "explicit.parquet"
    ds = load_dataset(path)
    from quadmppi.data.dataset import dataset_card

    card = dataset_card(ds, path)
    assert card["physics"] == "explicit" and card["episodes"] == 2 and card["drones per episode"] == 2
    assert card["rows"] == len(ds.df)
    assert card["file hash"] == ds.meta["hash"][:16] + "…"
    assert card["split (episodes train/val/test)"].count("/") == 2
    assert sum(int(p.split(": ")[1]) for p in card["task mix"].split(", ")) == 2


def test_dataset_summary_loads_and_validates_every_dataset(data_dir, tmp_path):
    before = _files(data_dir)
    s = tables.dataset_summary(data_dir)
    assert _files(data_dir) == before
    assert list(s.index) == ["explicit"] and s.loc["explicit", "episodes"] == 2
    assert s.loc["explicit", "rows"] == len(load_dataset(data_dir / "explicit.parquet").df)
    assert s.loc["explicit", "low-altitude fraction"] == 0.0
    assert tables.dataset_summary(tmp_path).empty
    # a half-written temporary file is skipped; a damaged dataset is refused, not summarised
    (tmp_path / "explicit.parquet").write_bytes((data_dir / "explicit.parquet").read_bytes()[:-10])
    (tmp_path / "explicit.json").write_bytes((data_dir / "explicit.json").read_bytes())
    (tmp_path / ".explicit.tmp1.parquet").write_bytes(b"partial")
    with pytest.raises(ConfigError, match="hash"):
        tables.dataset_summary(tmp_path)


# -- result tables, links -------------------------------------------------------------------------
def test_result_tables_skip_missing_and_empty_files(tmp_path):
    (tmp_path / "sweep.csv").write_text("\n")  # what an empty DataFrame's to_csv once gave
    (tmp_path / "bench_mppi.csv").write_text("impl,ms\n")  # a header only
    pd.DataFrame({"stage": ["a"], "wall_s": [1.0]}).to_csv(tmp_path / "timings.csv", index=False)
    pd.DataFrame({"physics": ["x"], "wall_s": [2.0]}).to_csv(tmp_path / "eval_timings.csv", index=False)
    got = tables.result_tables(tmp_path)
    assert list(got) == ["eval_timings.csv", "timings.csv"]
    assert got["timings.csv"].wall_s.tolist() == [1.0]


def test_stage_links_html(tmp_path):
    for n in ("01_dataset-explicit.html", "00_simulator.html", "index.html"):
        (tmp_path / n).write_text("")
    html = provenance.stage_links_html(tmp_path)
    assert html == ('<p>Executed notebooks: <a href="00_simulator.html">00_simulator</a> · '
                    '<a href="01_dataset-explicit.html">01_dataset-explicit</a></p>')


# -- notebook 00 ----------------------------------------------------------------------------------
def test_demo_summary():
    def flight(pos):
        return SimpleNamespace(pos=np.asarray(pos, dtype=float)[:, None, :])

    flights = {"a": {"hover": flight([[0, 0, 1], [0.001, 0, 1], [0, 0, 0.997]]),
                     "step": flight([[0, 0, 1], [0.5, 0, 1.3]]), "step_target": np.array([0.5, 0.0, 1.304])},
               "b": {"hover": flight([[0, 0, 1], [0, 0, 1]]), "step": flight([[0, 0, 1], [0.5, 0, 1.3]]),
                     "step_target": np.array([0.5, 0.0, 1.3])}}
    s = demo.summary(flights)
    assert list(s.index) == ["a", "b"] and list(s.columns) == ["hover drift (mm)", "step final error (mm)"]
    assert s.loc["a", "hover drift (mm)"] == pytest.approx(3.0)
    assert s.loc["a", "step final error (mm)"] == pytest.approx(4.0)
    assert s.loc["b"].tolist() == [0.0, 0.0]


def test_paired_statements_compare_the_same_episodes_and_say_not_significant():
    import numpy as np
    import pandas as pd

    from quadmppi.report.tables import paired_statements

    rng = np.random.default_rng(0)
    base = rng.uniform(0.02, 0.05, 40)
    rows = []
    for model, q, err in (("none", "none", 2 * base), ("analytical", "controlled", base),
                          ("mlp-residual", "controlled", 0.6 * base),
                          ("mlp-paper", "controlled", base + rng.normal(0, 0.01, 40))):
        rows += [{"physics": "explicit", "model": model, "q_preset": q, "episode": i, "pos_err": e}
                 for i, e in enumerate(err)]
    lines = paired_statements(pd.DataFrame(rows))
    assert len(lines) == 3
    assert lines[0].startswith("**explicit**: MPPI-analytical is 50 % lower than PID")
    assert "MPPI-mlp-residual is 40 % lower than MPPI-analytical" in lines[1]
    assert "not significant" in lines[2] and "paired over 40 episodes" in lines[2]


def test_section_comparison_of_two_pages(tmp_path):
    from quadmppi.report.check import compare_sections, main, section_headings

    a, b = tmp_path / "a.html", tmp_path / "b.html"
    a.write_text('<h1>T</h1><h2 id="x">1 · Table 1<a href="#x">¶</a></h2><p>..</p><h2>2 · Figure-8</h2>')
    b.write_text('<h2>1 · Table 1</h2><h2>2 ·  Figure-8</h2>')
    assert section_headings(a) == ["1 · Table 1", "2 · Figure-8"]
    assert compare_sections(a, b) == [] and main(["sections", str(a), str(b)]) == 0
    b.write_text("<h2>1 · Table 1</h2>")
    assert compare_sections(a, b) == [f"only in {a}: '2 · Figure-8'"]
    assert main(["sections", str(a), str(b)]) == 1


def _gen_families():
    rows = []
    for m, base in (("none", 0.02), ("analytical", 0.01)):
        for t in ("circle", "polygon"):
            for st, f in (("rest", 1.0), ("moving", 3.0)):
                if t == "polygon" and st == "moving":
                    continue
                rows.append({"physics": "explicit", "model": m, "controller": "pid" if m == "none" else "mppi",
                             "q_preset": "none" if m == "none" else "controlled", "task": t, "start": st,
                             "n_episodes": 2, "pos_err_mean": base * f * (2.0 if t == "polygon" else 1.0),
                             "crash_rate": 0.5 if (m == "none" and st == "moving") else 0.0})
    return pd.DataFrame(rows)


def test_generalisation_per_family_by_hand():
    fam = _gen_families()
    piv = report.generalisation_families(fam)
    assert piv.loc[("explicit", "PID"), ("circle", "moving")] == pytest.approx(0.06)
    fig = summary_figures.generalisation_bars(fam, "explicit")
    assert len(fig.axes[0].patches) == 6 and fig.axes[0].get_yscale() == "log"
    with pytest.raises(ConfigError, match="physics='pybullet'"):
        summary_figures.generalisation_bars(fam, "pybullet")


def test_smoothness_against_the_pid_counts_all_episodes_and_those_neither_crashed():
    # 4 episodes; the PID crashes in episode 3 with a chattering 100 RPM/step; MPPI 30 everywhere
    base = {"physics": "explicit", "q_preset": "none", "model": "none", "controller": "pid"}
    pid = [{**base, "episode": i, "du_mean": d, "crashed": i == 3} for i, d in enumerate([10.0, 20.0, 10.0, 100.0])]
    mppi = [{**base, "model": "analytical", "controller": "mppi", "q_preset": "controlled", "episode": i,
             "du_mean": 30.0, "crashed": False} for i in range(4)]
    few = [{**r, "q_preset": "hand-tuned"} for r in mppi[:2]]  # a row of fewer episodes: the PID's first two
    out = report.smoothness_vs_pid(pd.DataFrame(pid + mppi + few)).set_index("q_preset")
    assert out.loc["controlled", "ratio, all"] == pytest.approx(30.0 / 35.0)
    assert out.loc["controlled", "ratio, neither crashed"] == pytest.approx(30.0 / (40.0 / 3))
    assert out.loc["controlled", "neither crashed"] == 3
    assert out.loc["controlled", "PID |Δu|, neither crashed"] == pytest.approx(40 / 3)
    assert not out.loc["controlled", "within"]  # 0.86× over all, 2.25× without the crash
    assert out.loc["hand-tuned", "ratio, all"] == pytest.approx(2.0) and out.loc["hand-tuned", "within"]
    assert list(out.index) == ["controlled", "hand-tuned"]




def test_slow_family_pairs_every_mppi_row_with_the_pid_and_names_the_best_model():
    from quadmppi.report import findings

    rng = np.random.default_rng(1)
    base = rng.uniform(0.002, 0.004, 30)
    rows = []
    for ph, per_model in (("explicit", {"none": base, "analytical": 0.8 * base}),
                          ("realistic", {"none": 10 * base, "analytical": 30 * base, "oracle": 12 * base,
                                         "mlp-residual": 9 * base})):
        for m, err in per_model.items():
            crashed = np.zeros(30, bool)
            if m == "analytical" and ph == "realistic":
                crashed[0] = True  # a crashed model is never the best
            rows += [{"physics": ph, "model": m, "q_preset": "none" if m == "none" else "controlled", "episode": i,
                      "pos_err": e, "crashed": c} for i, (e, c) in enumerate(zip(err, crashed, strict=True))]
    slow = findings.slow_family(pd.DataFrame(rows))
    assert list(slow["world"]) == ["explicit"] + ["realistic"] * 3
    np.testing.assert_allclose(slow["ratio"], [0.8, 3.0, 1.2, 0.9])
    assert (slow["ratio_lo"] <= slow["ratio"] + 1e-12).all()
    assert slow["paired episodes"].eq(30).all()
    np.testing.assert_allclose(slow["MPPI ≤ PID (share of episodes)"], [1.0, 0.0, 0.0, 1.0])
    best = findings.slow_best(slow)
    assert list(zip(best["world"], best["controller · model"], strict=True)) == \
        [("explicit", "MPPI · analytical"), ("realistic", "MPPI · mlp-residual")]
    text = findings.slow_sentence(best)
    assert "0.800–0.900×" in text and "at or below the PID's in every world" in text
    worse = best.assign(ratio=[0.8, 1.2], ratio_lo=[0.7, 1.1])
    assert "above the PID's on `realistic` (0.900× [" in findings.slow_sentence(worse)  # its interval's text
    assert "not significant" in findings.slow_sentence(worse.assign(ratio_lo=[0.7, 0.95]))
    assert findings.slow_family(None).empty


def test_the_lagged_worlds_table_shows_each_mppi_row_against_its_worlds_feedback_controller():
    from quadmppi.report import findings

    rows = [("crazyflow", "pid", 26, 0.238, None, np.nan, np.nan, np.nan, np.nan),
            ("crazyflow", "mppi-analytical", 100, 0.795, "crazyflow-mellinger", 0.69, 0.62, 0.75, 7.3),
            ("crazyflow", "mppi-identified", 0, 0.0527, "crazyflow-mellinger", -0.0561, -0.0814, -0.0327, 0.484),
            ("crazyflow", "crazyflow-mellinger", 10, 0.109, None, np.nan, np.nan, np.nan, np.nan),
            ("realistic", "pid", 25, 0.278, None, np.nan, np.nan, np.nan, np.nan),
            ("realistic", "mppi-analytical", 100, 0.853, "pid", 0.57, 0.47, 0.69, 3.1),
            ("realistic", "mppi-identified", 0, 0.0578, "pid", -0.22, -0.29, -0.15, 0.21)]
    lagged = pd.DataFrame(rows, columns=["physics", "row", "crashes", "pos_err_mean", "paired_with", "diff_m",
                                         "diff_lo_m", "diff_hi_m", "ratio"]).assign(
        n_episodes=100, pos_err_ci_lo=0.0, pos_err_ci_hi=1.0, du_mean=1.0)
    table = findings.lag_survival_table(lagged)
    assert list(table["paired with"])[:4] == ["", "crazyflow's own Mellinger", "crazyflow's own Mellinger", ""]
    assert list(table["its 95 % CI"])[2] == "[-0.0814, -0.0327]" and list(table["its 95 % CI"])[0] == "—"
    text = findings.lag_survival_conclusion(lagged)
    assert "on `crazyflow` the nominal model crashes 100 of 100 episodes, the identified one 0 (0.0527 m)" in text
    assert "against crazyflow's own Mellinger 0.484× its error, paired -0.0561 m [-0.0814, -0.0327]" in text
    assert text.count("paired") == 1  # the PID pairing of realistic is the table's, not the sentence's
    unpaired = lagged.drop(columns=["paired_with", "diff_m", "diff_lo_m", "diff_hi_m", "ratio"])  # an older run's file
    assert "MPPI − it (m)" not in findings.lag_survival_table(unpaired)
    assert "against" not in findings.lag_survival_conclusion(unpaired)
