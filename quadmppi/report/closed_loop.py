"""Figures, tables and conclusions of the closed-loop real-flight study (``results/closed_loop``, notebook 06)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure

FILES = ("calibration", "replay_metrics", "replay_check", "mppi_metrics", "mppi_paired", "smooth_metrics",
         "smooth_paired", "model_response", "trace")
SERIES_STYLE = {"real": ("k", "real Crazyflie"), "firmware-pid": ("C0", "firmware PID, nanobench"),
                "mppi-analytical": ("C2", "MPPI · analytical, nanobench"),
                "mppi-calibrated": ("C1", "MPPI · calibrated analytical, nanobench"),
                "mppi-real-fitted": ("C4", "MPPI · physics fitted on real flights, nanobench"),
                "mppi-real-residual": ("C3", "MPPI · residual learned on real flights, nanobench"),
                "mppi-sim-residual": ("C5", "MPPI · residual trained on nanobench's flights, nanobench")}
MODEL_LABELS = {"mppi-analytical": "analytical (nominal CF2X)", "mppi-calibrated": "analytical (calibrated)",
                "mppi-real-fitted": "physics fitted on the real flights", "mppi-real-residual":
                "fitted physics + residual learned on the real flights",
                "mppi-sim-residual": "residual trained on nanobench's simulated flights"}
"""MPPI's model in each row, in the report's words."""
SHOWN_PARAMETERS = ("kf_factor", "speed_exponent", "r_internal_ohm", "dvoc_dq_v_per_c", "drag_factor", "tau_s",
                    "gyro_noise_scale", "gust_sigma_mps", "inertia_factor", "open_loop_delay_s",
                    "open_loop_inertia_x_factor")


def load_closed_loop(results_dir: str | Path) -> dict[str, pd.DataFrame] | None:
    """The study's tables, or None where the stage did not write them."""
    out = Path(results_dir) / "closed_loop"
    if not all((out / f"{name}.csv").exists() for name in FILES):
        return None
    return {name: pd.read_csv(out / f"{name}.csv") for name in FILES}


def trace_figure(trace: pd.DataFrame) -> Figure:
    """One held-out flight seen from above and its height: the setpoint, the real flight and the simulated ones."""
    import matplotlib.pyplot as plt

    fig, (top, side) = plt.subplots(1, 2, figsize=(10, 4.8), gridspec_kw={"width_ratios": [1.1, 1.6]})
    first = trace[trace.series == trace.series.iloc[0]]
    top.plot(first.sp_x, first.sp_y, color="0.6", lw=3, alpha=0.5, label="setpoint stream")
    side.plot(first.t, first.sp_x, color="0.6", lw=3, alpha=0.5, label="setpoint x")
    for name, part in trace.groupby("series", sort=False):
        color, label = SERIES_STYLE.get(name, ("C3", name))
        top.plot(part.x, part.y, color=color, lw=1.2, label=label)
        side.plot(part.t, part.x, color=color, lw=1.2)
    top.set(xlabel="x (m)", ylabel="y (m)", aspect="equal", title=str(trace.flight.iloc[0]))
    side.set(xlabel="time in the window (s)", ylabel="x (m)", title="x against time: the firmware's lag")
    handles, labels = top.get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=3, frameon=False)  # below both panels
    fig.tight_layout(rect=(0.0, 0.13, 1.0, 1.0))
    return fig


def check_table(check: pd.DataFrame, worlds: tuple[str, ...] = ("nanobench", "realistic"),
                split: str = "test") -> pd.DataFrame:
    """The replay check of ``worlds`` on one split, one row per world and family, in the report's words."""
    c = check[check.world.isin(worlds) & (check.split == split)]
    return pd.DataFrame({
        "world · family": [f"{w} · {f}" for w, f in zip(c.world, c.family, strict=True)],
        "flights": c.flights, "crashes": c.crashes,
        "error real / sim (m)": [f"{a:.3f} / {b:.3f}" for a, b in zip(c.real_error_m, c.sim_error_m, strict=True)],
        "error ratio": c.error_ratio.round(2),
        "lag real / sim (s)": [f"{a:.2f} / {b:.2f}" for a, b in zip(c.real_lag_s, c.sim_lag_s, strict=True)],
        "aligned ratio": c.aligned_ratio.round(2), "|Δu| ratio": c.du_ratio.round(2),
        "passed": ["yes" if p else "no" for p in c.passed]})


def mppi_table(paired: pd.DataFrame, metrics: pd.DataFrame, lead: tuple[str, str] | None = None) -> pd.DataFrame:
    """Every controller on the held-out streams: error, crashes, |Δu|, the paired difference to the firmware PID.

    ``lead`` (column, value): a first column that tells the rows from another table's (e.g. the reference flown).
    """
    test = metrics[metrics.split == "test"]
    rows = []
    for name, part in test.groupby("controller", sort=False):
        p = paired[paired.controller == name]
        rows.append({"controller": {"real firmware": "real Crazyflie (measured)",
                                    "firmware-pid": "firmware PID (simulated)",
                                    **{k: f"MPPI · {v}" for k, v in MODEL_LABELS.items()}}.get(name, name),
                     "flights": len(part), "crashes": int(part.crashed.sum()),
                     "mean error (m)": (round(float(part.error_m[~part.crashed.astype(bool)].mean()), 3)
                                        if (~part.crashed.astype(bool)).any() else "—"),
                     "mean |Δu| (RPM/step)": round(float(part.du_rpm.mean()), 1),
                     "÷ firmware PID": f"{p.ratio.iloc[0]:.2f}" if len(p) and pd.notna(p.ratio.iloc[0]) else "—",
                     "paired difference (m, 95 %)": (f"{p.diff_m.iloc[0]:+.3f} [{p.diff_lo_m.iloc[0]:+.3f}, "
                                                     f"{p.diff_hi_m.iloc[0]:+.3f}]")
                     if len(p) and pd.notna(p.diff_m.iloc[0]) else "—"})
    table = pd.DataFrame(rows)
    if lead is not None:
        table.insert(0, *lead)
    return table


def smooth_table(paired: pd.DataFrame, metrics: pd.DataFrame) -> pd.DataFrame:
    """:func:`mppi_table` of the rows on the smooth curves behind the held-out streams, led by the reference flown."""
    return mppi_table(paired, metrics, ("reference", "smooth curve"))


def smooth_summary(smooth: pd.DataFrame, smooth_metrics: pd.DataFrame, logged_metrics: pd.DataFrame) -> str:
    """One sentence: each model's ratio to the firmware PID on the smooth curves, and on the same flights' streams.

    ``smooth`` holds the paired rows on the curves, ``smooth_metrics`` their flights, ``logged_metrics`` every
    held-out flight on its logged stream (the ratio there: of the means over the flights neither crashed).
    """
    if not len(smooth):
        return "No held-out flight samples a smooth curve in this build."
    flights = set(smooth_metrics.flight)
    logged = logged_metrics[logged_metrics.flight.isin(flights) & (logged_metrics.split == "test")]
    pid = logged[logged.controller == "firmware-pid"].set_index("flight").error_m
    parts = []
    for r in smooth.itertuples():
        label = MODEL_LABELS.get(r.controller, r.controller)
        ratio = f"{r.ratio:.2f}×" if pd.notna(r.ratio) else "no flight without a crash"
        m = logged[logged.controller == r.controller].set_index("flight")
        flown = m.index[~m.crashed.astype(bool)]
        was = f"; {m.error_m[flown].mean() / pid[flown].mean():.2f}× on their logged streams" if len(flown) else ""
        parts.append(f"{label} {ratio} ({r.crashes} of {r.flights} crashed{was})")
    return "Against the firmware PID flying the same curves: " + "; ".join(parts) + "."


def calibration_table(calibration: pd.DataFrame) -> pd.DataFrame:
    """The calibrated parameters the report shows, with their intervals and the registry's value."""
    c = calibration.set_index("parameter").loc[[p for p in SHOWN_PARAMETERS if p in set(calibration.parameter)]]
    return pd.DataFrame({"parameter": list(c.index), "value": [f"{v:.3g}" for v in c.value],
                         "95 % interval": [f"[{lo:.3g}, {hi:.3g}]" if pd.notna(lo) else "—"
                                           for lo, hi in zip(c.ci_lo, c.ci_hi, strict=True)],
                         "unit": list(c.unit)})


def conclusion(check: pd.DataFrame, paired: pd.DataFrame) -> str:
    """One paragraph: the replay check on the held-out families, the literature world, MPPI's ratio."""
    pid = check[check.controller == "pid"] if "controller" in check else check
    test = pid[(pid.world == "nanobench") & (pid.split == "test")]
    lit = pid[(pid.world == "realistic") & (pid.split == "test")]
    passed = [f for f, ok in zip(test.family, test.passed, strict=True) if ok]
    text = (f"The calibrated world passes the replay check on {len(passed)} of {len(test)} held-out families"
            + (f" ({', '.join(passed)})" if passed else "") + "; ")
    crashes = int(lit.crashes.sum())
    text += (f"the literature `realistic` world crashes the same firmware PID on {crashes} of {int(lit.flights.sum())} "
             "held-out flights and multiplies its |Δu| by "
             f"{lit.du_ratio.min():.0f}–{lit.du_ratio.max():.0f}: it is harsher than a real Crazyflie. ")
    mell = check[(check.controller == "mellinger") & (check.world == "nanobench")] if "controller" in check \
        else check[:0]
    for r in mell.itertuples():
        flights = f"{r.flights} held-out flight" + ("" if r.flights == 1 else "s")
        text += (f"The firmware's Mellinger controller, replayed on the {flights} it flew, "
                 f"{'passes' if r.passed else 'does not pass'} the same check (error ratio {r.error_ratio:.2f}, "
                 f"lag {r.real_lag_s:.2f} s real against {r.sim_lag_s:.2f} s, |Δu| ratio {r.du_ratio:.2f}). ")
    flew = paired[paired.crashes == 0] if (paired.crashes == 0).any() else paired[paired.ratio.notna()]
    if len(flew):
        best = flew.loc[flew.ratio.idxmin()]
        text += (f"MPPI · {MODEL_LABELS.get(best.controller, best.controller)} tracks the held-out setpoint streams at "
                 f"{best.ratio:.2f}× the simulated firmware PID's mean error with {int(best.crashes)} crashes in "
                 f"{int(best.flights)} flights.")
    return text


def mppi_summary(paired: pd.DataFrame) -> str:
    """One sentence on the MPPI rows: each model's ratio to the firmware PID and its crashes."""
    parts = []
    for r in paired.itertuples():
        label = MODEL_LABELS.get(r.controller, r.controller)
        ratio = f"{r.ratio:.2f}×" if pd.notna(r.ratio) else "no flight without a crash"
        parts.append(f"{label} {ratio} ({r.crashes} of {r.flights} crashed)")
    return "Against the firmware PID's error: " + "; ".join(parts) + "." if parts else ""


def real_model_conclusion(paired: pd.DataFrame, response: pd.DataFrame) -> str:
    """What the models learned on the real flights did as MPPI's model, and the command response behind it."""
    rows = paired.set_index("controller")
    parts = []
    for name in ("mppi-real-fitted", "mppi-real-residual"):
        if name not in rows.index:
            continue
        r = rows.loc[name]
        flown = (f"{r.ratio:.2f}× the firmware PID's error over the {int(r.n_paired)} flights it flew"
                 if pd.notna(r.ratio) else "no flight without a crash")
        parts.append(f"with the {MODEL_LABELS[name]} MPPI crashes {int(r.crashes)} of {int(r.flights)} held-out "
                     f"flights ({flown})")
    if not parts:
        return ""
    ratio = {}  # the largest share, over roll, pitch and yaw, of MPPI's calibrated model's response to a command
    wide = response[response.axis.isin(["roll", "pitch", "yaw"])].pivot(index="model", columns="axis",
                                                                          values="response")
    text = "; ".join(parts)
    text = text[0].upper() + text[1:] + ". "
    if "mppi-calibrated" in wide.index:
        ref = wide.loc["mppi-calibrated"]
        ratio = {m: float((wide.loc[m].abs() / ref.abs()).max()) for m in ("mppi-real-fitted", "mppi-real-residual")
                 if m in wide.index}
    if len(ratio) == 2:
        text += (f"On every axis these models predict at most {ratio['mppi-real-fitted']:.2f}× (fitted physics) and "
                 f"{ratio['mppi-real-residual']:.2f}× (with the residual) of the body rate that MPPI's calibrated "
                 "analytical model predicts for the same command")
        flew_worse = all(rows.loc[m].crashes > 0 or rows.loc[m].ratio > 1 for m in ratio if m in rows.index)
        text += (": learned from flights whose commands the onboard rate loop chose from the state, they likely "
                 "barely know what a command does, and MPPI chooses its commands by their predicted effect."
                 if max(ratio.values()) < 0.5 and flew_worse else ".")
    return text


def response_table(response: pd.DataFrame) -> pd.DataFrame:
    """Each model's predicted response to a held roll, pitch, yaw and thrust command, as rows per model."""
    wide = response.pivot(index="model", columns="axis", values="response")
    wide = wide.loc[[m for m in MODEL_LABELS if m in wide.index]]
    ref = response.iloc[0]
    out = pd.DataFrame({"MPPI's model": [MODEL_LABELS[m] for m in wide.index]})
    for axis, unit in (("roll", "rad/s"), ("pitch", "rad/s"), ("yaw", "rad/s"), ("thrust", "m/s")):
        out[f"{axis} ({unit})"] = [f"{v:.3f}" for v in wide[axis]]
    out.attrs["caption"] = (f"{ref.delta_rpm:.0f} RPM on each axis's motor pattern, held {ref.seconds:.2f} s from "
                            "hover: the body rate (thrust: the vertical velocity) gained over hovering.")
    return out
