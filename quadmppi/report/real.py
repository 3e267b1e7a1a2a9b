"""Figures and tables of the report's "Real flights" section (from ``results/real/*.csv``)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from quadmppi.core.errors import ConfigError
from quadmppi.real.openloop import NANOBENCH_TASK1_RMSE
from quadmppi.real.study import MODEL_ORDER

if TYPE_CHECKING:
    from types import ModuleType

    from matplotlib.figure import Figure

MODEL_COLORS = {"constant-velocity": "0.55", "nominal": "C0", "fitted-physics": "C1", "mlp-paper": "C3",
                "residual": "C2", "measured": "k", "setpoint": "C4"}
"""Colour of each real-flight model and of the measured / desired traces."""
REAL_FILES = ("split", "fitted_params", "prediction_error", "vertical_acc_rmse", "replay", "targets")


def load_real_results(results_dir: str | Path) -> dict[str, pd.DataFrame]:
    """The study's CSVs under ``<results_dir>/real/`` by name; a missing one raises ConfigError naming it."""
    out = {}
    for name in REAL_FILES:
        p = Path(results_dir) / "real" / f"{name}.csv"
        if not p.exists():
            raise ConfigError(f"{p} is missing: run notebook 05_real_flights (make report builds it)")
        out[name] = pd.read_csv(p)
    return out


def _plt() -> ModuleType:
    import matplotlib

    matplotlib.rcParams.update({"figure.dpi": 90})
    import matplotlib.pyplot as plt

    return plt


def error_vs_horizon(errors: pd.DataFrame, family: str = "all") -> Figure:
    """Position, velocity and attitude error (mean, 25–75 % band) vs horizon per model, for one test family."""
    plt = _plt()
    d = errors[errors["family"] == family]
    if d.empty:
        raise ConfigError(f"family={family!r} not in the errors; present: {sorted(errors['family'].unique())}")
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for ax, (col, label) in zip(axes, (("pos_err_m", "position error (m)"), ("vel_err_m_s", "velocity error (m/s)"),
                                       ("att_err_rad", "attitude error (rad)")), strict=True):
        for m in [m for m in MODEL_ORDER if m in set(d["model"])]:
            s = d[d["model"] == m].sort_values("horizon_s")
            c = MODEL_COLORS.get(m)
            ax.plot(s["horizon_s"], s[f"{col}_mean"], "o-", color=c, label=m, ms=3)
            ax.fill_between(s["horizon_s"], s[f"{col}_q25"], s[f"{col}_q75"], color=c, alpha=0.15)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("horizon (s)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Open-loop prediction error on unseen flights ({family}); line: mean, band: 25–75 % of windows")
    fig.tight_layout()
    return fig


def error_by_family(errors: pd.DataFrame, horizon_s: float = 0.5) -> Figure:
    """Mean position error at one horizon per model and test family (bars, with the std over windows)."""
    plt = _plt()
    d = errors[np.isclose(errors["horizon_s"], horizon_s)]
    fams = [f for f in d["family"].unique()]
    models = [m for m in MODEL_ORDER if m in set(d["model"])]
    fig, ax = plt.subplots(figsize=(8, 3.6))
    w = 0.8 / len(models)
    for i, m in enumerate(models):
        s = d[d["model"] == m].set_index("family").reindex(fams)
        ax.bar(np.arange(len(fams)) + i * w, s["pos_err_m_mean"], w, yerr=s["pos_err_m_std"], capsize=2,
               color=MODEL_COLORS.get(m), label=m)
    ax.set_xticks(np.arange(len(fams)) + 0.4 - w / 2, fams)
    ax.set_yscale("log")
    ax.set_ylabel(f"position error at {horizon_s:g} s (m)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return fig


def replay_figure(replay: pd.DataFrame) -> Figure:
    """A test flight replayed open loop in 1 s segments: x–y path and z over time, desired vs measured vs models."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(13, 4.2), gridspec_kw={"width_ratios": [1, 1.6]})
    sources = ["setpoint", "measured", *[m for m in MODEL_ORDER if m in set(replay["source"]) and m != "nominal"]]
    for src in sources:
        d = replay[replay["source"] == src]
        c, lw = MODEL_COLORS.get(src), 2.0 if src == "measured" else 1.0
        ls = "--" if src == "setpoint" else "-"
        for k, (_, seg) in enumerate(d.groupby("segment")):
            lab = src if k == 0 else None
            a1.plot(seg["x"], seg["y"], color=c, lw=lw, ls=ls, label=lab, zorder=3 if src == "setpoint" else 2)
            a2.plot(seg["t"], seg["z"], color=c, lw=lw, ls=ls, label=lab, zorder=3 if src == "setpoint" else 2)
    a1.set_aspect("equal", "datalim")
    a1.set_xlabel("x (m)")
    a1.set_ylabel("y (m)")
    a2.set_xlabel("t (s)")
    a2.set_ylabel("z (m)")
    a1.legend(fontsize=8)
    name = replay["flight"].iloc[0] if "flight" in replay else ""
    fig.suptitle(f"{name}: open loop on the recorded PWM, restarted from the measured state every 1 s\n"
                 "(nominal omitted: it leaves the frame)", fontsize=10)
    fig.tight_layout()
    return fig


def fitted_params_table(params: pd.DataFrame) -> pd.DataFrame:
    """The fitted parameters with their 95 % intervals, formatted for the page."""
    d = params.copy()
    d["95 % interval"] = [f"[{lo:.4g}, {hi:.4g}]" for lo, hi in zip(d["ci_lo"], d["ci_hi"], strict=True)]
    return d[["parameter", "value", "95 % interval", "unit"]].assign(value=d["value"].map(lambda v: f"{v:.4g}"))


def vertical_table(vertical: pd.DataFrame) -> pd.DataFrame:
    """Our one-step vertical-acceleration RMSE (overall) beside NanoBench's published task-1 baselines."""
    ours = vertical[vertical["vbat_bin"] == "all"][["model", "rmse_m_s2"]].assign(source="quadmppi (test families)")
    theirs = pd.DataFrame([{"model": k, "rmse_m_s2": v, "source": "NanoBench task 1 (published)"}
                           for k, v in NANOBENCH_TASK1_RMSE.items()])
    return pd.concat([ours, theirs], ignore_index=True)


def fitted_params_figure(params: pd.DataFrame) -> Figure:
    """Each fitted parameter with its 95 % bootstrap interval (one small panel per parameter)."""
    plt = _plt()
    d = params.reset_index(drop=True)
    n = len(d)
    cols = 5
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(13, 1.9 * rows))
    for ax, (_, r) in zip(axes.ravel(), d.iterrows(), strict=False):
        ax.errorbar([0], [r["value"]], yerr=[[r["value"] - r["ci_lo"]], [r["ci_hi"] - r["value"]]], fmt="o",
                    color="C1", capsize=4)
        ax.set_title(f"{r['parameter']} ({r['unit']})", fontsize=8)
        ax.set_xticks([])
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.suptitle("Fitted physics: least-squares value and 95 % interval over flight bootstraps")
    fig.tight_layout()
    return fig
