"""The report's figures (report/figures.py), inspected as matplotlib Figure objects (Agg backend)."""

import re

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402
from matplotlib.colors import to_rgba  # noqa: E402

from quadmppi.core.errors import ConfigError  # noqa: E402
from quadmppi.report import figures, summary_figures  # noqa: E402

UNIT = re.compile(r"\((m|mm|rad|s|RPM|m/s|rad/s|dimensionless)\)$")


@pytest.fixture(autouse=True)
def _close():
    yield
    plt.close("all")


def trace(offset=(0.0, 0.0), T=4.0, wobble=0.0, duration=3.5):
    """A hand-made figure-8 trace: the reference, the flight offset by ``offset`` (m), identity attitude."""
    t = np.arange(0.0, T, 1 / 48)
    ref = np.zeros((len(t), 12))
    ref[:, 0], ref[:, 1], ref[:, 2] = np.sin(t), np.sin(2 * t) / 2, 1.0
    states = np.zeros((len(t), 13))
    states[:, :3] = ref[:, :3]
    states[:, 0] += offset[0] + wobble * np.sin(7 * t)
    states[:, 1] += offset[1]
    states[:, 6] = 1.0  # quaternion (x, y, z, w)
    rpm = 14468 + 100 * np.sin(np.arange(len(t) - 1))[:, None] * np.ones(4)
    return {"t": t, "states": states, "ref": ref, "rpm": rpm, "duration": duration}


def series_lines(ax, names):
    return {ln.get_label(): ln for ln in ax.get_lines() if ln.get_label() in names}


# -- figure8_comparison -------------------------------------------------------------------------
def test_figure8_presets_of_one_model_have_distinct_styles_and_a_full_legend():
    names = ["controlled", "aggressive", "hand-tuned"]  # preset_traces names the series by preset
    traces = {n: trace((0.01 * i, 0.02 * i)) for i, n in enumerate(names)}
    fig = figures.figure8_comparison(traces, "explicit: Q presets")
    xy = fig.axes[0]
    lines = series_lines(xy, names)
    assert set(lines) == set(names)
    styles = [(to_rgba(ln.get_color()), ln.get_linestyle()) for ln in lines.values()]
    assert len({c for c, _ in styles}) == len(names)  # pairwise distinct colours ...
    assert len({ls for _, ls in styles}) == len(names)  # ... and line styles
    assert {t.get_text() for t in xy.get_legend().get_texts()} >= set(names)
    for ax in fig.axes[1:]:  # the roll/pitch/yaw panels use the same style per series
        drawn = [ln for ln in ax.get_lines() if to_rgba(ln.get_color()) != to_rgba("k")]
        assert [(to_rgba(ln.get_color()), ln.get_linestyle()) for ln in drawn] == styles
    assert not [t for t in xy.texts if "coincide" in t.get_text()]  # 10 mm apart: no note


def test_figure8_models_keep_their_colours():
    names = ["analytical", "mlp-paper", "mlp-residual", "oracle"]
    fig = figures.figure8_comparison({n: trace((0.01 * i, 0)) for i, n in enumerate(names)}, "explicit")
    lines = series_lines(fig.axes[0], names)
    for n in names:
        assert to_rgba(lines[n].get_color()) == to_rgba(figures.COLORS[n])
    assert len({ln.get_linestyle() for ln in lines.values()}) == 4


def test_a_model_has_one_colour_and_line_style_in_every_figure():
    """The report's one palette: a model's style does not depend on which other series share its figure."""
    alone = figures.series_styles(["mlp-residual"])
    crowded = figures.series_styles(["analytical", "pid", "oracle", "mlp-paper", "mlp-residual"])
    assert alone["mlp-residual"] == crowded["mlp-residual"] == (figures.COLORS["mlp-residual"],
                                                                 figures.MODEL_LINESTYLES["mlp-residual"])
    assert len({c for c, _ in crowded.values()}) == 5  # five models, five colours


def test_figure8_notes_coinciding_series_and_chatter():
    traces = {"analytical": trace(), "mlp-residual": trace(), "mlp-paper": trace((0.05, 0.0))}
    traces["mlp-residual"]["states"] = traces["mlp-residual"]["states"].copy()
    traces["mlp-residual"]["states"][:, 1] += 3e-4  # 0.3 mm apart at every sample
    fig = figures.figure8_comparison(traces, "explicit")
    notes = [t.get_text().replace("\n", " ") for t in fig.axes[0].texts]
    assert notes == ["analytical and mlp-residual coincide (max distance 0.3 mm)"]
    assert figures.coinciding_series(traces) == [("analytical", "mlp-residual", pytest.approx(3e-4))]
    chatter = [t.get_text() for t in fig.axes[1].get_legend().get_texts()]
    u = figures.mean_abs_delta_u(traces["analytical"])
    assert chatter[0] == f"analytical: mean |Δu| {u:.3g} RPM/step"
    for ax in fig.axes:
        assert UNIT.search(ax.get_xlabel()) and UNIT.search(ax.get_ylabel())


def test_coinciding_series_other_sample_times():
    a, b = trace(), trace(T=3.0)
    b["t"] = b["t"] + 1e-3  # other sample times: b is interpolated onto a's
    b["states"][:, :3] = np.stack([np.interp(b["t"], a["t"], a["states"][:, k]) for k in range(3)], axis=1)
    assert figures.coinciding_series({"a": a, "b": b}) == [("a", "b", pytest.approx(0.0, abs=1e-4))]
    far = trace((0.002, 0.0))
    assert figures.coinciding_series({"a": a, "far": far}) == []


# -- error_over_time and chatter ----------------------------------------------------------------
def test_error_over_time_in_mm_and_m():
    traces = {"analytical": trace((0.003, 0.004)), "mlp-residual": trace((0.0, 0.002))}
    fig = figures.error_over_time(traces, "explicit")
    ax = fig.axes[0]
    assert ax.get_ylabel() == "‖p − p_d‖ (mm)" and ax.get_xlabel() == "t (s)"
    lines = {ln.get_label().split(" (")[0]: ln for ln in ax.get_lines()}
    np.testing.assert_allclose(lines["analytical"].get_ydata(), 5.0)  # 3-4-5 mm
    np.testing.assert_allclose(lines["mlp-residual"].get_ydata(), 2.0)
    assert "analytical (mean 5 mm)" in [t.get_text() for t in ax.get_legend().get_texts()]
    assert "reference ends" in [ln.get_label() for ln in ax.get_lines()]
    assert ax.get_ylim()[0] == 0
    big = figures.error_over_time({"pid": trace((0.3, 0.4))}, "explicit")
    assert big.axes[0].get_ylabel() == "‖p − p_d‖ (m)"
    np.testing.assert_allclose(big.axes[0].get_lines()[0].get_ydata(), 0.5)


def test_mean_abs_delta_u_hand_computed():
    rpm = np.array([[0, 0, 0, 0], [10, 10, 10, 10], [0, 20, 0, 20]], float)
    # steps: |Δ| = 10, 10, 10, 10 then 10, 10, 10, 10: mean 10 RPM per step and motor
    assert figures.mean_abs_delta_u({"rpm": rpm}) == 10.0
    assert figures.mean_abs_delta_u(np.array([[1.0, 2.0, 3.0, 4.0], [2.0, 2.0, 1.0, 4.0]])) == 0.75
    assert figures.mean_abs_delta_u(np.full((5, 4), 14468.0)) == 0.0
    assert np.isnan(figures.mean_abs_delta_u(rpm[:1]))


# -- error_distributions ------------------------------------------------------------------------
def episodes():
    rng = np.random.default_rng(0)
    rows = []
    setups = [("pid", "none", "none"), ("mppi", "analytical", "controlled"), ("mppi", "mlp-residual", "controlled"),
              ("mppi", "analytical", "aggressive"), ("mppi", "mlp-paper", "controlled")]
    for k, (c, m, q) in enumerate(setups):
        for e in range(30):
            pe = rng.exponential(0.05 * (k + 1))  # skewed, near 0: mean − std < 0
            rows.append({"physics": "explicit", "controller": c, "model": m, "q_preset": q, "episode": e,
                         "pos_err": 0.0 if e == 0 else pe, "rot_err": rng.exponential(0.02), "crashed": e == 5})
    return pd.DataFrame(rows)


def test_error_distributions_readable_and_non_negative():
    df = episodes()
    fig = figures.error_distributions(pd.concat([df, df.assign(physics="pybullet")]), "explicit")
    assert len(fig.axes) == 2
    fig.canvas.draw()
    labels = fig.axes[1].get_xticklabels()
    assert [t.get_text() for t in labels] == ["PID", "analytical\ncontrolled", "mlp-residual\ncontrolled",
                                              "analytical\naggressive", "mlp-paper\ncontrolled"]
    for ax in fig.axes:
        for t in ax.get_xticklabels():
            assert t.get_rotation() == 0 and t.get_fontsize() >= 8
        for ln in ax.get_lines():  # whiskers, caps, medians, means
            y = np.asarray(ln.get_ydata(), float)
            assert np.all(y[np.isfinite(y)] >= 0)
        for p in ax.patches:  # the boxes
            assert p.get_path().vertices[:, 1].min() >= 0
        for coll in ax.collections:  # the per-episode points
            assert coll.get_offsets()[:, 1].min() >= 0
        assert ax.get_ylim()[0] >= 0
        assert UNIT.search(ax.get_ylabel())
    # every episode is drawn (plus the crashed one marked again)
    pts = sum(len(c.get_offsets()) for c in fig.axes[0].collections)
    assert pts == len(df) + df.groupby(["model", "q_preset"]).crashed.any().sum()
    with pytest.raises(ConfigError, match="physics='nope'"):
        figures.error_distributions(df, "nope")


def test_bar_errors_is_gone():
    assert not hasattr(figures, "bar_errors")  # replaced by error_distributions


# -- loss_curves --------------------------------------------------------------------------------
def visible_ytick_texts(ax):
    lo, hi = sorted(ax.get_ylim())
    out = []
    for minor in (False, True):
        locs = ax.get_yticks(minor=minor)
        texts = [t.get_text() for t in ax.get_yticklabels(minor=minor)]
        out += [s for v, s in zip(locs, texts, strict=True) if lo <= v <= hi and s]
    return out


def history(train, val):
    n = len(train)
    return pd.DataFrame({"phase": ["one-step"] * n + ["rollout"] * n, "epoch": list(range(n)) * 2,
                         "train_loss": list(train) * 2, "val_loss": list(val) * 2})


@pytest.mark.parametrize("train, val, scale", [
    (np.full(7, 5.96047e-4), np.full(7, 5.96047e-4), "linear"),  # flat
    (np.full(7, 5.96047e-4), 5.96047e-4 * (1 + 1e-6 * np.arange(7)), "linear"),  # flat to 6 digits
    (np.linspace(2e-3, 1e-3, 7), np.linspace(2.2e-3, 1.2e-3, 7), "linear"),  # under a decade
    (np.geomspace(1e-1, 1e-4, 7), np.geomspace(2e-1, 3e-4, 7), "log"),  # three decades
    (np.zeros(7), np.zeros(7), "linear"),
])
def test_loss_curves_tick_labels_unique(train, val, scale):
    fig = figures.loss_curves(history(train, val), "explicit-mlp-residual")
    fig.canvas.draw()
    for ax in fig.axes:
        assert ax.get_yscale() == scale
        texts = visible_ytick_texts(ax)
        assert len(texts) >= 2
        assert len(texts) == len(set(texts)), texts
        lo, hi = ax.get_ylim()
        assert lo <= np.min(train) and np.max(val) <= hi
        assert UNIT.search(ax.get_ylabel())


# -- units on the other figures -----------------------------------------------------------------
def test_prediction_error_axis_units():
    pred = pd.DataFrame({"physics": "explicit", "model": ["mlp-residual"] * 3, "horizon_s": [0.1, 0.5, 1.0],
                         "pos_err_m": [1e-7, 1e-5, 1e-3], "att_err_rad": [1e-6, 1e-4, 1e-2]})
    fig = figures.prediction_error(pred, "explicit")
    for ax in fig.axes:
        assert UNIT.search(ax.get_xlabel()) and UNIT.search(ax.get_ylabel())


def test_error_vs_smoothness_draws_every_row_and_the_sweep():
    import pandas as pd

    from quadmppi.report.figures import error_vs_smoothness

    table = pd.DataFrame({"physics": ["explicit"] * 3, "model": ["none", "analytical", "mlp-residual"],
                          "q_preset": ["none", "controlled", "controlled"], "pos_err_mean": [0.04, 0.027, 0.026],
                          "du_mean": [150.0, 400.0, 380.0]})
    sweep = pd.DataFrame({"knob": ["K", "K", "T"], "value": [256, 512, 8], "pos_err_mean": [0.03, 0.027, 0.02],
                          "du_mean": [420.0, 400.0, 500.0]})
    fig = error_vs_smoothness(table, sweep)
    left, right = fig.axes[:2]
    assert sum(len(c.get_offsets()) for c in left.collections) == 3
    assert len(right.get_lines()) == 2  # one line per knob
    assert "RPM" in left.get_xlabel() and "(m)" in left.get_ylabel()
    fig2 = error_vs_smoothness(table.drop(columns="du_mean"), None)  # an old table: nothing to draw, no error
    assert not fig2.axes[0].collections


def test_benchmark_bars_one_panel_per_horizon_and_the_ratio_above_ours():
    rows = []
    for K, T in ((16, 4), (32, 5)):
        for impl, ms in (("quadmppi", 4.0), ("quadmppi-compiled", 1.0), ("pytorch_mppi", 5.0),
                         ("pytorch_mppi-compiled", 3.0)):
            rows.append({"impl": impl, "model": "analytical", "K": K, "T": T, "episodes": 1, "ms_per_step": ms,
                         "peer_over_ours": 3.0 if impl == "quadmppi-compiled" else np.nan})
    fig = summary_figures.benchmark_bars(pd.DataFrame(rows))
    assert len(fig.axes) == 2
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert texts == ["3.0×"]
    assert len(fig.axes[0].patches) == 4
    with pytest.raises(ConfigError, match=r"lacks the columns \['peer_over_ours'\]"):
        summary_figures.benchmark_bars(pd.DataFrame(rows).drop(columns="peer_over_ours"))


def test_prediction_error_draws_every_world_with_its_line_style():
    """Five worlds × two models: a line per pair, the world's style (a dash tuple for the family), one legend."""
    rows = [{"physics": ph, "model": m, "horizon_s": h, "pos_err_m": 0.01 * h, "att_err_rad": 0.02 * h, "n_episodes": 3}
            for ph in figures.WORLD_LINESTYLES for m in ("mlp-paper", "mlp-residual") for h in (0.1, 0.5, 1.0)]
    fig = figures.prediction_error(pd.DataFrame(rows))
    lines = [ln for ln in fig.axes[0].get_lines() if not ln.get_label().startswith("_")]
    assert len(lines) == 10 and len({ln.get_label() for ln in lines}) == 10
    assert fig.axes[1].get_legend() is not None and fig.axes[0].get_legend() is None  # outside, beside the data
