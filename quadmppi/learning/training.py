"""Training of the learned dynamics models, checkpoints, and open-loop prediction error."""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

import quadmppi
from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL
from quadmppi.data.dataset import LABEL_COLS, RPM_COLS, STATE_COLS, Dataset, atomic_write_bytes
from quadmppi.models.learned import LEARNED_MODELS, LearnedModel, MLPConfig, build_learned


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings (saved in the checkpoint)."""

    optimizer: str = "rmsprop"
    """'rmsprop' (the paper) or 'adam'."""
    lr: float = 1e-3
    """Initial learning rate; halved when the validation loss stalls for 2 epochs."""
    weight_decay: float = 1e-4
    batch_size: int = 64
    epochs: int = 30
    """Maximum one-step epochs."""
    patience: int = 4
    """Early stopping: epochs without validation improvement."""
    max_seconds: float = 90.0
    """Wall-clock budget of the one-step phase (s)."""
    rollout_steps: int = 0
    """Horizon H of the multi-step fine-tuning (0: none)."""
    rollout_iters: int = 0
    rollout_batch: int = 256
    rollout_lr: float = 3e-4
    rollout_seconds: float = 60.0
    max_samples: int = 0
    """Cap on training transitions (0: all), drawn with the seed."""
    noise_free_only: bool = False
    """Train on the drones flown without exploration noise only (the paper's data)."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.optimizer not in ("rmsprop", "adam"):
            raise ConfigError(f"optimizer={self.optimizer!r} unknown; allowed: ('rmsprop', 'adam')")
        for name in ("batch_size", "epochs", "patience", "rollout_batch"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name}={getattr(self, name)} must be ≥ 1")
        if self.lr <= 0 or self.rollout_lr <= 0:
            raise ConfigError("lr and rollout_lr must be > 0")

    @classmethod
    def default(cls, kind: str) -> TrainConfig:
        """The paper's recipe for 'mlp-paper'; Adam with large batches plus rollout fine-tuning for
        'mlp-residual' (the residual is a small, smooth correction: batch 1024 gives the same loss
        as 64 in a fraction of the time on two cores)."""
        if kind == "mlp-paper":
            return cls(noise_free_only=True)
        if kind == "mlp-residual":
            return cls(optimizer="adam", lr=3e-3, weight_decay=0.0, batch_size=1024, epochs=40, patience=5,
                       max_seconds=45.0, rollout_steps=12, rollout_iters=400, rollout_seconds=60.0)
        raise ConfigError(f"model={kind!r} is not learned; allowed: {LEARNED_MODELS}")


# -- transitions from the dataset ---------------------------------------------------------------


def _tensor(df: pd.DataFrame, cols) -> torch.Tensor:
    return torch.from_numpy(df[cols].to_numpy(np.float32, copy=True))


def transitions(df: pd.DataFrame) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(x_t (M, 13), rpm_t (M, 4), x_{t+1} (M, 13)) for consecutive samples of the same drone."""
    df = df.sort_values(["episode", "drone", "t"], kind="stable")
    x, u = _tensor(df, STATE_COLS), _tensor(df, RPM_COLS)
    key = df["episode"].to_numpy() * 1000 + df["drone"].to_numpy()
    t = df["t"].to_numpy()
    ok = (key[1:] == key[:-1]) & (np.abs(np.diff(t) - DT_CTRL) < 1e-6)
    idx = torch.as_tensor(np.flatnonzero(ok))
    return x[idx], u[idx], x[idx + 1]


def windows(df: pd.DataFrame, horizon: int, stride: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Contiguous windows: states (W, H+1, 13) and RPM (W, H, 4) of one drone each."""
    df = df.sort_values(["episode", "drone", "t"], kind="stable")
    x, u = _tensor(df, STATE_COLS), _tensor(df, RPM_COLS)
    key = df["episode"].to_numpy() * 1000 + df["drone"].to_numpy()
    t = df["t"].to_numpy()
    n = len(df)
    if n <= horizon:
        return x[:0, None].expand(0, horizon + 1, 13), u[:0, None].expand(0, horizon, 4)
    starts = np.arange(0, n - horizon, stride)
    end = starts + horizon
    same = key[starts] == key[end]
    same &= np.abs(t[end] - t[starts] - horizon * DT_CTRL) < 1e-6
    starts = torch.as_tensor(starts[same])
    ix = starts[:, None] + torch.arange(horizon + 1)
    return x[ix], u[ix[:, :-1]]


# -- training ------------------------------------------------------------------------------------


def _optimizer(cfg: TrainConfig, params, lr: float) -> torch.optim.Optimizer:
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
) -> tuple[LearnedModel, pd.DataFrame]:
    """Train a learned model on the dataset's train split (early stopping on val); returns the
    model (eval mode) and the history (one row per epoch / fine-tuning block)."""
    from tqdm.auto import tqdm

    cfg = cfg or TrainConfig.default(kind)
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    model = build_learned(kind, model_cfg)
    tr_df, va_df = dataset.split("train"), dataset.split("val")
    if cfg.noise_free_only:
        tr_df, va_df = tr_df[~tr_df["noisy"]], va_df[~va_df["noisy"]]
    if len(tr_df) < 2 or len(va_df) < 2:
        raise ConfigError(f"too little data to train: {len(tr_df)} train and {len(va_df)} validation rows")
    x, u, nx = transitions(tr_df)
    if cfg.max_samples and len(x) > cfg.max_samples:
        keep = torch.randperm(len(x), generator=gen)[: cfg.max_samples]
        x, u, nx = x[keep], u[keep], nx[keep]
    vx, vu, vnx = transitions(va_df)
    model.fit_normalisers(x, u, nx)
    with torch.no_grad():
        feats, targ = model.in_norm(model.features(x, u)), model.out_norm(model.targets(x, u, nx))
        vfeats, vtarg = model.in_norm(model.features(vx, vu)), model.out_norm(model.targets(vx, vu, vnx))
    opt = _optimizer(cfg, model.net.parameters(), cfg.lr)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=1)
    history = []
    best, best_state, stale = math.inf, None, 0
    t0 = time.perf_counter()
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
            if time.perf_counter() - t0 > cfg.max_seconds:
                break
        model.net.eval()
        with torch.no_grad():
            val = torch.nn.functional.mse_loss(model.net(vfeats), vtarg).item()
        lr = opt.param_groups[0]["lr"]
        history.append({"phase": "one-step", "epoch": epoch, "train_loss": total / max(seen, 1),
                        "val_loss": val, "lr": lr, "wall_s": time.perf_counter() - t0})
        bar.set_postfix(val=f"{val:.4g}")
        sched.step(val)
        if val < best - 1e-6:
            best, stale = val, 0
            best_state = {k: v.clone() for k, v in model.state_dict().items()}
        else:
            stale += 1
        if stale >= cfg.patience or time.perf_counter() - t0 > cfg.max_seconds:
            break
    model.load_state_dict(best_state)
    if cfg.rollout_steps and cfg.rollout_iters:
        history += _finetune_rollout(model, tr_df, va_df, cfg, gen, progress)
    model.eval()
    return model, pd.DataFrame(history)


_SCALES = torch.tensor([0.01, 0.02, 0.05, 0.2])  # m, rad, m/s, rad/s: errors of these sizes cost 1


def rollout_loss(model, xs: torch.Tensor, us: torch.Tensor) -> torch.Tensor:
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


def _finetune_rollout(model, tr_df, va_df, cfg: TrainConfig, gen, progress) -> list[dict]:
    from tqdm.auto import tqdm

    xs, us = windows(tr_df, cfg.rollout_steps, stride=3)
    vxs, vus = windows(va_df, cfg.rollout_steps, stride=cfg.rollout_steps)
    vsel = torch.randperm(len(vxs), generator=gen)[:2048]
    vxs, vus = vxs[vsel], vus[vsel]
    opt = torch.optim.Adam(model.net.parameters(), lr=cfg.rollout_lr)
    model.net.eval()  # batch-norm statistics stay fixed during fine-tuning
    t0 = time.perf_counter()
    with torch.no_grad():
        best = rollout_loss(model, vxs, vus).item()
    best_state = {k: v.clone() for k, v in model.state_dict().items()}
    hist = [{"phase": "rollout", "epoch": 0, "train_loss": math.nan, "val_loss": best, "lr": cfg.rollout_lr,
             "wall_s": 0.0}]
    block = 50
    bar = tqdm(range(cfg.rollout_iters), desc="rollout fine-tune", disable=not progress)
    total = 0.0
    for it in bar:
        b = torch.randint(len(xs), (cfg.rollout_batch,), generator=gen)
        loss = rollout_loss(model, xs[b], us[b])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.net.parameters(), 1.0)
        opt.step()
        total += loss.item()
        done = time.perf_counter() - t0 > cfg.rollout_seconds
        if (it + 1) % block == 0 or done or it + 1 == cfg.rollout_iters:
            with torch.no_grad():
                val = rollout_loss(model, vxs, vus).item()
            hist.append({"phase": "rollout", "epoch": it + 1, "train_loss": total / block, "val_loss": val,
                         "lr": cfg.rollout_lr, "wall_s": time.perf_counter() - t0})
            total = 0.0
            bar.set_postfix(val=f"{val:.4g}")
            if val < best:
                best, best_state = val, {k: v.clone() for k, v in model.state_dict().items()}
        if done:
            break
    model.load_state_dict(best_state)
    return hist


# -- checkpoints ---------------------------------------------------------------------------------


def save_model(path: str | Path, model: LearnedModel, dataset: Dataset, train_cfg: TrainConfig,
               history: pd.DataFrame | None = None) -> Path:
    """Write weights + normalisation + configs + the dataset's hash atomically."""
    path = Path(path)
    if getattr(model, "frozen", False):
        raise ConfigError("cannot save a frozen inference copy (for_inference()); save the original model")
    payload = {
        "kind": model.cfg.kind,
        "model_config": model.cfg.as_dict(),
        "train_config": asdict(train_cfg),
        "state_dict": model.state_dict(),
        "dataset_hash": dataset.hash,
        "physics": dataset.meta["config"]["physics"],
        "quadmppi_version": quadmppi.__version__,
        "history": None if history is None else history.to_dict("list"),
    }
    atomic_write_bytes(path, lambda tmp: torch.save(payload, tmp))
    return path


def load_model(path: str | Path, dataset_hash: str | None = None, model_config: MLPConfig | None = None,
               device: str | torch.device = "cpu") -> LearnedModel:
    """Load a checkpoint; refuses one whose dataset hash or model config differs from what is expected."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"checkpoint {path} does not exist; train it with notebooks/02_train.ipynb")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:
        raise ConfigError(f"{path} is not a readable checkpoint: {exc}") from exc
    for key in ("kind", "model_config", "state_dict", "dataset_hash"):
        if key not in payload:
            raise ConfigError(f"{path} lacks {key!r}; it is not a quadmppi checkpoint")
    if dataset_hash is not None and payload["dataset_hash"] != dataset_hash:
        raise ConfigError(f"{path} was trained on dataset {payload['dataset_hash'][:12]}…, not on the expected "
                          f"{dataset_hash[:12]}…; retrain it (make report reruns what is out of date)")
    cfg = MLPConfig(**payload["model_config"])
    if model_config is not None and model_config != cfg:
        raise ConfigError(f"{path} has model config {cfg}, expected {model_config}")
    model = build_learned(cfg.kind, cfg)
    try:
        model.load_state_dict(payload["state_dict"])
    except RuntimeError as exc:
        raise ConfigError(f"{path}: weights do not fit the config {cfg}: {exc}") from exc
    model.train_history = pd.DataFrame(payload.get("history") or {})
    return model.eval().to(device)


# -- prediction error ----------------------------------------------------------------------------

HORIZONS_S = (0.1, 0.25, 0.5, 1.0)


@torch.no_grad()
def prediction_error(model, df: pd.DataFrame, horizons=HORIZONS_S, stride_s: float = 0.5,
                     max_windows: int = 4000) -> pd.DataFrame:
    """Open-loop rollout error on held-out rows: mean position (m) and attitude (rad) error at each
    horizon (s), over windows starting every ``stride_s`` seconds of every drone."""
    steps = [max(1, round(h / DT_CTRL)) for h in horizons]
    xs, us = windows(df, max(steps), stride=max(1, round(stride_s / DT_CTRL)))
    if len(xs) > max_windows:
        keep = torch.linspace(0, len(xs) - 1, max_windows).long()
        xs, us = xs[keep], us[keep]
    if len(xs) == 0:
        raise ConfigError("no window long enough for the longest horizon in the given rows")
    pred = model.rollout(xs[:, 0], us)
    rows = []
    for h, k in zip(horizons, steps, strict=True):
        pe = (pred[:, k, 0:3] - xs[:, k, 0:3]).norm(dim=-1)
        ae = rotations.rotation_angle(rotations.quat_to_matrix(xs[:, k, 3:7].double()),
                                      rotations.quat_to_matrix(pred[:, k, 3:7].double()))
        rows.append({"horizon_s": h, "pos_err_m": pe.mean().item(), "att_err_rad": ae.mean().item(),
                     "n_windows": len(xs)})
    return pd.DataFrame(rows)


@torch.no_grad()
def one_step_mse(model, df: pd.DataFrame) -> dict[str, float]:
    """Mean squared error of the eq. (2) labels per channel (m²/s⁴ and rad²/s⁴)."""
    x, u, nx = transitions(df)
    lin, ang = model.accelerations(x, u)
    true = torch.cat([(nx[:, 7:10] - x[:, 7:10]), (nx[:, 10:13] - x[:, 10:13])], -1) / DT_CTRL
    err = ((torch.cat([lin, ang], -1) - true) ** 2).mean(0)
    return dict(zip(LABEL_COLS, err.tolist(), strict=True))


def get_model(physics: str, name: str, models_dir="models", data_dir="data", device="cpu"):
    """Any model by name for a physics: analytical, oracle, or a trained checkpoint
    ``models_dir/<physics>-<name>.pt`` checked against ``data_dir/<physics>.json``'s hash."""
    import json

    from quadmppi.models.analytical import AnalyticalModel, oracle

    if name == "analytical":
        return AnalyticalModel(device=device)
    if name == "oracle":
        return oracle(device=device)
    if name not in LEARNED_MODELS:
        raise ConfigError(f"model={name!r} unknown; allowed: ('analytical', 'oracle', *{LEARNED_MODELS})")
    meta = Path(data_dir) / f"{physics}.json"
    expected = json.loads(meta.read_text())["hash"] if meta.exists() else None
    return load_model(Path(models_dir) / f"{physics}-{name}.pt", dataset_hash=expected, device=device)
