"""Open-loop comparison of the real-flight models on held-out flights.

A *window* starts at a measured state of a test flight (every ``stride_s``, entirely airborne over the
longest horizon) and is rolled out by each model under the recorded commands; errors at each horizon
against the measured states: position ‖Δp‖ (m), velocity ‖Δv‖ (m/s), attitude angle of R_measᵀR_pred (rad).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
import torch

from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.real.flights import Flight
from quadmppi.real.learn import windows

HORIZONS_S = (0.01, 0.05, 0.1, 0.25, 0.5, 1.0)
"""Prediction horizons (s)."""
VBAT_BINS = ((4.0, 9.0, ">4.0 V"), (3.8, 4.0, "3.8-4.0 V"), (0.0, 3.8, "<3.8 V"))
"""NanoBench's battery bins (V) of its vertical-acceleration table."""
NANOBENCH_TASK1_RMSE = {"constant gain": 36.735, "time-indexed": 21.981, "linear regression": 2.171,
                        "voltage-conditioned": 254.547}
"""NanoBench's published vertical-acceleration RMSE (m/s², overall) of its task-1 baselines
(``benchmarks/results/tables/task1_model_comparison_table.csv`` at the packaged commit)."""


@torch.no_grad()
def rollout(model: torch.nn.Module, x0: torch.Tensor, us: torch.Tensor, forced: torch.Tensor | None = None,
            ) -> torch.Tensor:
    """States (W, H+1, 13) from x0 (W, 13) under controls (W, H, m) by ``model.step``.

    ``forced`` (W, H+1, 13): a diagnostic — after every step the attitude and body rates are replaced by
    these (measured) ones, so only the translational prediction is open loop.
    """
    xs = [x0]
    for k in range(us.shape[1]):
        x = model.step(xs[-1], us[:, k])
        if forced is not None:
            x = torch.cat([x[:, 0:3], forced[:, k + 1, 3:7], x[:, 7:10], forced[:, k + 1, 10:13]], -1)
        xs.append(x)
    return torch.stack(xs, 1)


def horizon_errors(models: Sequence[torch.nn.Module], flights: list[Flight], horizons: Sequence[float] = HORIZONS_S,
                   stride_s: float = 0.25, force_attitude: bool = False) -> pd.DataFrame:
    """Per model × window × horizon: errors of open-loop rollouts from measured states.

    Columns ``model, flight, family, start_s, horizon_s, pos_err_m, vel_err_m_s, att_err_rad``; a rollout that
    diverged to NaN counts as infinite position/velocity error and π attitude error. ``force_attitude``:
    the diagnostic of :func:`rollout` (measured attitude and rates at every step).
    """
    if not flights:
        raise ConfigError("horizon_errors needs at least one flight; got none")
    dt = flights[0].dt
    steps = [max(1, round(h / dt)) for h in horizons]
    H, stride = max(steps), max(1, round(stride_s / dt))
    out = []
    for m in models:
        xs, us, fi, st = windows(flights, m.controls, H, stride)
        if not len(xs):
            raise ConfigError(f"no airborne window of {H * dt:.2f} s in the given flights")
        pred = torch.cat([rollout(m, xs[i:i + 512, 0], us[i:i + 512], xs[i:i + 512] if force_attitude else None)
                          for i in range(0, len(xs), 512)])
        for h, k in zip(horizons, steps, strict=True):
            pe = (pred[:, k, 0:3] - xs[:, k, 0:3]).norm(dim=-1).double()
            ve = (pred[:, k, 7:10] - xs[:, k, 7:10]).norm(dim=-1).double()
            ae = rotations.rotation_angle(rotations.quat_to_matrix(xs[:, k, 3:7].double()),
                                          rotations.quat_to_matrix(pred[:, k, 3:7].double()))
            bad = ~torch.isfinite(pe)
            pe[bad], ve[bad], ae[bad] = np.inf, np.inf, np.pi
            out.append(pd.DataFrame({"model": m.name, "flight": [flights[i].name for i in fi],
                                     "family": [flights[i].family for i in fi], "start_s": st * dt,
                                     "horizon_s": h, "pos_err_m": pe.numpy(), "vel_err_m_s": ve.numpy(),
                                     "att_err_rad": ae.numpy()}))
    return pd.concat(out, ignore_index=True)


def summarize(errors: pd.DataFrame) -> pd.DataFrame:
    """Per model × family (and 'all') × horizon: mean, std, median, 25/75 % of each error and the window count."""
    both = pd.concat([errors, errors.assign(family="all")], ignore_index=True)
    g = both.groupby(["model", "family", "horizon_s"], sort=False)
    rows = []
    for (model, fam, h), d in g:
        r = {"model": model, "family": fam, "horizon_s": h, "n_windows": len(d), "n_flights": d["flight"].nunique()}
        for c in ("pos_err_m", "vel_err_m_s", "att_err_rad"):
            v = d[c].to_numpy()
            r |= {f"{c}_mean": v.mean(), f"{c}_std": v.std(), f"{c}_median": np.median(v),
                  f"{c}_q25": np.percentile(v, 25), f"{c}_q75": np.percentile(v, 75)}
        rows.append(r)
    return pd.DataFrame(rows)


@torch.no_grad()
def vertical_acc_rmse(models: Sequence[torch.nn.Module], flights: list[Flight]) -> pd.DataFrame:
    """One-step vertical (world z) acceleration RMSE per model, overall and in NanoBench's battery bins.

    Measured: (v_z,k+1 − v_z,k)/dt of the Vicon velocity; predicted: the same difference of the model's
    one-step prediction from the measured state. Columns ``model, vbat_bin, rmse_m_s2, n``.
    """
    rows = []
    for m in models:
        err, vb = [], []
        for f in flights:
            u = torch.from_numpy(m.controls(f).astype(np.float32))
            x = torch.from_numpy(f.states.astype(np.float32))
            ok = np.flatnonzero(f.airborne[:-1] & f.airborne[1:])
            nxt = m.step(x[ok], u[ok])
            a_pred = (nxt[:, 9] - x[ok, 9]) / f.dt
            a_meas = (x[ok + 1, 9] - x[ok, 9]) / f.dt
            err.append((a_pred - a_meas).double().numpy())
            vb.append(f.vbat[ok])
        e, v = np.concatenate(err), np.concatenate(vb)
        rows.append({"model": m.name, "vbat_bin": "all", "rmse_m_s2": float(np.sqrt(np.mean(e ** 2))), "n": len(e)})
        for lo, hi, label in VBAT_BINS:
            sel = (v >= lo) & (v < hi)
            rows.append({"model": m.name, "vbat_bin": label, "n": int(sel.sum()),
                         "rmse_m_s2": float(np.sqrt(np.mean(e[sel] ** 2))) if sel.any() else np.nan})
    return pd.DataFrame(rows)


@torch.no_grad()
def replay(models: Sequence[torch.nn.Module], flight: Flight, segment_s: float = 1.0) -> pd.DataFrame:
    """A flight replayed open loop in segments: each model restarts from the measured state every ``segment_s``.

    Columns ``t, source`` ('measured', 'setpoint' or the model name), ``x, y, z`` (m), ``roll, pitch`` (rad),
    ``segment``; airborne samples only.
    """
    n = max(1, round(segment_s / flight.dt))
    _, _, _, starts = windows([flight], lambda f: np.zeros((len(f.t), 0)), n, n)
    if not len(starts):
        raise ConfigError(f"flight {flight.name!r} has no airborne segment of {segment_s} s")
    rpy = rotations.quat_to_rpy(flight.states[:, 3:7])
    parts = []
    for src, pos in (("measured", flight.states[:, 0:3]), ("setpoint", flight.setpoint)):
        ix = (starts[:, None] + np.arange(n + 1)).ravel()
        seg = np.repeat(np.arange(len(starts)), n + 1)
        parts.append(pd.DataFrame({"t": flight.t[ix], "source": src, "x": pos[ix, 0], "y": pos[ix, 1],
                                   "z": pos[ix, 2], "roll": rpy[ix, 0], "pitch": rpy[ix, 1], "segment": seg}))
    for m in models:
        xs, us, _, st = windows([flight], m.controls, n, n)
        pred = rollout(m, xs[:, 0], us).double().numpy()
        prpy = rotations.quat_to_rpy(pred[..., 3:7])
        ix = (st[:, None] + np.arange(n + 1)).ravel()
        parts.append(pd.DataFrame({"t": flight.t[ix], "source": m.name, "x": pred[..., 0].ravel(),
                                   "y": pred[..., 1].ravel(), "z": pred[..., 2].ravel(), "roll": prpy[..., 0].ravel(),
                                   "pitch": prpy[..., 1].ravel(),
                                   "segment": np.repeat(np.arange(len(st)), n + 1)}))
    return pd.concat(parts, ignore_index=True)


@torch.no_grad()
def one_step_r2(models: Sequence[torch.nn.Module], flights: list[Flight]) -> pd.DataFrame:
    """How much of the measured one-step accelerations each model explains: R² and RMSE per channel.

    Channels ``a_x a_y a_z`` (world, (v_k+1 − v_k)/dt, m/s²) and ``alpha_x alpha_y alpha_z`` (body,
    (ω_k+1 − ω_k)/dt, rad/s²); R² = 1 − SSE/SST about the measured mean. Columns ``model, channel, r2, rmse``.
    """
    rows = []
    for m in models:
        pred, meas = [], []
        for f in flights:
            u = torch.from_numpy(m.controls(f).astype(np.float32))
            x = torch.from_numpy(f.states.astype(np.float32))
            ok = np.flatnonzero(f.airborne[:-1] & f.airborne[1:])
            nxt = m.step(x[ok], u[ok])
            pred.append(((nxt[:, 7:13] - x[ok, 7:13]) / f.dt).double().numpy())
            meas.append(((x[ok + 1, 7:13] - x[ok, 7:13]) / f.dt).double().numpy())
        p, y = np.concatenate(pred), np.concatenate(meas)
        for j, ch in enumerate(("a_x", "a_y", "a_z", "alpha_x", "alpha_y", "alpha_z")):
            sse = float(((p[:, j] - y[:, j]) ** 2).sum())
            sst = float(((y[:, j] - y[:, j].mean()) ** 2).sum())
            rows.append({"model": m.name, "channel": ch, "r2": 1 - sse / sst, "rmse": float(np.sqrt(sse / len(y)))})
    return pd.DataFrame(rows)
