"""Figures for the notebooks and the report (matplotlib; each function returns its Figure)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from quadmppi.core import rotations

COLORS = {"pid": "0.5", "analytical": "C0", "mlp-paper": "C3", "mlp-residual": "C2", "oracle": "C1", "none": "0.5"}


def _plt():
    import matplotlib

    matplotlib.rcParams.update({"figure.dpi": 90, "axes.grid": True, "grid.alpha": 0.3})
    import matplotlib.pyplot as plt

    return plt


def sim_demo(flights: dict, step_m) -> object:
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


def dataset_episodes_3d(df: pd.DataFrame, n: int = 4) -> object:
    plt = _plt()
    eps = df["episode"].drop_duplicates().to_numpy()[:n]
    fig = plt.figure(figsize=(4 * len(eps), 4))
    for k, e in enumerate(eps):
        ax = fig.add_subplot(1, len(eps), k + 1, projection="3d")
        d = df[df["episode"] == e]
        for _, g in d.groupby("drone"):
            ax.plot(g["x"], g["y"], g["z"], lw=0.6, color="C1" if g["noisy"].iloc[0] else "C0")
        ax.set(title=f"episode {e}: {d['task'].iloc[0]}, {d['speed'].iloc[0]:.2f} m/s", xlabel="x", ylabel="y",
               zlabel="z (m)")
    fig.tight_layout()
    return fig


def dataset_distributions(df: pd.DataFrame) -> object:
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


def loss_curves(history: pd.DataFrame, title: str) -> object:
    plt = _plt()
    phases = list(dict.fromkeys(history["phase"]))
    fig, axes = plt.subplots(1, len(phases), figsize=(5 * len(phases), 3.4), squeeze=False)
    for ax, ph in zip(axes[0], phases, strict=True):
        h = history[history["phase"] == ph]
        ax.semilogy(h["epoch"], h["train_loss"], "o-", ms=3, label="train")
        ax.semilogy(h["epoch"], h["val_loss"], "o-", ms=3, label="validation")
        ax.set(title=f"{title}: {ph}", xlabel="epoch" if ph == "one-step" else "iteration", ylabel="loss")
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def prediction_error(pred: pd.DataFrame, title: str = "") -> object:
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.4))
    for (ph, m), g in pred.groupby(["physics", "model"], sort=False):
        lbl = f"{ph} · {m}" if pred["physics"].nunique() > 1 else m
        ls = {"explicit": "-", "pybullet": "--", "pybullet-aero": ":"}.get(ph, "-")
        a.loglog(g["horizon_s"], g["pos_err_m"], "o" + ls, color=COLORS.get(m), label=lbl)
        b.loglog(g["horizon_s"], g["att_err_rad"], "o" + ls, color=COLORS.get(m), label=lbl)
    a.set(title=f"{title} open-loop position error", xlabel="horizon (s)", ylabel="mean ‖p − p_true‖ (m)")
    b.set(title="attitude error", xlabel="horizon (s)", ylabel="mean angle (rad)")
    a.legend(fontsize=7)
    fig.tight_layout()
    return fig


def figure8_comparison(traces: dict[str, dict], title: str) -> object:
    """Desired vs tracked x–y path and roll, pitch, yaw over time (the paper's Figure 3)."""
    plt = _plt()
    fig = plt.figure(figsize=(13, 3.8))
    gs = fig.add_gridspec(1, 4)
    ax = fig.add_subplot(gs[0, 0])
    first = next(iter(traces.values()))
    ax.plot(first["ref"][:, 0], first["ref"][:, 1], "k--", lw=1, label="desired")
    for name, tr in traces.items():
        ax.plot(tr["states"][:, 0], tr["states"][:, 1], color=COLORS.get(name.split(" ")[0]), lw=1.2, label=name)
    ax.set(title=title, xlabel="x (m)", ylabel="y (m)", aspect="equal")
    ax.legend(fontsize=7)
    for i, ang in enumerate(("roll", "pitch", "yaw")):
        a = fig.add_subplot(gs[0, i + 1])
        a.plot(first["t"], first["ref"][:, 3 + i], "k--", lw=1, label="desired")
        for name, tr in traces.items():
            rpy = rotations.quat_to_rpy(tr["states"][:, 3:7])
            a.plot(tr["t"], rpy[:, i], color=COLORS.get(name.split(" ")[0]), lw=1)
        a.set(title=ang, xlabel="t (s)", ylabel="rad")
    fig.tight_layout()
    return fig


def bar_errors(table: pd.DataFrame, physics: str) -> object:
    plt = _plt()
    t = table[table["physics"] == physics]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.2))
    labels = [f"{r.controller}-{r.model}\n{r.q_preset}" for r in t.itertuples()]
    colors = [COLORS.get(m, "0.5") for m in t["model"]]
    a.bar(labels, t["pos_err_mean"], yerr=t["pos_err_std"], color=colors)
    b.bar(labels, t["rot_err_mean"], yerr=t["rot_err_std"], color=colors)
    a.set(title=f"{physics}: position error", ylabel="m")
    b.set(title="rotation error", ylabel="rad")
    for ax in (a, b):
        ax.tick_params(axis="x", labelsize=6, rotation=90)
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
    for name in traces:
        c = COLORS.get(name.split(" ")[0])
        (tails[name],) = ax.plot([], [], color=c, lw=1)
        (dots[name],) = ax.plot([], [], "o", color=c, label=name)
    pad = 0.2
    xy = first["ref"][:, :2]
    ax.set(xlim=(xy[:, 0].min() - pad, xy[:, 0].max() + pad), ylim=(xy[:, 1].min() - pad, xy[:, 1].max() + pad),
           aspect="equal", title=title, xlabel="x (m)", ylabel="y (m)")
    ax.legend(fontsize=7, loc="upper right")
    stamp = ax.text(0.02, 0.95, "", transform=ax.transAxes, fontsize=8)

    def draw(k):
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
