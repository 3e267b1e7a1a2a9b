"""The closed-loop section's tables and texts (quadmppi.report.closed_loop) on small hand-made results."""

from __future__ import annotations

import numpy as np
import pandas as pd

from quadmppi.report import closed_loop as report


def _paired(fitted_crashes: int = 4, fitted_ratio: float = 2.05) -> pd.DataFrame:
    rows = [{"controller": "mppi-analytical", "flights": 26, "crashes": 0, "n_paired": 26, "ratio": 0.26,
             "diff_m": -0.28, "diff_lo_m": -0.31, "diff_hi_m": -0.25},
            {"controller": "mppi-calibrated", "flights": 26, "crashes": 0, "n_paired": 26, "ratio": 0.52,
             "diff_m": -0.18, "diff_lo_m": -0.2, "diff_hi_m": -0.16},
            {"controller": "mppi-real-fitted", "flights": 26, "crashes": fitted_crashes,
             "n_paired": 26 - fitted_crashes, "ratio": fitted_ratio, "diff_m": 0.39, "diff_lo_m": 0.36,
             "diff_hi_m": 0.43},
            {"controller": "mppi-real-residual", "flights": 26, "crashes": 26, "n_paired": 0, "ratio": np.nan,
             "diff_m": np.nan, "diff_lo_m": np.nan, "diff_hi_m": np.nan}]
    return pd.DataFrame(rows)


def _response(learned_share: float) -> pd.DataFrame:
    rows = []
    for model, share in (("mppi-analytical", 1.3), ("mppi-calibrated", 1.0), ("mppi-real-fitted", learned_share),
                         ("mppi-real-residual", learned_share / 2)):
        for axis, ref in (("roll", 2.3), ("pitch", 2.3), ("yaw", 1.3), ("thrust", 0.04)):
            rows.append({"model": model, "axis": axis, "response": ref * share, "unit": "rad/s", "delta_rpm": 200.0,
                         "seconds": 0.21})
    return pd.DataFrame(rows)


def test_the_real_model_explanation_needs_weak_responses_and_worse_flights():
    weak = report.real_model_conclusion(_paired(), _response(0.07))
    assert "at most 0.07× (fitted physics) and 0.04× (with the residual)" in weak
    assert "barely know what a command does" in weak and "crashes 26 of 26" in weak
    normal = report.real_model_conclusion(_paired(), _response(0.9))
    assert "at most 0.90×" in normal and "barely know" not in normal
    assert report.real_model_conclusion(_paired()[:2], _response(0.07)) == ""  # no learned rows, no text


def test_the_mppi_table_shows_a_row_that_always_crashed_without_numbers():
    paired = _paired()
    metrics = pd.DataFrame([{"controller": c, "split": "test", "flight": f"f{i}", "crashed": c == "mppi-real-residual",
                             "error_m": 0.1 * (i + 1), "du_rpm": 50.0}
                            for c in paired.controller for i in range(3)])
    table = report.mppi_table(paired, metrics).set_index("controller")
    residual = table.loc["MPPI · fitted physics + residual learned on the real flights"]
    assert residual["mean error (m)"] == "—" and residual["÷ firmware PID"] == "—"
    assert table.loc["MPPI · analytical (nominal CF2X)", "mean error (m)"] == 0.2
    assert "no flight without a crash (26 of 26 crashed)" in report.mppi_summary(paired)


def test_the_conclusion_counts_the_pid_families_and_names_the_mellinger_flight():
    def row(world, family, controller, passed):
        return {"world": world, "family": family, "controller": controller, "split": "test", "flights": 1,
                "crashes": 0 if passed else 1, "passed": passed, "error_ratio": 0.97, "real_lag_s": 0.58,
                "sim_lag_s": 0.56, "du_ratio": 1.0}

    check = pd.DataFrame([row("nanobench", "helix", "pid", True), row("nanobench", "star", "pid", False),
                          row("realistic", "helix", "pid", False), row("realistic", "star", "pid", False),
                          row("nanobench", "helix (Mellinger)", "mellinger", True),
                          row("realistic", "helix (Mellinger)", "mellinger", False)])
    text = report.conclusion(check, _paired())
    assert "passes the replay check on 1 of 2 held-out families (helix)" in text
    assert "on 2 of 2 held-out flights" in text  # the literature world's PID flights only
    assert "replayed on the 1 held-out flight it flew, passes" in text
    assert "MPPI · analytical (nominal CF2X) tracks" in text  # the best row without a crash


def test_the_response_table_has_one_row_per_model_in_the_report_words():
    response = _response(0.07)
    table = report.response_table(response)
    assert list(table["MPPI's model"]) == [report.MODEL_LABELS[m] for m in dict.fromkeys(response.model)]
    assert list(table.columns[1:]) == ["roll (rad/s)", "pitch (rad/s)", "yaw (rad/s)", "thrust (m/s)"]
    assert "200 RPM" in table.attrs["caption"]


def test_the_trace_figure_names_every_series_once():
    t = np.linspace(0, 1, 5)
    parts = [pd.DataFrame({"series": s, "t": t, "x": t, "y": t, "z": 1.0, "sp_x": t, "sp_y": t, "sp_z": 1.0,
                           "flight": "B3_figure8_fast_rep1"}) for s in ("real", "firmware-pid", "mppi-analytical")]
    fig = report.trace_figure(pd.concat(parts, ignore_index=True))
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels == ["setpoint stream", "real Crazyflie", "firmware PID, nanobench", "MPPI · analytical, nanobench"]


def test_the_smooth_curves_table_and_sentence():
    paired = _paired()[:2]
    curves = [f"f{i}" for i in range(2)]
    smooth = pd.DataFrame([{"controller": c, "split": "test", "flight": f, "crashed": False, "error_m": e,
                            "du_rpm": 40.0}
                           for c, e in (("firmware-pid", 0.4), ("mppi-analytical", 0.04), ("mppi-calibrated", 0.08))
                           for f in curves])
    logged = pd.DataFrame([{"controller": c, "split": "test", "flight": f, "error_m": e, "du_rpm": 50.0,
                            "crashed": c == "mppi-calibrated" and f == "f0"}
                           for c, e in (("firmware-pid", 0.4), ("mppi-analytical", 0.1), ("mppi-calibrated", 0.2))
                           for f in [*curves, "star"]])
    logged.loc[logged.flight == "star", "error_m"] = 9.0  # another family: not in the curves' ratio
    table = report.smooth_table(paired.assign(ratio=[0.1, 0.2]), smooth)
    assert list(table.columns[:2]) == ["reference", "controller"] and set(table.reference) == {"smooth curve"}
    text = report.smooth_summary(paired.assign(ratio=[0.1, 0.2]), smooth, logged)
    assert "analytical (nominal CF2X) 0.10× (0 of 26 crashed; 0.25× on their logged streams)" in text
    assert "analytical (calibrated) 0.20× (0 of 26 crashed; 0.50× on their logged streams)" in text  # f1 only
    assert report.smooth_summary(paired[:0], smooth[:0], logged) == ("No held-out flight samples a smooth curve in "
                                                                     "this build.")
