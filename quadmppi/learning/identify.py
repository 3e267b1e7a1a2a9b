"""The physical model's actuator, identified from a world's flights: motor time constant τ_m and command latency.

A world's motors may lag its commands (the realistic effects, an external simulator's rotor dynamics); the
analytical model assumes they follow at once, and MPPI built on it then crashes wherever a feedback law still
flies. :func:`identify_actuator` fits the two numbers of :class:`~quadmppi.models.history.MotorLagModel` — the
first-order motor time constant τ_m and the latency d (240 Hz substeps) — to the PID flights of a world's
dataset by one-step prediction: each candidate runs its motor filter over the logged commands and predicts
each next velocity and body rate from the measured state; the best candidate is kept only where it explains
at least :data:`MIN_GAIN` of the lag-free model's error (so an ideal world keeps the plain analytical model,
bit for bit). :func:`identified_model` builds the model MPPI flies.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import QuadParams, cf2x
from quadmppi.models.analytical import AnalyticalModel

TAU_GRID_S: tuple[float, ...] = (0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.072, 0.085, 0.1, 0.12, 0.14, 0.17, 0.2)
"""Candidate motor time constants τ_m (s)."""
LATENCY_GRID: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6)
"""Candidate command latencies (240 Hz substeps: 0–25 ms)."""
MIN_GAIN = 0.2
"""A lag is kept only where it lowers the lag-free model's one-step error by at least this fraction."""
IDENTIFY_EPISODES = 10
"""Training episodes of a world's dataset that :func:`world_actuator` fits on (27 drones each in the pipeline's)."""
OBSERVED = slice(7, 13)
"""The predicted components that are scored: velocity (m/s) and body rates (rad/s)."""


@dataclass(frozen=True)
class ActuatorFit:
    """What :func:`identify_actuator` found."""

    tau_s: float
    """Motor time constant τ_m (s) of the kept model (0: none)."""
    latency_substeps: int
    """Command latency of the kept model (240 Hz substeps)."""
    error: float
    """Its normalised one-step error (mean over the scored components of MSE / variance of their one-step change)."""
    error_lag_free: float
    """The plain analytical model's (τ_m = 0, no latency)."""
    grid: tuple[tuple[float, int, float], ...]
    """Every candidate (τ_m s, latency substeps, error), best first."""
    n_sequences: int
    """Drone flights it was fitted on."""

    @property
    def lagged(self) -> bool:
        """Whether a lag was kept (else the model is the plain analytical one)."""
        return self.tau_s > 0 or self.latency_substeps > 0


def flight_sequences(df: pd.DataFrame, max_sequences: int = 256, max_steps: int = 400, seed: int = 0
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time-major arrays of a dataset's drone flights from their start (hover).

    Returns states (S, B, 13), commands (S, B, 4) (RPM) and a mask (S, B) of the samples present; B ≤
    ``max_sequences`` flights drawn with ``seed``, each cut at ``max_steps`` samples.
    """
    from quadmppi.data.dataset import RPM_COLS, STATE_COLS

    missing = [c for c in ("episode", "drone", "t", *STATE_COLS, *RPM_COLS) if c not in df.columns]
    if missing:
        raise ConfigError(f"the flights lack column(s) {missing}; a quadmppi dataset has them")
    groups = [g for _, g in df.sort_values(["episode", "drone", "t"]).groupby(["episode", "drone"], sort=True)]
    groups = [g for g in groups if len(g) >= 2]
    if not groups:
        raise ConfigError("no drone flight has two samples; nothing to identify from")
    pick = np.random.default_rng(seed).permutation(len(groups))[:max_sequences]
    S = min(max_steps, max(len(groups[i]) for i in pick))
    states = np.zeros((S, len(pick), 13))
    states[..., 6] = 1.0
    rpm = np.zeros((S, len(pick), 4))
    mask = np.zeros((S, len(pick)), dtype=bool)
    for b, i in enumerate(pick):
        g = groups[i].iloc[:S]
        states[:len(g), b], rpm[:len(g), b], mask[:len(g), b] = g[STATE_COLS], g[RPM_COLS], True
    return states, rpm, mask


def _errors(params: QuadParams, latency: int, taus: tuple[float, ...], states: np.ndarray, rpm: np.ndarray,
            mask: np.ndarray, scale: torch.Tensor) -> list[float]:
    """The normalised one-step error of each τ_m at one latency, all candidates in one batch."""
    from quadmppi.models.history import MotorLagModel

    n = len(taus)
    model = MotorLagModel(params, tau_s=0.05, latency_substeps=latency)
    substep = 1.0 / 240.0
    model.decay = torch.tensor(np.repeat([np.exp(-substep / t) if t > 0 else 0.0 for t in taus], states.shape[1]),
                               dtype=torch.float32)
    x = torch.as_tensor(np.tile(states, (1, n, 1)), dtype=torch.float32)
    u = torch.as_tensor(np.tile(rpm, (1, n, 1)), dtype=torch.float32)
    ok = torch.as_tensor(np.tile(mask[1:] & mask[:-1], (1, n)))
    extra = list(model.initial_extra(x[0]).unbind(-1))
    sq = torch.zeros(x.shape[1])
    with torch.inference_mode():
        for k in range(x.shape[0] - 1):
            out = model.step_soa(list(x[k].unbind(-1)) + extra, list(u[k].unbind(-1)))
            pred = torch.stack(out[OBSERVED], -1)
            e = ((pred - x[k + 1, :, OBSERVED]) / scale) ** 2
            sq += torch.where(ok[k], e.mean(-1), 0.0)
            extra = out[13:]
    count = ok.sum(0).reshape(n, -1).sum(1).clamp(min=1)
    return (sq.reshape(n, -1).sum(1) / count).tolist()


def identify_actuator(df: pd.DataFrame, params: QuadParams | None = None, taus: tuple[float, ...] = TAU_GRID_S,
                      latencies: tuple[int, ...] = LATENCY_GRID, max_sequences: int = 256, max_steps: int = 400,
                      seed: int = 0) -> ActuatorFit:
    """Fit τ_m and the latency of the drone ``params`` (default CF2X) to the flights ``df`` (a dataset's rows).

    Every (τ_m, latency) of the grids is scored (see the module docstring); (0, 0) must be among them, since it
    is the model that is kept unless a lag lowers its error by :data:`MIN_GAIN` or more.
    """
    p = params or cf2x()
    if 0.0 not in taus or 0 not in latencies:
        raise ConfigError(f"taus={taus} and latencies={latencies} must contain 0 (the lag-free model)")
    if any(t < 0 for t in taus) or any(isinstance(d, bool) or not isinstance(d, int) or d < 0 for d in latencies):
        raise ConfigError("taus must be ≥ 0 (s) and latencies integers ≥ 0 (substeps)")
    states, rpm, mask = flight_sequences(df, max_sequences, max_steps, seed)
    both = mask[1:] & mask[:-1]
    change = (states[1:, :, OBSERVED] - states[:-1, :, OBSERVED])[both]
    scale = torch.as_tensor(np.maximum(change.std(0), 1e-9), dtype=torch.float32)
    grid = []
    for d in latencies:
        grid += [(float(t), int(d), float(e)) for t, e in zip(taus, _errors(p, d, taus, states, rpm, mask, scale),
                                                              strict=True)]
    grid.sort(key=lambda r: r[2])
    free = next(e for t, d, e in grid if t == 0 and d == 0)
    best = grid[0]
    tau, lat, err = (best if best[2] <= (1 - MIN_GAIN) * free else (0.0, 0, free))
    return ActuatorFit(tau, lat, err, free, tuple(grid), states.shape[1])


def identified_model(fit: ActuatorFit, params: QuadParams | None = None, device: str | torch.device = "cpu",
                     name: str = "analytical") -> AnalyticalModel:
    """The analytical model with the identified actuator: plain where no lag was kept, else a MotorLagModel."""
    if not fit.lagged:
        return AnalyticalModel(params, device=device, name=name)
    from quadmppi.models.history import MotorLagModel

    return MotorLagModel(params, tau_s=fit.tau_s, latency_substeps=fit.latency_substeps, device=device, name=name)


@cache
def world_actuator(physics: str, data_dir: str) -> ActuatorFit:
    """The actuator of ``physics``, identified from its dataset ``data_dir/<physics>.parquet``.

    Fitted on the first :data:`IDENTIFY_EPISODES` training episodes; cached per process; ConfigError names a
    missing dataset.
    """
    from quadmppi.data.dataset import load_dataset
    from quadmppi.sim import get_physics

    train = load_dataset(Path(data_dir) / f"{physics}.parquet").split("train")
    train = train[train["episode"].isin(sorted(train["episode"].unique())[:IDENTIFY_EPISODES])]
    return identify_actuator(train, get_physics(physics).params)
