"""Learned models of the real flights: the paper's network retrained on them, and a residual on the fitted physics.

* ``mlp-paper`` — :class:`quadmppi.models.learned.MLPPaper` unchanged (16 inputs: sin/cos rpy, world
  velocity, world angular velocity, RPM/MAX_RPM; 2×64 tanh with batch norm; eq. (1) update), stepped at the
  flights' dt, its RPM input being the nominal map of the recorded PWM (:func:`quadmppi.real.fit.pwm_to_rpm`);
  trained by the paper's recipe (RMSprop 1e-3, weight decay 1e-4, batch 64, ≤ 12 epochs, patience 4).
* ``residual`` — :class:`RealResidual`: :class:`~quadmppi.real.fit.FittedPhysics` plus a 2×64 tanh
  network's body-frame linear and angular acceleration residuals, inputs [Rᵀe_z, Rᵀv, ω, p_lagged (4),
  V, p_raw (4)] standardised. One-step MSE (Adam), then fine-tuning on a multi-step rollout loss
  (:func:`quadmppi.learning.training.rollout_loss`). It carries no state/action history beyond the lagged
  command of the fitted physics: no history model exists in the project yet.

Training is bounded by epochs and iterations (never the clock) and seeded: the same flights, configs and
seed give the same weights.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from torch import nn

from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.learning.training import TrainConfig, rollout_loss
from quadmppi.models.learned import Affine, MLPConfig, MLPPaper, build_learned, make_mlp
from quadmppi.real.fit import FittedPhysics, pwm_to_rpm
from quadmppi.real.flights import PWM_MAX, Flight

Controls = Callable[[Flight], np.ndarray]


def pairs(flights: list[Flight], controls: Controls) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One-step transitions (x_t (M, 13), u_t (M, m), x_{t+1} (M, 13)) where both samples are airborne."""
    xs, us, ns = [], [], []
    for f in flights:
        u = controls(f)
        ok = np.flatnonzero(f.airborne[:-1] & f.airborne[1:])
        xs.append(f.states[ok]), us.append(u[ok]), ns.append(f.states[ok + 1])
    cat = lambda a: torch.from_numpy(np.concatenate(a).astype(np.float32))  # noqa: E731
    return cat(xs), cat(us), cat(ns)


def windows(flights: list[Flight], controls: Controls, horizon: int, stride: int,
            ) -> tuple[torch.Tensor, torch.Tensor, np.ndarray, np.ndarray]:
    """Airborne windows: states (W, H+1, 13), controls (W, H, m), flight index (W,) and start sample (W,)."""
    xs, us, fi, st = [], [], [], []
    for i, f in enumerate(flights):
        u = controls(f)
        bad = np.concatenate([[0], np.cumsum(~f.airborne)])
        starts = np.arange(0, len(f.t) - horizon, stride)
        starts = starts[bad[starts + horizon + 1] - bad[starts] == 0]
        if not len(starts):
            continue
        ix = starts[:, None] + np.arange(horizon + 1)
        xs.append(f.states[ix]), us.append(u[ix[:, :-1]]), fi.append(np.full(len(starts), i)), st.append(starts)
    if not xs:
        return torch.zeros(0, horizon + 1, 13), torch.zeros(0, horizon, 0), np.zeros(0, int), np.zeros(0, int)
    return (torch.from_numpy(np.concatenate(xs).astype(np.float32)),
            torch.from_numpy(np.concatenate(us).astype(np.float32)), np.concatenate(fi), np.concatenate(st))


class PaperOnFlights(nn.Module):
    """The paper's network (``MLPPaper``, unchanged) stepped at the flights' dt on the nominal RPM of the PWM."""

    name = "mlp-paper"

    def __init__(self, dt: float) -> None:
        super().__init__()
        self.net_model: MLPPaper = build_learned("mlp-paper")  # type: ignore[assignment]
        self.net_model.dt = dt
        self.dt = dt

    def controls(self, f: Flight) -> np.ndarray:
        """Nominal RPM (N, 4) of the recorded PWM."""
        return pwm_to_rpm(f.pwm)

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Next state (…, 13)."""
        return self.net_model.step(x, u)


class RealResidual(nn.Module):
    """Fitted physics + learned residual accelerations (body linear, body angular), held over the step.

    Args:
        base: the fitted physics (its parameters are not trained).
        cfg: network architecture (default 2×64 tanh, no batch norm).
    """

    name = "residual"

    def __init__(self, base: FittedPhysics, cfg: MLPConfig | None = None, history: int = 0) -> None:
        super().__init__()
        if isinstance(history, bool) or not isinstance(history, int) or history < 0:
            raise ConfigError(f"history={history!r} must be an integer ≥ 0 (past commands, every 2 steps)")
        self.base, self.dt, self.history = base, base.dt, history
        self.cfg = cfg or MLPConfig(kind="mlp-residual", batch_norm=False)
        self.n_in = 18 + 4 * history
        self.net = make_mlp(self.n_in, 6, self.cfg)
        self.in_norm, self.out_norm = Affine(self.n_in), Affine(6)

    def controls(self, f: Flight) -> np.ndarray:
        """The fitted physics' controls (N, 9), then ``history`` past raw commands p_{k−2j}, j = 1..history."""
        u = self.base.controls(f)
        p = f.pwm / PWM_MAX
        past = [np.concatenate([np.repeat(p[:1], 2 * j, 0), p[:-2 * j]], 0) for j in range(1, self.history + 1)]
        return np.concatenate([u, *past], -1)

    def features(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """[Rᵀe_z, Rᵀv, ω, p_lagged, V, p_raw, past commands] (…, 18 + 4·history)."""
        rot = rotations.quat_to_matrix(x[..., 3:7])
        vb = (x[..., 7:10].unsqueeze(-2) @ rot).squeeze(-2)
        return torch.cat([rot[..., 2, :], vb, x[..., 10:13], u], -1)

    def targets(self, x: torch.Tensor, u: torch.Tensor, x_next: torch.Tensor) -> torch.Tensor:
        """Residual accelerations (…, 6): body-frame linear (at t) and body angular, over the fitted physics' step."""
        base_next = self.base.step(x, u)
        rot = rotations.quat_to_matrix(x[..., 3:7])
        dv = (x_next[..., 7:10] - base_next[..., 7:10]) / self.dt
        dvb = (dv.unsqueeze(-2) @ rot).squeeze(-2)
        return torch.cat([dvb, (x_next[..., 10:13] - base_next[..., 10:13]) / self.dt], -1)

    def fit_normalisers(self, x: torch.Tensor, u: torch.Tensor, x_next: torch.Tensor) -> None:
        """Standardise inputs and outputs on training transitions."""
        with torch.no_grad():
            self.in_norm.fit(self.features(x, u), "standard")
            self.out_norm.fit(self.targets(x, u, x_next), "standard")

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Next state (…, 13)."""
        f = self.in_norm(self.features(x, u))
        lead = f.shape[:-1]
        out = self.out_norm.inverse(self.net(f.reshape(-1, self.n_in)).reshape(*lead, 6))
        rot = rotations.quat_to_matrix(x[..., 3:7])
        extra = torch.cat([(rot @ out[..., 0:3].unsqueeze(-1)).squeeze(-1), out[..., 3:6]], -1)
        return self.base.step(x, u, extra)


def _one_step(model: nn.Module, core: nn.Module, data: tuple, val: tuple, cfg: TrainConfig, gen: torch.Generator,
              name: str) -> list[dict]:
    """The one-step phase: ``core`` has net, in_norm, out_norm, features, targets; early stopping on val."""
    x, u, nx = data
    core.fit_normalisers(x, u, nx)
    with torch.no_grad():
        feats, targ = core.in_norm(core.features(x, u)), core.out_norm(core.targets(x, u, nx))
        vf, vt = core.in_norm(core.features(*val[:2])), core.out_norm(core.targets(*val))
    params = core.net.parameters()
    opt = (torch.optim.RMSprop(params, lr=cfg.lr, weight_decay=cfg.weight_decay) if cfg.optimizer == "rmsprop"
           else torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay))
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=1)
    hist, best, best_state, stale = [], math.inf, None, 0
    n, bs = len(feats), min(cfg.batch_size, len(feats))
    for epoch in range(cfg.epochs):
        core.net.train()
        perm = torch.randperm(n, generator=gen)
        total = 0.0
        for i in range(0, n - bs + 1, bs):
            b = perm[i:i + bs]
            loss = nn.functional.mse_loss(core.net(feats[b]), targ[b])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += loss.item() * len(b)
        core.net.eval()
        with torch.no_grad():
            v = nn.functional.mse_loss(core.net(vf), vt).item()
        hist.append({"model": name, "phase": "one-step", "epoch": epoch, "train_loss": total / max(n, 1),
                     "val_loss": v})
        sched.step(v)
        if v < best - 1e-6:
            best, stale, best_state = v, 0, {k: t.clone() for k, t in model.state_dict().items()}
        else:
            stale += 1
        if stale >= cfg.patience:
            break
    if best_state is None:
        raise ConfigError(f"training {name}: the validation loss was never finite ({hist[-1]['val_loss']}); "
                          "check the flights for NaN or lower lr")
    model.load_state_dict(best_state)
    return hist


def _rollout_phase(model: nn.Module, core: nn.Module, tr: tuple, va: tuple, cfg: TrainConfig,
                   gen: torch.Generator, name: str) -> list[dict]:
    """``cfg.rollout_iters`` Adam steps on the multi-step loss; keeps the best validation block (every 50)."""
    xs, us = tr
    vxs, vus = va
    opt = torch.optim.Adam(core.net.parameters(), lr=cfg.rollout_lr)
    core.net.eval()
    with torch.no_grad():
        best = rollout_loss(model, vxs, vus).item()
    best_state = {k: v.clone() for k, v in model.state_dict().items()}
    hist = [{"model": name, "phase": "rollout", "epoch": 0, "train_loss": math.nan, "val_loss": best}]
    total, k = 0.0, 0
    for it in range(cfg.rollout_iters):
        b = torch.randint(len(xs), (min(cfg.rollout_batch, len(xs)),), generator=gen)
        loss = rollout_loss(model, xs[b], us[b])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(core.net.parameters(), 1.0)
        opt.step()
        total, k = total + loss.item(), k + 1
        if (it + 1) % 50 == 0 or it + 1 == cfg.rollout_iters:
            with torch.no_grad():
                v = rollout_loss(model, vxs, vus).item()
            hist.append({"model": name, "phase": "rollout", "epoch": it + 1, "train_loss": total / k, "val_loss": v})
            total, k = 0.0, 0
            if v < best:
                best, best_state = v, {kk: t.clone() for kk, t in model.state_dict().items()}
    model.load_state_dict(best_state)
    return hist


def paper_config(epochs: int = 12) -> TrainConfig:
    """The paper's recipe (RMSprop 1e-3, weight decay 1e-4, batch 64, patience 4) with ≤ ``epochs`` epochs."""
    return TrainConfig(epochs=epochs, noise_free_only=False)


def residual_config(epochs: int = 30, rollout_iters: int = 300, rollout_steps: int = 25) -> TrainConfig:
    """Adam 3e-3, batch 1024, patience 5, then ``rollout_iters`` steps of a ``rollout_steps``-step loss."""
    return TrainConfig(optimizer="adam", lr=3e-3, weight_decay=0.0, batch_size=1024, epochs=epochs, patience=5,
                       rollout_steps=rollout_steps, rollout_iters=rollout_iters, rollout_batch=128)


def train_paper(train: list[Flight], val: list[Flight], cfg: TrainConfig | None = None,
                seed: int = 0) -> tuple[PaperOnFlights, pd.DataFrame]:
    """Train the paper's network on real transitions (the paper's one-step recipe); returns it in eval mode.

    ``cfg.max_samples`` > 0 trains on that many transitions drawn with the seed.
    """
    cfg = cfg or paper_config()
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    model = PaperOnFlights(train[0].dt)
    data = pairs(train, model.controls)
    if cfg.max_samples and len(data[0]) > cfg.max_samples:
        keep = torch.randperm(len(data[0]), generator=gen)[: cfg.max_samples]
        data = tuple(d[keep] for d in data)
    hist = _one_step(model, model.net_model, data, pairs(val, model.controls), cfg, gen, model.name)
    return model.eval(), pd.DataFrame(hist)


def train_residual(base: FittedPhysics, train: list[Flight], val: list[Flight], cfg: TrainConfig | None = None,
                   seed: int = 0, history: int = 0) -> tuple[RealResidual, pd.DataFrame]:
    """Train :class:`RealResidual` on ``base``: one-step phase, then rollout fine-tuning; returns it in eval mode."""
    cfg = cfg or residual_config()
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    model = RealResidual(base, history=history)
    hist = _one_step(model, model, pairs(train, model.controls), pairs(val, model.controls), cfg, gen, model.name)
    if cfg.rollout_steps and cfg.rollout_iters:
        xs, us, _, _ = windows(train, model.controls, cfg.rollout_steps, stride=5)
        vxs, vus, _, _ = windows(val, model.controls, cfg.rollout_steps, stride=cfg.rollout_steps)
        if len(xs) and len(vxs):
            sel = torch.randperm(len(vxs), generator=gen)[:1024]
            hist += _rollout_phase(model, model, (xs, us), (vxs[sel], vus[sel]), cfg, gen, model.name)
    return model.eval(), pd.DataFrame(hist)


RESIDUAL_FILE = "residual.pt"
"""The trained :class:`RealResidual` of notebook 05, under ``<results_dir>/real/`` (read by notebook 06)."""


def save_residual(model: RealResidual, path: str | Path) -> Path:
    """Write ``model`` (weights, normalisers, network config, fitted parameters, dt, history) atomically."""
    from quadmppi.core.io import atomic_write

    fitted = {k: float(v) for k, v in model.base.params.as_dict().items()}
    blob = {"state_dict": model.state_dict(), "fitted": fitted, "dt": float(model.dt), "cfg": asdict(model.cfg),
            "history": model.history, "format": 1}
    return atomic_write(path, lambda tmp: torch.save(blob, tmp))


def load_residual(path: str | Path) -> RealResidual:
    """The :class:`RealResidual` written by :func:`save_residual`, in eval mode."""
    from quadmppi.real.fit import FittedParams

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"no trained real-flight residual at {path}: notebook 05 (make report) writes it")
    blob = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != 1:
        raise ConfigError(f"{path} is not a real-flight residual written by save_residual (format 1)")
    d = dict(blob["fitted"])
    d["bias"] = (d.pop("bias_x"), d.pop("bias_y"), d.pop("bias_z"))
    model = RealResidual(FittedPhysics(FittedParams(**d), blob["dt"]), MLPConfig(**blob["cfg"]),
                         history=int(blob["history"]))
    model.load_state_dict(blob["state_dict"])
    return model.eval()
