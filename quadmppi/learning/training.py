"""Training of the learned dynamics models.

Transitions and windows from a dataset, the one-step phase with early stopping on validation, and
the multi-step rollout fine-tuning.

The result depends only on the data, the configs and the seed: training is bounded by epochs and
iterations, never by the clock. ``TrainConfig.max_seconds`` is a safety cap that raises
``TrainingTimeout``; it never returns a shorter-trained network. Checkpoints are in
``quadmppi.learning.checkpoints``, prediction-error metrics in ``quadmppi.learning.prediction``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL
from quadmppi.core.progress import duration, progress_line
from quadmppi.core.validation import check_fields
from quadmppi.data.dataset import RPM_COLS, STATE_COLS, Dataset
from quadmppi.models.base import DynamicsModel
from quadmppi.models.history import augmented_rows
from quadmppi.models.learned import LEARNED_MODELS, LearnedModel, MLPConfig, build_learned
from quadmppi.sim.effects import EstimateNoise


class TrainingTimeout(RuntimeError):
    """Training ran past ``TrainConfig.max_seconds``, the wall-clock safety cap (never a budget)."""


class _Deadline:
    """The safety cap on the wall time of one training (both phases)."""

    def __init__(self, limit: float) -> None:
        self.limit = limit
        self.t0 = time.perf_counter()

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def check(self, where: str) -> None:
        elapsed = self.elapsed()
        if elapsed > self.limit:
            raise TrainingTimeout(
                f"training exceeded max_seconds={self.limit:g} ({elapsed:.1f} s, in {where}); raise max_seconds or "
                "lower epochs / rollout_iters (the budget is epochs and iterations; the clock only stops a "
                "runaway run, it never shortens a training)")


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings (saved in the checkpoint)."""

    optimizer: str = "rmsprop"
    """'rmsprop' (the paper) or 'adam'."""
    lr: float = 1e-3
    """Initial learning rate; halved when the validation loss stalls for 2 epochs."""
    weight_decay: float = 1e-4
    batch_size: int = 64
    epochs: int = 12
    """Maximum one-step epochs (full passes over the training transitions)."""
    patience: int = 4
    """Early stopping: epochs without validation improvement (deterministic: validation loss only)."""
    max_seconds: float = 1800.0
    """Safety cap on the wall time of the whole training (s): exceeding it raises TrainingTimeout."""
    rollout_steps: int = 0
    """Horizon H of the multi-step fine-tuning (0: none)."""
    rollout_iters: int = 0
    """Optimizer steps of the fine-tuning (0: none)."""
    rollout_batch: int = 256
    rollout_lr: float = 3e-4
    max_samples: int = 0
    """Cap on training transitions (0: all), drawn with the seed."""
    noise_free_only: bool = False
    """Train on the drones flown without exploration noise only (the paper's data)."""
    estimator_epochs: int = 40
    """Epochs of the drone estimator φ (a model with ``MLPConfig.estimate_drone``; Adam, cosine learning rate from
    1e-3, batches of 4096, the best validation epoch kept), trained before the network."""
    input_noise: bool = False
    """The network's inputs carry the estimate noise of the dataset's physics (what the controller sees,
    ``sim.effects.EstimateNoise``, drawn once per sample with the seed); the targets stay the true motion.
    The one-step phase perturbs the whole input state, the fine-tuning the measured history of each window's
    start. False: the true states (the paper)."""
    seed: int = 0

    def __post_init__(self) -> None:
        check_fields(self, allow_inf=("max_seconds",))  # max_seconds=inf: no safety cap
        if self.optimizer not in ("rmsprop", "adam"):
            raise ConfigError(f"optimizer={self.optimizer!r} unknown; allowed: ('rmsprop', 'adam')")
        for name in ("batch_size", "epochs", "patience", "rollout_batch", "estimator_epochs"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name}={getattr(self, name)} must be ≥ 1")
        for name in ("rollout_steps", "rollout_iters", "max_samples"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name}={getattr(self, name)} must be ≥ 0")
        if self.lr <= 0 or self.rollout_lr <= 0:
            raise ConfigError("lr and rollout_lr must be > 0")
        if not self.max_seconds > 0:
            raise ConfigError(f"max_seconds={self.max_seconds} must be > 0 (a safety cap; make it large)")

    @classmethod
    def default(cls, kind: str) -> TrainConfig:
        """The training recipe of a learned model kind.

        The paper's recipe for 'mlp-paper'; Adam with large batches plus rollout fine-tuning for
        'mlp-residual' (the residual is a small, smooth correction: batch 1024 gives the same loss
        as 64 in a fraction of the time on two cores).

        Budgets: 12 epochs for 'mlp-paper', 30 epochs + 400 rollout iterations for 'mlp-residual' —
        what each got on an idle machine in the committed report (early stopping ends most runs
        sooner), about 5 s per paper epoch and 0.5 s per residual epoch on the full datasets.
        """
        if kind == "mlp-paper":
            return cls(noise_free_only=True, epochs=12)
        if kind == "mlp-residual":
            return cls(optimizer="adam", lr=3e-3, weight_decay=0.0, batch_size=1024, epochs=30, patience=5,
                       rollout_steps=12, rollout_iters=400)
        raise ConfigError(f"model={kind!r} is not learned; allowed: {LEARNED_MODELS}")


REALISTIC_RESIDUAL = MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=8,
                               motor_taus=(0.03, 0.06, 0.12))
"""The residual network of a realistic drone (one set of effects): the last 4 commands, 8 motions and a bank of
motor-speed estimates (``experiments/realistic_motor_estimates``: 1.11× the oracle on ``realistic``)."""
FAMILY_RESIDUAL = MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=12, estimate_drone=True,
                            estimated_base=True)
"""The residual network of a randomised family: the estimated base under an online estimate of each drone
(``experiments/realistic_identified_base``: 1.12× the per-drone oracle on ``realistic-random``)."""


def recipe(kind: str, physics: str) -> tuple[TrainConfig, MLPConfig | None]:
    """The training recipe and network config (None: the kind's default) of a learned model on a physics.

    What notebook 02 trains. 'mlp-paper' is the paper's everywhere (no history: that is the point); 'mlp-residual'
    the Markov residual on the ideal worlds, :data:`REALISTIC_RESIDUAL` where the drone has realistic effects (or
    motor dynamics of its own, ``Physics.motor_dynamics``, trained on the exact states) and
    :data:`FAMILY_RESIDUAL` where they are drawn per drone, both trained on the noisy view MPPI gives them
    (``input_noise``).
    """
    from dataclasses import replace

    from quadmppi.sim import RandomEffects, get_physics

    ph = get_physics(physics)
    cfg, effects = TrainConfig.default(kind), ph.effects
    if kind != "mlp-residual" or (effects is None and not ph.motor_dynamics):
        return cfg, None
    if effects is None:  # a world whose motors lag unannounced (an external simulator): the history, exact states
        return cfg, REALISTIC_RESIDUAL
    return replace(cfg, input_noise=True), FAMILY_RESIDUAL if isinstance(effects, RandomEffects) else REALISTIC_RESIDUAL


# -- transitions from the dataset ---------------------------------------------------------------


def _tensor(df: pd.DataFrame, cols: list[str]) -> torch.Tensor:
    return torch.from_numpy(df[cols].to_numpy(np.float32, copy=True))


Measured = Callable[[torch.Tensor], torch.Tensor]
"""States as the controller measured them, from the true ones (``models.history.augmented_states``)."""


def _states(df: pd.DataFrame, model: DynamicsModel | None, measured: Measured | None = None) -> torch.Tensor:
    """The model's states of the rows of ``df`` (sorted by episode, drone, t).

    The 13 columns, or with the history a model carries (``models.history.augmented_rows``, the one place
    that builds it from a log; ``measured``: what a model that ``observes`` updates its estimate from).
    """
    if model is None or not model.extra_dim:
        return _tensor(df, STATE_COLS)
    key = df["episode"].to_numpy() * 1000 + df["drone"].to_numpy()
    return torch.from_numpy(augmented_rows(model, df[STATE_COLS].to_numpy(np.float32),
                                           df[RPM_COLS].to_numpy(np.float32), key, measured))


def noisy_measurement(model: LearnedModel, noise: EstimateNoise | None, seed: int) -> Measured | None:
    """For a model that ``observes``: its states with this estimate noise (drawn from ``seed``), as MPPI measures.

    So the estimate built along a log is the one flights get. None where no noise or no estimate.
    """
    if noise is None or not model.observes:
        return None
    gen = torch.Generator().manual_seed(seed)
    return lambda x: model.observed(x, noise, gen)


def _given_states(df: pd.DataFrame, model: DynamicsModel | None, measured: Measured | None,
                  states: torch.Tensor | None) -> torch.Tensor:
    """``states`` (the :func:`_states` of the sorted ``df``, built once by the caller) or :func:`_states` now."""
    if states is None:
        return _states(df, model, measured)
    if len(states) != len(df):
        raise ConfigError(f"states has {len(states)} rows for {len(df)} rows of the table; give _states of it")
    return states


def transitions(df: pd.DataFrame, model: DynamicsModel | None = None, measured: Measured | None = None,
                states: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(x_t (M, n), rpm_t (M, 4), x_{t+1} (M, n)) for consecutive samples of the same drone.

    n = 13, or ``model.state_dim`` for a model with a history in its state (``measured``: see :func:`_states`;
    ``states``: those states already built, for the rows sorted by episode, drone, t).
    """
    df = df.sort_values(["episode", "drone", "t"], kind="stable")
    x, u = _given_states(df, model, measured, states), _tensor(df, RPM_COLS)
    key = df["episode"].to_numpy() * 1000 + df["drone"].to_numpy()
    t = df["t"].to_numpy()
    ok = (key[1:] == key[:-1]) & (np.abs(np.diff(t) - DT_CTRL) < 1e-6)
    idx = torch.as_tensor(np.flatnonzero(ok))
    return x[idx], u[idx], x[idx + 1]


def windows(df: pd.DataFrame, horizon: int, stride: int = 1, model: DynamicsModel | None = None,
            measured: Measured | None = None, states: torch.Tensor | None = None
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """Contiguous windows: states (W, H+1, n) and RPM (W, H, 4) of one drone each (n, ``states``: see transitions)."""
    df = df.sort_values(["episode", "drone", "t"], kind="stable")
    x, u = _given_states(df, model, measured, states), _tensor(df, RPM_COLS)
    key = df["episode"].to_numpy() * 1000 + df["drone"].to_numpy()
    t = df["t"].to_numpy()
    n = len(df)
    if n <= horizon:
        return x[:0, None].expand(0, horizon + 1, x.shape[-1]), u[:0, None].expand(0, horizon, 4)
    starts = np.arange(0, n - horizon, stride)
    end = starts + horizon
    same = key[starts] == key[end]
    same &= np.abs(t[end] - t[starts] - horizon * DT_CTRL) < 1e-6
    starts = torch.as_tensor(starts[same])
    ix = starts[:, None] + torch.arange(horizon + 1)
    return x[ix], u[ix[:, :-1]]


# -- training ------------------------------------------------------------------------------------


def _optimizer(cfg: TrainConfig, params: Iterable[torch.nn.Parameter], lr: float) -> torch.optim.Optimizer:
    if cfg.optimizer == "rmsprop":
        return torch.optim.RMSprop(params, lr=lr, weight_decay=cfg.weight_decay)
    return torch.optim.Adam(params, lr=lr, weight_decay=cfg.weight_decay)


def _attitude_error(q_pred: torch.Tensor, q_true: torch.Tensor) -> torch.Tensor:
    """Rotation angle between quaternions (…, 4) (rad), differentiable."""
    dot = (q_pred * q_true).sum(-1).abs().clamp(max=1.0)
    return 2 * torch.acos(torch.clamp(dot, max=1 - 1e-7))


def train_model(
    kind: str,
    dataset: Dataset,
    cfg: TrainConfig | None = None,
    model_cfg: MLPConfig | None = None,
    progress: bool = True,
    model: LearnedModel | None = None,
) -> tuple[LearnedModel, pd.DataFrame]:
    """Train a learned model on the dataset's train split.

    ``model``: an untrained model to train instead of a fresh ``build_learned(kind, model_cfg)`` — e.g. a subclass
    of :class:`~quadmppi.models.learned.MLPResidual` with more in its state; its ``cfg.kind`` must be ``kind``
    (and its ``cfg`` ``model_cfg`` when that is given). It is trained in place and returned; its initial weights are
    the caller's (built after ``torch.manual_seed(cfg.seed)`` they are a fresh one's, and so are the trained ones).

    Returns the model (eval mode, the weights of the best validation epoch / fine-tuning block) and
    the history (one row per epoch / block).

    At most ``cfg.epochs`` one-step epochs, stopped early after ``cfg.patience`` epochs without a
    validation improvement, then ``cfg.rollout_iters`` fine-tuning steps: the same seed gives the
    same weights however busy the machine. Raises TrainingTimeout past ``cfg.max_seconds`` and
    ConfigError when the validation loss is never finite.
    """
    from tqdm.auto import tqdm

    cfg = cfg or TrainConfig.default(kind)
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    if model is None:
        model = build_learned(kind, model_cfg)
    elif not isinstance(model, LearnedModel) or getattr(model, "frozen", False):
        raise ConfigError(f"model={type(model).__name__} must be a trainable LearnedModel (not a frozen "
                          "for_inference() copy), or None (a fresh one of kind and model_cfg)")
    elif model.cfg.kind != kind or (model_cfg is not None and model_cfg != model.cfg):
        raise ConfigError(f"model has config {model.cfg}; it does not match kind={kind!r}"
                          + (f" and model_cfg={model_cfg}" if model_cfg is not None else ""))
    tr_df, va_df = dataset.split("train"), dataset.split("val")
    if cfg.noise_free_only:
        tr_df, va_df = tr_df[~tr_df["noisy"]], va_df[~va_df["noisy"]]
    if len(tr_df) < 2 or len(va_df) < 2:
        gen_cfg, episodes = dataset.meta.get("config", {}), dataset.meta.get("split", {})
        empty = [f"{name!r} ({len(df)} rows{', noise-free drones only' if cfg.noise_free_only else ''}, "
                 f"{len(episodes.get(name, []))} episode(s))"
                 for name, df in (("train", tr_df), ("val", va_df)) if len(df) < 2]
        raise ConfigError(
            f"too little data to train: the split {' and '.join(empty)} needs at least 2 rows. The dataset was made "
            f"with n_episodes={gen_cfg.get('n_episodes')}, val_fraction={gen_cfg.get('val_fraction')}, "
            f"test_fraction={gen_cfg.get('test_fraction')}: regenerate it with val_fraction > 0 and n_episodes ≥ 3 "
            "(each split gets at least one episode)"
            + ("; or train with noise_free_only=False" if cfg.noise_free_only else ""))
    noise = estimate_noise(dataset) if cfg.input_noise else None
    history = _fit_estimator(model, dataset, tr_df, va_df, cfg, noise) if model.cfg.estimate_drone else []
    # the model's states of each split, built once for both phases (a model's estimate along the logs from the
    # states as measured, with its own draws: the training's stay as they were)
    tr_df, va_df = (d.sort_values(["episode", "drone", "t"], kind="stable") for d in (tr_df, va_df))
    states = tuple(_states(d, model, noisy_measurement(model, noise, cfg.seed + k))
                   for d, k in ((tr_df, 2), (va_df, 3)))
    x, u, nx = transitions(tr_df, model, states=states[0])
    if cfg.max_samples and len(x) > cfg.max_samples:
        keep = torch.randperm(len(x), generator=gen)[: cfg.max_samples]
        x, u, nx = x[keep], u[keep], nx[keep]
    vx, vu, vnx = transitions(va_df, model, states=states[1])
    val_gen = torch.Generator().manual_seed(cfg.seed + 1)  # the validation's own draw, apart from training's
    xin, vxin = (x, vx) if noise is None else (model.observed(x, noise, gen), model.observed(vx, noise, val_gen))
    model.fit_normalisers(x, u, nx, x_in=xin)
    with torch.no_grad():
        feats, targ = model.in_norm(model.features(xin, u)), model.out_norm(model.targets(x, u, nx))
        vfeats, vtarg = model.in_norm(model.features(vxin, vu)), model.out_norm(model.targets(vx, vu, vnx))
    opt = _optimizer(cfg, model.net.parameters(), cfg.lr)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=1)
    best, best_state, stale = math.inf, None, 0
    deadline = _Deadline(cfg.max_seconds)
    n = len(feats)
    bar = tqdm(range(cfg.epochs), desc=f"train {kind}", disable=not progress)
    for epoch in bar:
        model.net.train()
        perm = torch.randperm(n, generator=gen)
        total, seen = 0.0, 0
        bs = min(cfg.batch_size, n)
        for i in range(0, n - bs + 1, bs):
            b = perm[i:i + bs]
            loss = torch.nn.functional.mse_loss(model.net(feats[b]), targ[b])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += loss.item() * len(b)
            seen += len(b)
            deadline.check(f"one-step epoch {epoch}")
        model.net.eval()
        with torch.no_grad():
            val = torch.nn.functional.mse_loss(model.net(vfeats), vtarg).item()
        lr = opt.param_groups[0]["lr"]
        history.append({"phase": "one-step", "epoch": epoch, "train_loss": total / max(seen, 1),
                        "val_loss": val, "lr": lr, "wall_s": deadline.elapsed()})
        bar.set_postfix(val=f"{val:.4g}")
        progress_line(f"train {kind}: one-step epoch {epoch + 1} of at most {cfg.epochs}; "
                      f"{duration(deadline.elapsed())} elapsed")
        sched.step(val)
        if val < best - 1e-6:
            best, stale = val, 0
            best_state = {k: v.clone() for k, v in model.state_dict().items()}
        else:
            stale += 1
        if stale >= cfg.patience:
            break
    if best_state is None:
        raise ConfigError(
            f"training {kind}: the validation loss was never finite in {len(history)} epoch(s) (last: "
            f"{history[-1]['val_loss']}, train loss {history[-1]['train_loss']}); check the dataset for "
            "NaN/inf states or RPM, or lower lr")
    model.load_state_dict(best_state)
    if cfg.rollout_steps and cfg.rollout_iters:
        history += _finetune_rollout(model, tr_df, va_df, cfg, gen, progress, deadline, noise, val_gen, states)
    model.eval()
    return model, pd.DataFrame(history)


ESTIMATOR_BATCH, ESTIMATOR_LR = 4096, 1e-3
"""Batch size and initial learning rate of the drone estimator φ."""


def _fit_estimator(model: LearnedModel, dataset: Dataset, tr_df: pd.DataFrame, va_df: pd.DataFrame,
                   cfg: TrainConfig, noise: EstimateNoise | None) -> list[dict]:
    """Train ``model.phi`` (``models.estimate``) on the rows' network inputs against their drones' true draws.

    The inputs as the controller sees them (with ``noise``, drawn from the seed); Gaussian negative
    log-likelihood, ``cfg.estimator_epochs`` epochs, the best validation epoch kept; the prior from the training
    drones. Returns the history rows (phase 'estimator').
    """
    from quadmppi.models.estimate import DRAWS

    draws = dataset.drone_draws().set_index(["episode", "drone"])[list(DRAWS)].astype(np.float32)
    phi = model.phi
    n_z = model.n_phi_in

    def rows(df: pd.DataFrame, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
        df = df.sort_values(["episode", "drone", "t"], kind="stable")
        x = _states(df, model)  # φ sees the other inputs, which its own (untrained) estimate does not change
        if noise is not None:
            x = model.observed(x, noise, torch.Generator().manual_seed(seed))
        with torch.no_grad():
            z = model.features(x, _tensor(df, RPM_COLS))[:, :n_z]
        keys = pd.MultiIndex.from_arrays([df["episode"].to_numpy(), df["drone"].to_numpy()])
        return z, torch.from_numpy(draws.loc[keys].to_numpy(copy=True))

    (z, y), (vz, vy) = rows(tr_df, cfg.seed + 4), rows(va_df, cfg.seed + 5)
    trained = tr_df[["episode", "drone"]].drop_duplicates()
    phi.fit_prior(torch.from_numpy(draws.loc[pd.MultiIndex.from_frame(trained)].to_numpy(copy=True)))
    phi.in_norm.fit(z, "standard")
    phi.out_norm.fit(y, "standard")
    gen = torch.Generator().manual_seed(cfg.seed + 6)
    opt = torch.optim.Adam(phi.net.parameters(), lr=ESTIMATOR_LR)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.estimator_epochs)
    deadline = _Deadline(cfg.max_seconds)
    best, best_state, hist = math.inf, None, []
    bs = min(ESTIMATOR_BATCH, len(z))
    for epoch in range(cfg.estimator_epochs):
        perm = torch.randperm(len(z), generator=gen)
        total, seen = 0.0, 0
        for i in range(0, len(z) - bs + 1, bs):
            b = perm[i:i + bs]
            loss = phi.nll(z[b], y[b])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total, seen = total + loss.item() * len(b), seen + len(b)
            deadline.check(f"estimator epoch {epoch}")
        sched.step()
        with torch.no_grad():
            val = phi.nll(vz, vy).item()
        hist.append({"phase": "estimator", "epoch": epoch, "train_loss": total / max(seen, 1), "val_loss": val,
                     "lr": opt.param_groups[0]["lr"], "wall_s": deadline.elapsed()})
        if val < best:
            best, best_state = val, {k: v.clone() for k, v in phi.state_dict().items()}
    if best_state is None:
        raise ConfigError(f"the drone estimator's validation loss was never finite in {len(hist)} epoch(s)")
    phi.load_state_dict(best_state)
    phi.requires_grad_(False)
    return hist


def estimate_noise(dataset: Dataset) -> EstimateNoise:
    """The estimate noise of the physics the dataset was flown in (ConfigError where it has none)."""
    from quadmppi.sim.physics import get_physics

    name = dataset.meta.get("config", {}).get("physics")
    fx = get_physics(name).effects
    noise = getattr(fx, "estimate", None)
    if noise is None:
        raise ConfigError(f"input_noise=True, but the dataset's physics {name!r} has no estimate noise (its "
                          "controller sees the true state); train with input_noise=False")
    return noise


_SCALES = torch.tensor([0.01, 0.02, 0.05, 0.2])  # m, rad, m/s, rad/s: errors of these sizes cost 1


def rollout_loss(model: DynamicsModel, xs: torch.Tensor, us: torch.Tensor) -> torch.Tensor:
    """Mean scaled multi-step error of position, attitude, velocity and body rates."""
    x = xs[:, 0]
    loss = xs.new_zeros(())
    for k in range(us.shape[1]):
        x = model.step(x, us[:, k])
        tgt = xs[:, k + 1]
        e = torch.stack([
            (x[:, 0:3] - tgt[:, 0:3]).norm(dim=-1),
            _attitude_error(x[:, 3:7], tgt[:, 3:7]),
            (x[:, 7:10] - tgt[:, 7:10]).norm(dim=-1),
            (x[:, 10:13] - tgt[:, 10:13]).norm(dim=-1),
        ], -1) / _SCALES
        loss = loss + (e**2).mean()
    return loss / us.shape[1]


def _finetune_rollout(model: LearnedModel, tr_df: pd.DataFrame, va_df: pd.DataFrame, cfg: TrainConfig,
                      gen: torch.Generator, progress: bool = False, deadline: _Deadline | None = None,
                      noise: EstimateNoise | None = None, val_gen: torch.Generator | None = None,
                      states: tuple[torch.Tensor, torch.Tensor] | None = None) -> list[dict]:
    """``cfg.rollout_iters`` Adam steps on the rollout loss.

    Keeps the weights of the best validation block (validated every 50 iterations and after the last).
    With ``noise`` each window starts from a history measured with it (``LearnedModel.observed``).
    ``states``: the model's states of the two splits' sorted rows, when the caller built them (else built here).
    """
    from tqdm.auto import tqdm

    deadline = deadline or _Deadline(cfg.max_seconds)
    tr_x, va_x = states or (None, None)
    xs, us = windows(tr_df, cfg.rollout_steps, stride=3, model=model,
                     measured=noisy_measurement(model, noise, cfg.seed + 2), states=tr_x)
    vxs, vus = windows(va_df, cfg.rollout_steps, stride=cfg.rollout_steps, model=model,
                       measured=noisy_measurement(model, noise, cfg.seed + 3), states=va_x)
    vsel = torch.randperm(len(vxs), generator=gen)[:2048]
    vxs, vus = vxs[vsel], vus[vsel]
    if noise is not None and model.measured_history():
        xs, vxs = xs.clone(), vxs.clone()
        xs[:, 0] = model.observed(xs[:, 0], noise, gen, kinematics=False)
        vxs[:, 0] = model.observed(vxs[:, 0], noise, val_gen or gen, kinematics=False)
    opt = torch.optim.Adam(model.net.parameters(), lr=cfg.rollout_lr)
    model.net.eval()  # batch-norm statistics stay fixed during fine-tuning
    t0 = deadline.elapsed()
    with torch.no_grad():
        best = rollout_loss(model, vxs, vus).item()
    best_state = {k: v.clone() for k, v in model.state_dict().items()}
    hist = [{"phase": "rollout", "epoch": 0, "train_loss": math.nan, "val_loss": best, "lr": cfg.rollout_lr,
             "wall_s": 0.0}]
    block = 50
    bar = tqdm(range(cfg.rollout_iters), desc="rollout fine-tune", disable=not progress)
    total, in_block = 0.0, 0
    for it in bar:
        b = torch.randint(len(xs), (cfg.rollout_batch,), generator=gen)
        loss = rollout_loss(model, xs[b], us[b])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.net.parameters(), 1.0)
        opt.step()
        total += loss.item()
        in_block += 1
        deadline.check(f"rollout iteration {it}")
        if (it + 1) % block == 0 or it + 1 == cfg.rollout_iters:
            with torch.no_grad():
                val = rollout_loss(model, vxs, vus).item()
            hist.append({"phase": "rollout", "epoch": it + 1, "train_loss": total / in_block, "val_loss": val,
                         "lr": cfg.rollout_lr, "wall_s": deadline.elapsed() - t0})
            total, in_block = 0.0, 0
            bar.set_postfix(val=f"{val:.4g}")
            progress_line(f"rollout fine-tune: iteration {it + 1} of {cfg.rollout_iters}; "
                          f"{duration(deadline.elapsed() - t0)} elapsed")
            if val < best:
                best, best_state = val, {k: v.clone() for k, v in model.state_dict().items()}
    model.load_state_dict(best_state)
    return hist
