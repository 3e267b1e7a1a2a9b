"""Summary figures of the report: every world's errors, generalisation per family, the search, the benchmark.

The flight-level figures (figure-8s, error over time, distributions, animations) are in :mod:`quadmppi.report.figures`;
both use its one palette (``COLORS``, ``MODEL_LINESTYLES``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from quadmppi.core.errors import ConfigError
from quadmppi.report.figures import COLORS, _plt

if TYPE_CHECKING:  # matplotlib is imported lazily (``_plt``), at first use

    from matplotlib.figure import Figure

def generalisation_bars(families: pd.DataFrame, physics: str) -> Figure:
    """Mean position error per shape family and start of every setup of one physics (log scale, ✕: crashes).

    From ``results/gen_families.csv``: one group of bars per (family, start), one bar per setup.
    """
    d = families[families["physics"] == physics]
    if d.empty:
        raise ConfigError(f"no generalisation rows for physics={physics!r}; the frame has "
                          f"{sorted(families['physics'].unique())}")
    plt = _plt()
    groups = list(dict.fromkeys(zip(d["task"], d["start"], strict=True)))
    setups = list(dict.fromkeys(d["model"]))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(groups) + 2), 3.6))
    w = 0.8 / len(setups)
    for j, m in enumerate(setups):
        rows = d[d["model"] == m].set_index(["task", "start"])
        x = np.arange(len(groups)) + (j - (len(setups) - 1) / 2) * w
        y = [rows.loc[g, "pos_err_mean"] if g in rows.index else np.nan for g in groups]
        ax.bar(x, y, w, color=COLORS.get(m, "0.5"), label="PID" if m == "none" else f"MPPI-{m}")
        crash = [rows.loc[g, "crash_rate"] if g in rows.index else 0.0 for g in groups]
        for xi, yi, c in zip(x, y, crash, strict=True):
            if c > 0 and np.isfinite(yi):
                ax.text(xi, yi, f"✕{c:.0%}", ha="center", va="bottom", fontsize=7, color="C3")
    ax.set_xticks(np.arange(len(groups)), [f"{t}\n{s}" for t, s in groups], fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("mean position error (m)")
    ax.set_title(f"{physics}: generalisation set (shapes and speeds never in the data; ✕: crash rate)", fontsize=9)
    ax.legend(fontsize=8, ncol=len(setups))
    fig.tight_layout()
    return fig


def search_pareto(trials: pd.DataFrame, title: str = "") -> Figure:
    """A search's trials: objective vs ms per MPPI step, the Pareto front (lower error at no more ms) joined.

    ``trials``: ``report.tables.search_trials``. Trials ASHA stopped early are hollow (their objective is
    over fewer episodes); over-budget trials are left out; the hand-tuned trial (column ``hand``) is a black star.
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.6, 3.6))
    d = trials[~trials.over_budget & trials.objective.notna() & trials.ms_per_step.notna()]
    full, early = d[~d.stopped_early], d[d.stopped_early]
    ax.scatter(early.ms_per_step, early.objective, s=26, facecolors="none", edgecolors="0.5",
               label=f"stopped early by ASHA ({len(early)})")
    sc = ax.scatter(full.ms_per_step, full.objective, s=30, c=np.log2(full.K.astype(float)), cmap="viridis",
                    label=f"flew every episode ({len(full)})")
    if len(full):
        order = full.sort_values(["ms_per_step", "objective"])
        front = order[order.objective <= order.objective.cummin()]
        ax.step(front.ms_per_step, front.objective, where="post", color="C3", lw=1.2, label="Pareto front")
        best = full.loc[full.objective.idxmin()]
        ax.scatter([best.ms_per_step], [best.objective], s=120, marker="*", color="C3", zorder=4,
                   label=f"best: K {int(best.K)}, T {int(best['T'])}")
        cb = fig.colorbar(sc, ax=ax, pad=0.01)
        cb.set_label("log2 K")
    hand = d[d["hand"]] if "hand" in d else d.iloc[:0]
    if len(hand):
        ax.scatter(hand.ms_per_step, hand.objective, s=120, marker="*", color="k", zorder=5, label="hand-tuned")
    if len(d) and d.objective.max() / max(d.objective.min(), 1e-12) > 10:
        ax.set_yscale("log")
    ax.set(xlabel="ms per MPPI step (one thread, batch of a trial's chunk)",
           ylabel="objective: pos (m) + w · rot (rad)", title=title)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


BENCH_IMPLS = ("quadmppi", "quadmppi-compiled", "pytorch_mppi", "pytorch_mppi-compiled")
"""The benchmark's implementations, in the order of their bars."""


def benchmark_bars(bench: pd.DataFrame) -> Figure:
    """Milliseconds per MPPI step of each implementation: a panel per (K, T), bars per (model, E), log scale.

    From ``experiments/recorded/bench_mppi.csv`` (``bench.mppi``). Above our compiled bar: the ratio against the
    faster pytorch_mppi of the same row (``peer_over_ours``); rows not timed (too slow) have no bar.
    """
    missing = {"impl", "model", "K", "T", "episodes", "ms_per_step", "peer_over_ours"} - set(bench.columns)
    if missing:
        raise ConfigError(f"the benchmark table lacks the columns {sorted(missing)}")
    plt = _plt()
    kts = list(dict.fromkeys(zip(bench["K"], bench["T"], strict=True)))
    fig, axes = plt.subplots(1, len(kts), figsize=(6.4 * len(kts), 3.8), squeeze=False)
    impls = [i for i in BENCH_IMPLS if i in set(bench.impl)]
    colors = {"quadmppi": "#9ecae1", "quadmppi-compiled": "C0", "pytorch_mppi": "#fdae6b",
              "pytorch_mppi-compiled": "C1"}
    w = 0.8 / max(len(impls), 1)
    for ax, (K, T) in zip(axes[0], kts, strict=True):
        d = bench[(bench["K"] == K) & (bench["T"] == T)]
        groups = list(dict.fromkeys(zip(d["model"], d["episodes"], strict=True)))
        for j, impl in enumerate(impls):
            rows = d[d.impl == impl].set_index(["model", "episodes"])
            x = np.arange(len(groups)) + (j - (len(impls) - 1) / 2) * w
            y = [float(rows.loc[g, "ms_per_step"]) if g in rows.index else np.nan for g in groups]
            ax.bar(x, y, w, color=colors.get(impl, "0.5"), label=impl)
            if impl == "quadmppi-compiled":
                ratio = [float(rows.loc[g, "peer_over_ours"]) if g in rows.index else np.nan for g in groups]
                for xi, yi, r in zip(x, y, ratio, strict=True):
                    if np.isfinite(yi) and np.isfinite(r):
                        ax.text(xi, yi * 1.08, f"{r:.1f}×", ha="center", va="bottom", fontsize=7)
        ax.set_xticks(np.arange(len(groups)), [f"{m}\nE = {e}" for m, e in groups], fontsize=8)
        ax.set_yscale("log")
        ax.set_ylabel("ms per MPPI step (median)")
        ax.set_title(f"K = {K}, T = {T} (n×: faster pytorch_mppi / ours compiled)", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


WORLD_MODELS = ("none", "analytical", "mlp-paper", "mlp-residual", "oracle")
"""The rows of :func:`world_errors`, in order: the PID, then MPPI with each model."""


def world_errors(table: pd.DataFrame, q_preset: str = "controlled") -> Figure:
    """Mean position error with its 95 % interval of every row of every world, on a log axis.

    From ``results/table1.csv``: one group per world, one marker per controller and model (the report's
    palette), the interval as an error bar, the crash rate written above a row that crashed; the legend sits
    outside the data.
    """
    missing = {"physics", "model", "q_preset", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "crash_rate"} \
        - set(table.columns)
    if missing:
        raise ConfigError(f"the table lacks the columns {sorted(missing)}")
    plt = _plt()
    worlds = list(dict.fromkeys(table["physics"]))
    models = [m for m in WORLD_MODELS if m in set(table["model"])]
    fig, ax = plt.subplots(figsize=(9.5, 3.8))
    w = 0.8 / max(len(models), 1)
    for j, m in enumerate(models):
        sel = table[(table.model == m) & ((table.q_preset == q_preset) | (table.model == "none"))]
        sel = sel.set_index("physics")
        x = np.arange(len(worlds)) + (j - (len(models) - 1) / 2) * w
        y = np.array([sel.loc[p, "pos_err_mean"] if p in sel.index else np.nan for p in worlds], dtype=float)
        lo = np.array([sel.loc[p, "pos_err_ci_lo"] if p in sel.index else np.nan for p in worlds], dtype=float)
        hi = np.array([sel.loc[p, "pos_err_ci_hi"] if p in sel.index else np.nan for p in worlds], dtype=float)
        err = np.vstack([np.clip(y - lo, 0, None), np.clip(hi - y, 0, None)])
        ax.errorbar(x, y, yerr=np.nan_to_num(err), fmt="o", color=COLORS.get(m, "0.5"), ms=5, capsize=2,
                    label="PID" if m == "none" else f"MPPI · {m}")
        for xi, p in zip(x, worlds, strict=True):
            if p in sel.index and sel.loc[p, "crash_rate"] > 0 and np.isfinite(sel.loc[p, "pos_err_mean"]):
                ax.text(xi, sel.loc[p, "pos_err_ci_hi"] * 1.15, f"{sel.loc[p, 'crash_rate']:.0%}", ha="center",
                        va="bottom", fontsize=6.5, color="C3")
    ax.set_yscale("log")
    ax.set_xticks(np.arange(len(worlds)), worlds)
    ax.set_ylabel("mean position error (m)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.set_title("red: share of episodes that crashed", fontsize=8, loc="right", color="C3")
    fig.tight_layout()
    return fig


PARETO_IMPLS = {"quadmppi": ("C0", "ours (Table 1's MPPI, compiled)"), "pytorch_mppi": ("C1", "pytorch_mppi")}
"""Colour and legend label of each implementation of the quality-per-ms sweep (``quadmppi.bench.pareto``)."""


def quality_per_ms(sweep: pd.DataFrame) -> Figure:
    """Mean position error (95 % interval) against ms per control step, one panel per (world, model), K marked.

    ``sweep``: the rows of ``python -m quadmppi.bench pareto`` (``experiments/recorded/pareto.csv``).
    """
    plt = _plt()
    cases = list(dict.fromkeys(zip(sweep.physics, sweep.model, strict=True)))
    if not cases:
        raise ConfigError("quality_per_ms: the sweep has no rows")
    fig, axes = plt.subplots(1, len(cases), figsize=(5.2 * len(cases), 3.6), squeeze=False)
    for ax, (ph, m) in zip(axes[0], cases, strict=True):
        g = sweep[(sweep.physics == ph) & (sweep.model == m)]
        for impl, (color, label) in PARETO_IMPLS.items():
            d = g[g.impl == impl].sort_values("K")
            if d.empty:
                continue
            err = np.clip(np.vstack([d.pos_err_mean - d.pos_err_ci_lo, d.pos_err_ci_hi - d.pos_err_mean]), 0, None)
            ax.errorbar(d.ms_per_step, d.pos_err_mean, yerr=err, color=color, marker="o", ms=4, lw=1.4, capsize=2,
                        label=label + (f" ({d.form.iloc[0]})" if impl == "pytorch_mppi" else ""))
            for r in d.itertuples():
                ax.annotate(f"K {r.K}", (r.ms_per_step, r.pos_err_mean), textcoords="offset points", xytext=(4, 3),
                            fontsize=6, color=color)
                if r.crash_rate > 0:
                    ax.scatter([r.ms_per_step], [r.pos_err_mean], s=60, facecolors="none", edgecolors="C3", zorder=4)
        ax.set(xscale="log", yscale="log", xlabel="ms per control step per episode (batch of 100, one thread)",
               ylabel="mean position error (m)", title=f"{m} on {ph}")
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
