"""Figures of flights, datasets and training for the notebooks and the report (matplotlib; each returns its Figure).

The report's one palette lives here (``COLORS``, ``MODEL_LINESTYLES``, ``PRESET_COLORS``); the summary figures of the
main page are in :mod:`quadmppi.report.summary_figures`.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import pandas as pd

from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.evaluation import runner

if TYPE_CHECKING:  # matplotlib is imported lazily (``_plt``), at first use
    from types import ModuleType

    from matplotlib.artist import Artist
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

COLORS = {"pid": "0.45", "none": "0.45", "analytical": "C0", "mlp-paper": "C3", "mlp-residual": "C2", "oracle": "C1"}
"""The colour of each model (by the first word of a series name), the same in every figure of the report."""
MODEL_LINESTYLES = {"pid": "-", "none": "-", "analytical": "-", "mlp-paper": "-.", "mlp-residual": "--", "oracle": ":"}
"""The line style of each model, the same in every figure (``COLORS`` and this: the report's one palette)."""
PRESET_COLORS = {"controlled": "C4", "aggressive": "C5", "hand-tuned": "C6", "searched": "C9"}
"""The colour of each Q preset, for figures whose series are presets of one model."""
WORLD_LINESTYLES = {"explicit": "-", "pybullet": "--", "pybullet-aero": ":", "realistic": "-.",
                    "realistic-random": (0, (5, 1, 1, 1, 1, 1))}
"""The line style of each world where one figure holds several worlds (the model keeps its colour)."""
LINESTYLES = ("-", "--", "-.", ":")
"""Line styles of series that are neither a model nor a preset, in order."""
_SPARE_COLORS = ("C7", "C8", "C9", "C4", "C5", "C6")
"""Colours for series that are neither a model nor a preset."""
COINCIDE_M = 1e-3
"""Two x–y paths closer than this (m) at every sample are noted as coinciding."""


def _plt() -> ModuleType:
    import matplotlib

    matplotlib.rcParams.update({"figure.dpi": 90, "axes.grid": True, "grid.alpha": 0.3})
    import matplotlib.pyplot as plt

    return plt


def series_styles(names: Iterable[str]) -> dict[str, tuple[str, str | tuple]]:
    """A (colour, line style) for each series name, the same for a model in every figure.

    A name whose first word is a model gets that model's ``COLORS`` and ``MODEL_LINESTYLES``; a Q preset its
    ``PRESET_COLORS`` (line styles in order, so presets of one model also differ in style); anything else a spare
    colour and line style in order. A model or preset named twice keeps its colour and takes the next line style.
    """
    out, seen = {}, {}
    for i, name in enumerate(names):
        word = str(name).split(" ")[0]
        k = seen.get(word, 0)
        seen[word] = k + 1
        if word in COLORS and k == 0:
            out[name] = (COLORS[word], MODEL_LINESTYLES[word])
        elif word in COLORS:
            out[name] = (COLORS[word], LINESTYLES[k % len(LINESTYLES)])
        elif word in PRESET_COLORS:
            out[name] = (PRESET_COLORS[word], LINESTYLES[(i + k) % len(LINESTYLES)])
        else:
            out[name] = (_SPARE_COLORS[i % len(_SPARE_COLORS)], LINESTYLES[i % len(LINESTYLES)])
    return out


def _xy_max_distance(a: dict, b: dict) -> float:
    """Largest distance (m) between two traces' x–y positions at the same times.

    b is interpolated onto a's times where the sample times differ; inf without a common time span.
    """
    ta, tb = np.asarray(a["t"], float), np.asarray(b["t"], float)
    pa, pb = np.asarray(a["states"])[:, :2], np.asarray(b["states"])[:, :2]
    if len(ta) == len(tb) and np.allclose(ta, tb):
        return float(np.linalg.norm(pa - pb, axis=1).max()) if len(ta) else float("inf")
    sel = (ta >= tb[0]) & (ta <= tb[-1])
    if not sel.any():
        return float("inf")
    q = np.stack([np.interp(ta[sel], tb, pb[:, k]) for k in range(2)], axis=1)
    return float(np.linalg.norm(pa[sel] - q, axis=1).max())


def coinciding_series(traces: dict[str, dict], tol_m: float = COINCIDE_M) -> list[tuple[str, str, float]]:
    """Pairs of series whose x–y paths stay within ``tol_m`` of each other over the whole episode.

    Each as (name a, name b, max distance in m): their lines are drawn on top of each other.
    """
    names = list(traces)
    out = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            d = _xy_max_distance(traces[a], traces[b])
            if d <= tol_m:
                out.append((a, b, d))
    return out


def mean_abs_delta_u(trace: dict | npt.ArrayLike) -> float:
    """Chatter of a flight: the mean over control steps and motors of |u_k+1 − u_k| (RPM per step).

    From a trace's ``rpm`` array (S, 4) (or the array itself); NaN with fewer than two commands.
    """
    rpm = np.asarray(trace["rpm"] if isinstance(trace, dict) else trace, dtype=float)
    rpm = rpm.reshape(len(rpm), -1) if rpm.ndim else rpm.reshape(0, 1)
    return float(runner.mean_abs_delta_u(rpm)) if len(rpm) >= 2 else float("nan")


def sim_demo(flights: dict[str, dict], step_m: Iterable[float]) -> Figure:
    """Notebook 00's flights (:func:`quadmppi.evaluation.demo.hover_and_step`), one line style per backend.

    Left: the open-loop hover's altitude change z − z0 (mm) over time. Right: the PID step's x, y, z
    displacement (m) over time, with a thin line at each axis' commanded step ``step_m`` (m).
    """
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.6))
    styles = ["-", "--", ":"]
    for (name, f), ls in zip(flights.items(), styles, strict=False):
        h = f["hover"]
        a.plot(h.t, 1e3 * (h.pos[:, 0, 2] - h.pos[0, 0, 2]), ls, label=name)
        s = f["step"]
        for i, c in enumerate("xyz"):
            label = f"{c} ({name})" if ls == "-" else None
            b.plot(s.t, s.pos[:, 0, i] - s.pos[0, 0, i], ls, color=f"C{i}", label=label)
    for i, v in enumerate(step_m):
        b.axhline(v, color=f"C{i}", lw=0.6, alpha=0.5)
    a.set(title="open-loop hover at HOVER_RPM", xlabel="t (s)", ylabel="z − z0 (mm)")
    a.legend(fontsize=8)
    b.set(title="PID position step", xlabel="t (s)", ylabel="displacement (m)")
    b.legend(fontsize=8)
    fig.tight_layout()
    return fig


def dataset_episodes_3d(df: pd.DataFrame, n: int = 4) -> Figure:
    """The 3-D paths of every drone of the first ``n`` episodes of a dataset frame, one panel each.

    Noisy drones in orange (C1), noise-free ones in blue (C0); each title gives the episode's task
    and speed.
    """
    plt = _plt()
    eps = df["episode"].drop_duplicates().to_numpy()[:n]
    fig = plt.figure(figsize=(4 * len(eps), 4))
    for k, e in enumerate(eps):
        ax = fig.add_subplot(1, len(eps), k + 1, projection="3d")
        d = df[df["episode"] == e]
        for _, g in d.groupby("drone"):
            ax.plot(g["x"], g["y"], g["z"], lw=0.6, color="C1" if g["noisy"].iloc[0] else "C0")
        ax.set(title=f"episode {e}: {d['task'].iloc[0]}, {d['speed'].iloc[0]:.2f} m/s", xlabel="x (m)",
               ylabel="y (m)", zlabel="z (m)")
    fig.tight_layout()
    return fig


def dataset_distributions(df: pd.DataFrame) -> Figure:
    """Histograms (densities) of nine state, command and acceleration columns of a dataset frame.

    The noise-free and the noisy drones' rows are drawn separately.
    """
    plt = _plt()
    cols = [("z", "z (m)"), ("vx", "vx (m/s)"), ("roll", "roll (rad)"), ("pitch", "pitch (rad)"), ("wx", "ωx (rad/s)"),
            ("rpm0", "rpm0 (RPM)"), ("ax", "ax (m/s²)"), ("az", "az (m/s²)"), ("dwx", "dω_x/dt (rad/s²)")]
    fig, axes = plt.subplots(3, 3, figsize=(11, 7))
    for ax, (c, label) in zip(axes.flat, cols, strict=True):
        for noisy, color in ((False, "C0"), (True, "C1")):
            v = df.loc[df["noisy"] == noisy, c]
            if len(v):
                ax.hist(v, bins=60, color=color, alpha=0.55, density=True, label="noisy" if noisy else "noise-free")
        ax.set_xlabel(label)
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    return fig


def _loss_yaxis(ax: Axes, values: npt.ArrayLike) -> None:
    """Log y only when the losses span more than a decade.

    Else linear, with a margin around a flat curve and a formatter whose labels carry enough digits
    to differ.
    """
    from matplotlib.ticker import ScalarFormatter

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return
    lo, hi = float(v.min()), float(v.max())
    if lo > 0 and np.log10(hi / lo) > 1:
        ax.set_yscale("log")
        return
    fmt = ScalarFormatter(useMathText=True, useOffset=False)
    fmt.set_powerlimits((-3, 4))
    ax.yaxis.set_major_formatter(fmt)
    centre, span = (lo + hi) / 2, hi - lo
    if span < 0.1 * abs(centre) or centre == 0:  # (nearly) flat: a ±5 % window around it
        half = max(0.05 * abs(centre), 0.6 * span) or 1.0
        ax.set_ylim(centre - half, centre + half)


def loss_curves(history: pd.DataFrame, title: str) -> Figure:
    """Train and validation loss per epoch (one-step phase) and per iteration block (rollout phase).

    Log-scaled y only where a phase's losses span more than a decade.
    """
    plt = _plt()
    phases = list(dict.fromkeys(history["phase"]))
    fig, axes = plt.subplots(1, len(phases), figsize=(5 * len(phases), 3.4), squeeze=False)
    for ax, ph in zip(axes[0], phases, strict=True):
        h = history[history["phase"] == ph]
        ax.plot(h["epoch"], h["train_loss"], "o-", ms=3, label="train")
        ax.plot(h["epoch"], h["val_loss"], "o--", ms=3, label="validation")
        _loss_yaxis(ax, np.concatenate([h["train_loss"].to_numpy(float), h["val_loss"].to_numpy(float)]))
        ax.set(title=f"{title}: {ph}", xlabel="epoch" if ph == "one-step" else "iteration",
               ylabel="MSE loss (dimensionless)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def prediction_error(pred: pd.DataFrame, title: str = "") -> Figure:
    """Open-loop position and attitude error against the prediction horizon, log–log.

    One line per (physics, model) of ``pred`` (the columns of
    :data:`quadmppi.report.tables.PREDICTION_COLUMNS`): the model sets its colour, the physics its line
    style; lines are labelled "physics · model" where ``pred`` has more than one physics, else by model.
    """
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.4))
    for (ph, m), g in pred.groupby(["physics", "model"], sort=False):
        lbl = f"{ph} · {m}" if pred["physics"].nunique() > 1 else m
        ls = WORLD_LINESTYLES.get(ph, "-")
        a.loglog(g["horizon_s"], g["pos_err_m"], marker="o", linestyle=ls, color=COLORS.get(m), label=lbl)
        b.loglog(g["horizon_s"], g["att_err_rad"], marker="o", linestyle=ls, color=COLORS.get(m), label=lbl)
    a.set(title=f"{title} open-loop position error", xlabel="horizon (s)", ylabel="mean ‖p − p_true‖ (m)")
    b.set(title="attitude error", xlabel="horizon (s)", ylabel="mean angle (rad)")
    b.legend(*a.get_legend_handles_labels(), fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
    fig.tight_layout()
    return fig


def figure8_comparison(traces: dict[str, dict], title: str) -> Figure:
    """Desired vs tracked x–y path and roll, pitch, yaw over time (the paper's Figure 3).

    Every series has its own colour and line style (``series_styles``); the x–y legend names them
    all, the roll panel's legend gives each one's chatter (``mean_abs_delta_u``, RPM per step) where
    the traces have ``rpm``, and a note in the x–y panel names series whose paths coincide
    (``coinciding_series``: within 1 mm at every sample).
    """
    plt = _plt()
    styles = series_styles(traces)
    fig = plt.figure(figsize=(13, 4.4))
    gs = fig.add_gridspec(1, 4, width_ratios=(1.4, 1, 1, 1))
    ax = fig.add_subplot(gs[0, 0])
    first = next(iter(traces.values()))
    ax.plot(first["ref"][:, 0], first["ref"][:, 1], color="k", ls="--", lw=0.9, alpha=0.7, label="desired")
    for name, tr in traces.items():
        c, ls = styles[name]
        ax.plot(tr["states"][:, 0], tr["states"][:, 1], color=c, ls=ls, lw=1.2, label=name)
    ax.set(title=title, xlabel="x (m)", ylabel="y (m)", aspect="equal")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.3), ncol=2)
    same = coinciding_series(traces)
    if same:
        import textwrap

        note = "\n".join(textwrap.fill(f"{a} and {b} coincide (max distance {1e3 * d:.2g} mm)", 36)
                         for a, b, d in same)
        ax.text(0.5, 0.02, note, transform=ax.transAxes, fontsize=6.5, ha="center", va="bottom",
                bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})
    for i, ang in enumerate(("roll", "pitch", "yaw")):
        a = fig.add_subplot(gs[0, i + 1])
        a.plot(first["t"], first["ref"][:, 3 + i], color="k", ls="--", lw=0.9, alpha=0.7)
        for name, tr in traces.items():
            c, ls = styles[name]
            rpy = rotations.quat_to_rpy(tr["states"][:, 3:7])
            label = None
            if i == 0 and "rpm" in tr:
                label = f"{name}: mean |Δu| {mean_abs_delta_u(tr):.3g} RPM/step"
            a.plot(tr["t"], rpy[:, i], color=c, ls=ls, lw=1, label=label)
        a.set(title=ang, xlabel="t (s)", ylabel=f"{ang} (rad)")
        if i == 0 and any("rpm" in tr for tr in traces.values()):
            a.legend(fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.3))
    fig.tight_layout()
    return fig


def error_vs_smoothness(table: pd.DataFrame, sweep: pd.DataFrame | None = None) -> Figure:
    """The error/smoothness trade-off: mean position error (m) against mean |Δu| (RPM per step).

    Left: every Table 1 row with control-quality columns (``du_mean``), one marker per controller and
    model, labelled by physics and Q preset. Right: the tuning sweep (``results/sweep.csv``), one point
    per knob value, labelled ``knob=value``. Both axes are logarithmic when they span more than a decade.
    """
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    a, b = axes
    rows = table.dropna(subset=["du_mean"]) if "du_mean" in table else table.iloc[:0]
    styles = series_styles(sorted(set(rows["model"]))) if len(rows) else {}
    for model, g in rows.groupby("model", sort=True):
        a.scatter(g["du_mean"], g["pos_err_mean"], color=styles[model][0], label="PID" if model == "none" else model,
                  marker="s" if model == "none" else "o", s=30)
        for r in g.itertuples():
            a.annotate(f"{r.physics}·{r.q_preset}" if r.q_preset != "none" else r.physics, (r.du_mean, r.pos_err_mean),
                       fontsize=7, xytext=(3, 3), textcoords="offset points")
    a.set(title="Table 1 rows", xlabel="mean |Δu| (RPM per step)", ylabel="mean position error (m)")
    if len(rows):
        a.legend(fontsize=8)
    if sweep is not None and len(sweep) and "du_mean" in sweep:
        for knob, g in sweep.groupby("knob", sort=False):
            b.plot(g["du_mean"], g["pos_err_mean"], "o-", label=knob)
            for r in g.itertuples():
                b.annotate(f"{knob}={r.value:g}", (r.du_mean, r.pos_err_mean), fontsize=7, xytext=(3, 3),
                           textcoords="offset points")
        b.legend(fontsize=8)
    else:
        b.text(0.5, 0.5, "no tuning sweep in this build", ha="center", va="center", transform=b.transAxes)
    b.set(title="tuning sweep (MPPI-analytical, explicit)", xlabel="mean |Δu| (RPM per step)",
          ylabel="mean position error (m)")
    for ax in axes:
        for axis, get in (("x", ax.get_xlim), ("y", ax.get_ylim)):
            lo, hi = get()
            if lo > 0 and hi / lo > 10:
                (ax.set_xscale if axis == "x" else ax.set_yscale)("log")
    fig.tight_layout()
    return fig


def error_over_time(traces: dict[str, dict], title: str) -> Figure:
    """Position error ‖p − p_d‖ over time of each series of one episode.

    In mm when every error is below 0.1 m, else m (the axis label says which); the legend gives each
    series' mean, a dotted line marks the end of the reference (the metrics run on for a hover tail).
    """
    plt = _plt()
    styles = series_styles(traces)
    errs = {n: np.linalg.norm(np.asarray(tr["states"])[:, :3] - np.asarray(tr["ref"])[:, :3], axis=1)
            for n, tr in traces.items()}
    peak = max((float(np.nanmax(e)) for e in errs.values() if len(e)), default=0.0)
    scale, unit = (1e3, "mm") if peak < 0.1 else (1.0, "m")
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for name, tr in traces.items():
        c, ls = styles[name]
        e = scale * errs[name]
        ax.plot(tr["t"], e, color=c, ls=ls, lw=1.1, label=f"{name} (mean {np.mean(e):.3g} {unit})")
    first = next(iter(traces.values()))
    if "duration" in first and float(first["duration"]) < float(first["t"][-1]):
        ax.axvline(float(first["duration"]), color="0.4", ls=":", lw=0.8, label="reference ends")
    ax.set_ylim(bottom=0)
    ax.set(title=title, xlabel="t (s)", ylabel=f"‖p − p_d‖ ({unit})")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _setup_label(controller: str, model: str, q_preset: str) -> str:
    return "PID" if controller == "pid" else f"{model}\n{q_preset}"


def error_distributions(episodes_df: pd.DataFrame, physics: str) -> Figure:
    """Per-episode position and rotation errors of every setup of one physics.

    From the rows of ``results/episodes.parquet``: box plots (quartiles, whiskers to the furthest
    point within 1.5 IQR, ◆ the mean that Table 1 reports) over the episodes drawn as points, × where
    the episode crashed. Log y where the setups' medians span more than a decade.
    """
    d = episodes_df[episodes_df["physics"] == physics]
    if d.empty:
        have = sorted(episodes_df["physics"].unique())
        raise ConfigError(f"no episodes for physics={physics!r}; the frame has {have}")
    plt = _plt()
    setups = list(dict.fromkeys(zip(d["controller"], d["model"], d["q_preset"], strict=True)))
    n = len(setups)
    pos = np.arange(1, n + 1)
    labels = [_setup_label(*s) for s in setups]
    colors = [COLORS.get(m, "0.5") for _, m, _ in setups]
    fig, axes = plt.subplots(2, 1, figsize=(max(6.0, 0.95 * n + 1.5), 5.8), sharex=True)
    rng = np.random.default_rng(0)
    for ax, (col, ylabel) in zip(axes, (("pos_err", "position error (m)"), ("rot_err", "rotation error (rad)")),
                                 strict=True):
        rows = [d[(d["controller"] == c) & (d["model"] == m) & (d["q_preset"] == q)] for c, m, q in setups]
        data = [r[col].to_numpy(float) for r in rows]
        data = [v[np.isfinite(v)] for v in data]
        bp = ax.boxplot([v if len(v) else [np.nan] for v in data], positions=pos, widths=0.55, showmeans=True,
                        showfliers=False, patch_artist=True, medianprops={"color": "k"},
                        meanprops={"marker": "D", "markerfacecolor": "w", "markeredgecolor": "k", "markersize": 4})
        for box, c in zip(bp["boxes"], colors, strict=True):
            box.set(facecolor=c, alpha=0.3)
        for i, (r, v, c) in enumerate(zip(rows, data, colors, strict=True)):
            x = pos[i] + rng.uniform(-0.18, 0.18, len(v))
            ax.scatter(x, v, s=6, color=c, alpha=0.6, lw=0, zorder=3)
            if "crashed" in r:
                crashed = r["crashed"].to_numpy(bool)[np.isfinite(r[col].to_numpy(float))]
                if crashed.any():
                    ax.scatter(x[crashed], v[crashed], s=18, marker="x", color="C3", zorder=4)
        med = np.array([np.median(v) for v in data if len(v)])
        if len(med) and med.min() > 0 and all(v.min() > 0 for v in data if len(v)) and med.max() / med.min() > 10:
            ax.set_yscale("log")
        else:
            ax.set_ylim(bottom=0)
        ax.set_ylabel(ylabel)
        ax.set_xticks(pos, labels)
        ax.tick_params(axis="x", labelsize=8, rotation=0)
    n_ep = d.groupby(["controller", "model", "q_preset"]).size()
    each = f"{n_ep.iloc[0]} episodes each" if n_ep.nunique() == 1 else "episodes per setup differ"
    axes[0].set_title(f"{physics}: per-episode errors ({each})\nbox: quartiles · whiskers: 1.5 IQR · "
                      "◆ mean (Table 1) · × crashed", fontsize=9)
    fig.tight_layout()
    return fig


def animate_figure8(traces: dict[str, dict], frames: int = 120, title: str = "") -> bytes:
    """A GIF (bytes) of drones flying their traces, top view with body-x heading arrows."""
    import io

    from matplotlib.animation import FuncAnimation, PillowWriter

    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.2, 3.4))
    first = next(iter(traces.values()))
    ax.plot(first["ref"][:, 0], first["ref"][:, 1], "k--", lw=0.8)
    n = len(first["t"])
    idx = np.linspace(0, n - 1, max(2, frames)).astype(int)
    dots, tails = {}, {}
    styles = series_styles(traces)
    for name in traces:
        c = styles[name][0]
        (tails[name],) = ax.plot([], [], color=c, lw=1)
        (dots[name],) = ax.plot([], [], "o", color=c, label=name)
    pad = 0.2
    xy = first["ref"][:, :2]
    ax.set(xlim=(xy[:, 0].min() - pad, xy[:, 0].max() + pad), ylim=(xy[:, 1].min() - pad, xy[:, 1].max() + pad),
           aspect="equal", title=title, xlabel="x (m)", ylabel="y (m)")
    ax.legend(fontsize=7, loc="upper right")
    stamp = ax.text(0.02, 0.95, "", transform=ax.transAxes, fontsize=8)
    fig.tight_layout()  # the saved frames keep the axis labels inside the figure

    def draw(k: int) -> list[Artist]:
        i = idx[k]
        for name, tr in traces.items():
            p = tr["states"][: i + 1]
            tails[name].set_data(p[-30:, 0], p[-30:, 1])
            dots[name].set_data([p[-1, 0]], [p[-1, 1]])
        stamp.set_text(f"t = {first['t'][i]:.1f} s")
        return [*dots.values(), *tails.values(), stamp]

    anim = FuncAnimation(fig, draw, frames=len(idx), blit=True)
    buf = io.BytesIO()
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "a.gif"
        anim.save(path, writer=PillowWriter(fps=12))
        buf.write(path.read_bytes())
    plt.close(fig)
    return buf.getvalue()
