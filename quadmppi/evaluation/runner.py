"""Closed-loop evaluation (the paper's §4.3 and Table 1): any controller, any model, any trajectory."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch

from quadmppi.control.mppi import MPPI, MPPIConfig
from quadmppi.control.pid import PIDController
from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL
from quadmppi.core.state import DroneState
from quadmppi.sim import make_sim
from quadmppi.sim.rollout import Flight, fly
from quadmppi.tasks.families import TaskSpec, sample_tasks
from quadmppi.tasks.trajectories import Trajectory, reference

EVAL_SEED = 12345
"""Seed of the evaluation task draw (the dataset uses 0)."""


def eval_tasks(n: int = 100, seed: int = EVAL_SEED, low_altitude: bool = False) -> list[TaskSpec]:
    """The seeded evaluation set: lines and figure-8s at 0.5–1.5 m/s (heights 5–30 cm if low_altitude)."""
    return sample_tasks(n, np.random.default_rng(seed), low_altitude_fraction=1.0 if low_altitude else 0.0)


def tracking_metrics(pos, rot, ref: np.ndarray, mask: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per-episode metrics from positions (S, E, 3), rotations (S, E, 3, 3) and references (S, E, 12).

    pos_err = mean over time of ‖p − p_d‖ (m); rot_err = mean over time of the angle of R_dᵀR (rad);
    also RMSE and max of the position error. ``mask`` (S, E) selects the samples of each episode.
    """
    mask = np.ones(pos.shape[:2], bool) if mask is None else mask
    pe = np.linalg.norm(pos - ref[..., 0:3], axis=-1)
    re = rotations.rotation_angle(rotations.rpy_to_matrix(ref[..., 3:6]), rot)
    n = mask.sum(0)
    return {
        "pos_err": (pe * mask).sum(0) / n,
        "rot_err": (re * mask).sum(0) / n,
        "pos_rmse": np.sqrt((pe**2 * mask).sum(0) / n),
        "pos_max": np.where(mask, pe, 0).max(0),
    }


@dataclass
class EvalResult:
    """Per-episode metrics and the flight of every episode."""

    episodes: pd.DataFrame
    flight: Flight
    ref: np.ndarray
    """References (S+1, E, 12) at the flight's sample times."""
    wall_s: float


def evaluate(
    physics: str,
    controller: str,
    trajectories: list[Trajectory],
    model=None,
    mppi_cfg: MPPIConfig | None = None,
    device: str = "cpu",
    progress: bool = True,
    tail_s: float = 0.5,
    max_duration_s: float | None = None,
    compile: bool = False,
) -> EvalResult:
    """Fly every trajectory once (one drone each, all in one batch) from hover at its start.

    controller: 'pid' or 'mppi' (with ``model``). Each episode's metrics cover t ∈ [0, duration + tail_s],
    cut at ``max_duration_s`` when given; MPPI drops an episode from its batch when its window ends
    (the drone hovers on at HOVER_RPM outside the metrics), so the work is the sum of the episodes'
    lengths, not the longest times E. ``ms_per_step`` is the median wall time of an MPPI call over
    all E episodes, divided by E (batch-amortised ms per episode and control step). ``compile``
    fuses MPPI's horizon step with torch.compile.
    A crash freezes that drone (its error keeps counting) and never stops the others.
    """
    if controller not in ("pid", "mppi"):
        raise ConfigError(f"controller={controller!r} unknown; allowed: ('pid', 'mppi')")
    if controller == "mppi" and model is None:
        raise ConfigError("controller='mppi' needs a dynamics model")
    if not trajectories:
        raise ConfigError("trajectories is empty; give at least one")
    E = len(trajectories)
    durations = np.array([tr.duration + tail_s for tr in trajectories])
    if max_duration_s is not None:
        durations = np.minimum(durations, max_duration_s)
    n_steps = int(np.ceil(durations.max() / DT_CTRL))
    cfg = mppi_cfg or MPPIConfig()
    horizon = cfg.T if controller == "mppi" else 0
    times = np.arange(n_steps + 1 + horizon) * DT_CTRL
    ref = np.stack([reference(tr, times) for tr in trajectories], axis=1)  # (S+1+T, E, 12)
    samples = [tr.sample(times[:1]) for tr in trajectories]
    start = DroneState.hover(np.concatenate([s.pos for s in samples]), np.concatenate([s.yaw for s in samples]))
    sim = make_sim(physics, E)
    step_ms: list[float] = []
    if controller == "pid":
        pid = PIDController(E, sim.params)
        full = [tr.sample(times) for tr in trajectories]
        pos_d = np.stack([s.pos for s in full], 1)
        vel_d = np.stack([s.vel for s in full], 1)
        acc_d = np.stack([s.acc for s in full], 1)
        yaw_d = np.stack([s.yaw for s in full], 1)

        def policy(k, state):
            return pid.compute(state, pos_d[k], vel_d[k], acc_d[k], yaw_d[k])
    else:
        mppi = MPPI(model, cfg, n_episodes=E, params=sim.params, device=device, compile=compile)
        ref_t = torch.as_tensor(np.swapaxes(ref, 0, 1), dtype=torch.float32, device=device)  # (E, S+1+T, 12)
        hover = np.full((E, 4), sim.params.hover_rpm)
        active = np.arange(E)  # the episodes MPPI still controls, in batch order

        def policy(k, state):
            nonlocal active
            # step k moves the state to t_{k+1}; an episode whose window ended before that hovers on
            # outside the metrics, and MPPI drops it from its batch
            keep = durations[active] >= (k + 1) * DT_CTRL - 1e-9
            if not keep.all():
                active = active[keep]
                if len(active):
                    mppi.keep(np.flatnonzero(keep))
            rpm = hover.copy()
            if len(active):
                t0 = time.perf_counter()
                x = torch.as_tensor(state.as_array()[active], dtype=torch.float32)
                rpm[active] = mppi.command(x, ref_t[torch.as_tensor(active), k + 1:k + 1 + horizon])
                if len(active) == E:
                    step_ms.append((time.perf_counter() - t0) * 1e3)
            return rpm

    t0 = time.perf_counter()
    with torch.inference_mode():
        flight = fly(sim, start, policy, n_steps, progress=progress)
    wall = time.perf_counter() - t0
    sim.close()
    ref = ref[: n_steps + 1]
    mask = flight.t[:, None] <= durations[None, :] + 1e-9
    rot = rotations.quat_to_matrix(flight.states[..., 3:7])
    m = tracking_metrics(flight.pos, rot, ref, mask)
    crashed = (flight.crashed & mask).any(0)
    df = pd.DataFrame({"episode": np.arange(E), **m, "crashed": crashed, "duration_s": durations})
    df["ms_per_step"] = float(np.median(step_ms)) / E if step_ms else np.nan
    return EvalResult(df, flight, ref, wall)


def summarize(episodes: pd.DataFrame, keys=("physics", "model", "controller", "q_preset")) -> pd.DataFrame:
    """Table 1 rows (DESIGN §6) from per-episode metrics."""
    g = episodes.groupby(list(keys), sort=False)
    out = g.agg(
        n_episodes=("episode", "size"),
        pos_err_mean=("pos_err", "mean"),
        pos_err_std=("pos_err", "std"),
        rot_err_mean=("rot_err", "mean"),
        rot_err_std=("rot_err", "std"),
        crash_rate=("crashed", "mean"),
        ms_per_step=("ms_per_step", "median"),
        pos_rmse=("pos_rmse", "mean"),
        pos_max=("pos_max", "max"),
    ).reset_index()
    return out


# -- the Table 1 run ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Setup:
    """One row of Table 1."""

    physics: str
    model: str
    """'none' for the PID, else a model name (analytical, mlp-paper, mlp-residual, oracle)."""
    controller: str
    q_preset: str


def table_setups(physics_list, presets, learned=("mlp-paper", "mlp-residual"), preset_models=None) -> list[Setup]:
    """Every physics × controller; the first preset for all MPPI models, the other presets for
    ``preset_models`` (default: all models)."""
    out = []
    for ph in physics_list:
        models = ["analytical", *learned] + (["oracle"] if ph == "pybullet-aero" else [])
        out.append(Setup(ph, "none", "pid", "none"))
        for i, q in enumerate(presets):
            for m in models:
                if i == 0 or preset_models is None or m in preset_models:
                    out.append(Setup(ph, m, "mppi", q))
    return out


def first_figure8(tasks: list[TaskSpec]) -> int:
    """Index of the first figure-8 task (the episode whose trace is plotted)."""
    return next((i for i, t in enumerate(tasks) if t.kind == "figure8"), 0)


def run_table(
    setups: list[Setup],
    load_model,
    n_episodes: int,
    mppi_cfg: MPPIConfig,
    seed: int = EVAL_SEED,
    trace_dir=None,
    device: str = "cpu",
    progress: bool = True,
    max_duration_s: float | None = None,
    compile: bool = False,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Evaluate every setup on the seeded task set (low altitude for 'pybullet-aero').

    ``load_model(physics, name)`` returns a dynamics model. Returns (per-episode metrics, wall time per
    setup). With ``trace_dir`` the first figure-8 episode of each setup is saved as
    ``<physics>-<model>-<controller>-<q_preset>.npz`` (t, states, rpm, ref over its metrics window).
    """
    from dataclasses import asdict, replace
    from pathlib import Path

    frames, times = [], []
    for s in setups:
        tasks = eval_tasks(n_episodes, seed, low_altitude=s.physics == "pybullet-aero")
        trajs = [t.trajectory() for t in tasks]
        model = None if s.controller == "pid" else load_model(s.physics, s.model)
        cfg = replace(mppi_cfg, q=s.q_preset) if s.controller == "mppi" else mppi_cfg
        res = evaluate(s.physics, s.controller, trajs, model=model, mppi_cfg=cfg, device=device, progress=progress,
                       max_duration_s=max_duration_s, compile=compile)
        df = res.episodes.assign(**asdict(s), task=[t.kind for t in tasks], speed=[t.speed for t in tasks],
                                 height=[t.height for t in tasks])
        frames.append(df)
        times.append({**asdict(s), "wall_s": res.wall_s, "n_episodes": n_episodes})
        print(f"{s.physics:14s} {s.controller:4s} {s.model:12s} {s.q_preset:10s} pos {df.pos_err.mean():.4f} m  "
              f"rot {df.rot_err.mean():.4f} rad  crash {df.crashed.mean():.2f}  {res.wall_s:6.1f} s", flush=True)
        if trace_dir is not None:
            i = first_figure8(tasks)
            path = Path(trace_dir) / f"{s.physics}-{s.model}-{s.controller}-{s.q_preset}.npz"
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.stem + ".tmp.npz")
            n = int(np.sum(res.flight.t <= res.episodes.duration_s[i] + 1e-9))  # the metrics window
            np.savez_compressed(tmp, t=res.flight.t[:n], states=res.flight.states[:n, i], rpm=res.flight.rpm[:n - 1, i],
                                ref=res.ref[:n, i], duration=trajs[i].duration)
            tmp.replace(path)
    return pd.concat(frames, ignore_index=True), pd.DataFrame(times)
