"""The real-flight study of notebook 05: fit, train, compare open loop, write ``results/real/*.csv``."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import pandas as pd
import torch

from quadmppi.core.errors import ConfigError
from quadmppi.core.io import atomic_write
from quadmppi.core.validation import check_fields
from quadmppi.real import fit, flights, learn, openloop

MODEL_ORDER = ("constant-velocity", "nominal", "fitted-physics", "mlp-paper", "residual")


@dataclass(frozen=True)
class StudyConfig:
    """Budgets and choices of the study (papermill parameters of notebook 05)."""

    dt: float = 0.01
    """Resampling step of the flights (s)."""
    per_family: int = 0
    """Flights per family (0: all; the smoke profile's tiny subset uses 1)."""
    paper_epochs: int = 12
    """One-step epochs of the paper's network (its recipe: ≤ 12, patience 4)."""
    paper_samples: int = 40000
    """Training transitions of the paper's network, drawn with the seed (0: all)."""
    residual_epochs: int = 30
    """One-step epochs of the residual network."""
    rollout_iters: int = 300
    """Rollout fine-tuning steps of the residual network."""
    rollout_steps: int = 25
    """Horizon of the rollout loss (steps of dt)."""
    history: int = 0
    """Past raw commands (every 2 steps) the residual network also sees (0: none, the default)."""
    n_boot: int = 200
    """Bootstrap resamples of training flights for the fitted parameters' intervals."""
    stride_s: float = 0.25
    """Spacing of the evaluation windows (s)."""
    replay_flight: str = "B3_figure8_fast_rep1"
    """The test flight replayed open loop (falls back to the first test flight when absent)."""
    seed: int = 0
    """Seed of the training and the bootstrap."""

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("paper_epochs", "residual_epochs"):
            if getattr(self, name) < 1:
                raise ConfigError(f"StudyConfig.{name}={getattr(self, name)!r} must be an integer ≥ 1")
        for name in ("per_family", "paper_samples", "rollout_iters", "rollout_steps", "n_boot", "history"):
            if getattr(self, name) < 0:
                raise ConfigError(f"StudyConfig.{name}={getattr(self, name)!r} must be an integer ≥ 0")
        if not 0 < self.stride_s <= 10:
            raise ConfigError(f"StudyConfig.stride_s={self.stride_s!r} must be in (0, 10] (s)")


@dataclass(frozen=True)
class StudyResult:
    """Tables of the study (pandas frames; written by :func:`write_results`)."""

    split: pd.DataFrame
    """Catalogue of the flights used: flight, family, split, …"""
    params: pd.DataFrame
    """Fitted parameters with 95 % bootstrap intervals."""
    grid: pd.DataFrame
    """(τ, delay) grid of the fit with its cost."""
    errors: pd.DataFrame
    """Per model × family × horizon summary of the open-loop errors."""
    windows: pd.DataFrame
    """Per window errors (model, flight, family, start_s, horizon_s, …)."""
    vertical: pd.DataFrame
    """One-step vertical-acceleration RMSE per model and battery bin."""
    replay: pd.DataFrame
    """One test flight replayed open loop in 1 s segments."""
    forced: pd.DataFrame
    """Diagnostic: the summary of ``errors`` with measured attitude and rates forced at every step."""
    r2: pd.DataFrame
    """Diagnostic: one-step R² and RMSE of each model per acceleration channel on the test flights."""
    history: pd.DataFrame
    """Training history of the learned models."""
    timings: pd.DataFrame
    """Wall time of each part (s)."""


def run_study(cfg: StudyConfig | None = None, progress: bool = True) -> tuple[StudyResult, dict[str, torch.nn.Module]]:
    """Fit the physics, train the networks and compare every model open loop on the unseen families."""
    cfg = cfg or StudyConfig()
    say = print if progress else (lambda *a: None)
    tm = {}
    t0 = time.perf_counter()
    names = {s: flights.select(s, per_family=cfg.per_family) for s in ("train", "val", "test")}
    fl = {s: flights.flights(n, dt=cfg.dt) for s, n in names.items()}
    for s, f in fl.items():
        if not f:
            raise ConfigError(f"split {s!r} is empty with per_family={cfg.per_family}")
    cat = flights.catalogue()
    split = cat[cat["flight"].isin(sum(names.values(), []))].reset_index(drop=True)
    tm["load"] = time.perf_counter() - t0
    say(f"flights: {', '.join(f'{s} {len(f)}' for s, f in fl.items())}")

    t = time.perf_counter()
    params, ptab, grid = fit.fit_physics(fl["train"], fit.FitConfig(n_boot=cfg.n_boot, seed=cfg.seed))
    phys = fit.FittedPhysics(params, cfg.dt)
    tm["fit"] = time.perf_counter() - t
    say(f"fitted physics: tau={params.tau} s, delay={params.delay} s ({tm['fit']:.0f} s)")

    t = time.perf_counter()
    pcfg = learn.paper_config(cfg.paper_epochs)
    if cfg.paper_samples:
        pcfg = type(pcfg)(**{**asdict(pcfg), "max_samples": cfg.paper_samples})
    paper, h1 = learn.train_paper(fl["train"], fl["val"], pcfg, seed=cfg.seed)
    tm["train_paper"] = time.perf_counter() - t
    say(f"mlp-paper: {len(h1)} epochs ({tm['train_paper']:.0f} s)")
    t = time.perf_counter()
    res, h2 = learn.train_residual(phys, fl["train"], fl["val"],
                                   learn.residual_config(cfg.residual_epochs, cfg.rollout_iters, cfg.rollout_steps),
                                   seed=cfg.seed, history=cfg.history)
    tm["train_residual"] = time.perf_counter() - t
    say(f"residual: {len(h2)} history rows ({tm['train_residual']:.0f} s)")

    models = {"constant-velocity": fit.ConstantVelocity(cfg.dt), "nominal": fit.NominalModel(cfg.dt),
              "fitted-physics": phys, "mlp-paper": paper, "residual": res}
    t = time.perf_counter()
    win = openloop.horizon_errors(list(models.values()), fl["test"], stride_s=cfg.stride_s)
    summ = openloop.summarize(win)
    vert = openloop.vertical_acc_rmse(list(models.values()), fl["test"])
    test_names = [f.name for f in fl["test"]]
    rf = cfg.replay_flight if cfg.replay_flight in test_names else test_names[0]
    rep = openloop.replay(list(models.values()), fl["test"][test_names.index(rf)]).assign(flight=rf)
    forced = openloop.summarize(openloop.horizon_errors(
        [m for k, m in models.items() if k != "nominal"], fl["test"], stride_s=cfg.stride_s, force_attitude=True))
    r2 = openloop.one_step_r2(list(models.values()), fl["test"])
    tm["evaluate"] = time.perf_counter() - t
    tm["total"] = time.perf_counter() - t0
    say(f"evaluation: {len(win)} window-horizons ({tm['evaluate']:.0f} s); total {tm['total']:.0f} s")
    hist = pd.concat([h1, h2], ignore_index=True)
    timings = pd.DataFrame([{"part": k, "wall_s": v} for k, v in tm.items()])
    return StudyResult(split=split, params=ptab, grid=grid, errors=summ, windows=win, vertical=vert, replay=rep,
                       forced=forced, r2=r2, history=hist, timings=timings), models


def targets(errors: pd.DataFrame) -> pd.DataFrame:
    """The study's targets per family ('all' included) at 0.5 s and per horizon vs the paper's network.

    Columns ``family, residual_0.5s_m, fitted_0.5s_m, reduction_vs_fitted, target_50pct_met,
    beats_paper_every_horizon``.
    """
    rows = []
    for fam, d in errors.groupby("family", sort=False):
        m = d.set_index(["model", "horizon_s"])["pos_err_m_mean"]
        r, f = m.get(("residual", 0.5)), m.get(("fitted-physics", 0.5))
        hs = sorted(d["horizon_s"].unique())
        beats = all(m.get(("residual", h)) < m.get(("mlp-paper", h)) for h in hs)
        rows.append({"family": fam, "residual_0.5s_m": r, "fitted_0.5s_m": f, "reduction_vs_fitted": 1 - r / f,
                     "target_50pct_met": bool(1 - r / f >= 0.5), "beats_paper_every_horizon": bool(beats)})
    return pd.DataFrame(rows)


def write_results(result: StudyResult, results_dir: str | Path,
                  models: dict[str, torch.nn.Module] | None = None) -> list[Path]:
    """Write the tables as ``<results_dir>/real/*.csv`` (atomically); returns the paths.

    With ``models`` (``run_study``'s), also the trained residual network as ``<results_dir>/real/residual.pt``,
    which notebook 06 flies.
    """
    out = Path(results_dir) / "real"
    out.mkdir(parents=True, exist_ok=True)
    tables = {"split": result.split, "fitted_params": result.params, "fit_grid": result.grid,
              "prediction_error": result.errors, "vertical_acc_rmse": result.vertical, "replay": result.replay,
              "attitude_forced_error": result.forced, "one_step_r2": result.r2, "training_history": result.history,
              "timings": result.timings, "targets": targets(result.errors)}
    paths = []
    for name, df in tables.items():
        p = out / f"{name}.csv"
        atomic_write(p, lambda tmp, df=df: df.to_csv(tmp, index=False))
        paths.append(p)
    p = out / "windows.parquet"
    atomic_write(p, lambda tmp: result.windows.to_parquet(tmp, index=False))
    paths.append(p)
    if models is not None:
        paths.append(learn.save_residual(models["residual"], out / learn.RESIDUAL_FILE))
    return paths
