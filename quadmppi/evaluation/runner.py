"""Closed-loop evaluation (the paper's §4.3 and Table 1): any controller, any model, any trajectory."""

from __future__ import annotations

import time
from collections.abc import Callable, Collection, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import pandas as pd
import torch

from quadmppi.control.cost import Q_PRESETS
from quadmppi.control.mppi import MPPIConfig
from quadmppi.control.pid import PIDGains, default_gains
from quadmppi.control.tracker import Controller, MPPITracker, PIDTracker
from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.core.io import atomic_write
from quadmppi.core.params import DT_CTRL
from quadmppi.core.state import DroneState
from quadmppi.evaluation.cache import SetupCache, input_hash
from quadmppi.models.base import DynamicsModel
from quadmppi.models.registry import LEARNED_NAMES, NO_MODEL, models_for
from quadmppi.sim import get_physics, make_sim
from quadmppi.sim.rollout import Flight, fly
from quadmppi.tasks.families import TaskSpec, sample_tasks
from quadmppi.tasks.trajectories import Trajectory, reference, stack_samples

if TYPE_CHECKING:
    from quadmppi.core.executor import Executor

EVAL_SEED = 12345
"""Seed of the evaluation task draw (the dataset uses 0)."""


def eval_tasks(n: int = 100, seed: int = EVAL_SEED, low_altitude: bool = False) -> list[TaskSpec]:
    """The seeded evaluation set: lines and figure-8s at 0.5–1.5 m/s (heights 5–30 cm if low_altitude)."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(f"seed={seed!r} must be an integer ≥ 0 (the evaluation task draw)")
    return sample_tasks(n, np.random.default_rng(seed), low_altitude_fraction=1.0 if low_altitude else 0.0)


def tracking_metrics(pos: np.ndarray, rot: np.ndarray, ref: np.ndarray,
                     mask: np.ndarray | None = None) -> dict[str, np.ndarray]:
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


def mean_abs_delta_u(rpm: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Chatter: the mean over control steps and motors of |u_k − u_{k−1}| (RPM per step).

    ``rpm`` (S, …, 4) are the commands in time order; ``mask`` (S, …) selects the commands of each
    series (a step counts where it and the one before are selected). Returns shape (…); NaN where
    fewer than two commands are selected.
    """
    rpm = np.asarray(rpm, dtype=float)
    mask = np.ones(rpm.shape[:-1], bool) if mask is None else np.asarray(mask, bool)
    both = mask[1:] & mask[:-1]
    du = np.abs(np.diff(rpm, axis=0)).mean(-1)
    n = both.sum(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, (du * both).sum(0) / np.maximum(n, 1), np.nan)


def control_quality(rpm: np.ndarray, rot: np.ndarray, mask: np.ndarray, max_rpm: float,
                    crashed: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per-episode control quality from a flight's commands and attitudes.

    ``rpm`` (S, E, 4) applied from t_k to t_{k+1}, ``rot`` (S+1, E, 3, 3) body→world, ``mask`` (S+1, E)
    the samples in each episode's metrics window, ``crashed`` (S+1, E) the crash flags (None: no crash): the
    commands count while the drone flies, up to the one that led into its crash (a wreck's commands are not
    control). Returns ``du_mean`` (mean |Δu| per step, RPM: see :func:`mean_abs_delta_u`),
    ``motor_limit_frac`` (fraction of those control steps in which a motor sits at 0 or MAX_RPM) and
    ``tilt_max`` (peak angle between body z and world z over the window, rad).
    """
    cmd = mask[1:] if crashed is None else mask[1:] & ~crashed[:-1]  # command k leads to sample k + 1
    at_limit = ((rpm <= 0.0) | (rpm >= max_rpm * (1 - 1e-9))).any(-1)
    n = np.maximum(cmd.sum(0), 1)
    tilt = np.arccos(np.clip(rot[..., 2, 2], -1.0, 1.0))
    return {"du_mean": mean_abs_delta_u(rpm, cmd), "motor_limit_frac": (at_limit & cmd).sum(0) / n,
            "tilt_max": np.where(mask, tilt, 0.0).max(0)}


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
    controller: str | Controller,
    trajectories: list[Trajectory],
    model: DynamicsModel | None = None,
    mppi_cfg: MPPIConfig | None = None,
    q: str | npt.ArrayLike = "controlled",
    device: str = "cpu",
    progress: bool = True,
    tail_s: float = 0.5,
    max_duration_s: float | None = None,
    compile: bool = False,
    pid_gains: PIDGains | None = None,
    drone_ids: Sequence[int] | None = None,
    sim_seed: int = 0,
) -> EvalResult:
    """Fly every trajectory once (one drone each, all in one batch) from hover at its start.

    controller: 'pid' or 'mppi' (with ``model``), or any :class:`~quadmppi.control.tracker.Controller` object (then
    ``model``, ``mppi_cfg``, ``q``, ``compile`` and ``pid_gains`` are unused; its ``step_ms``, where it keeps one, gives
    ``ms_per_step``, its ``horizon`` the reference grid's length beyond the window). Each episode's metrics cover
    t ∈ [0, duration + tail_s],
    cut at ``max_duration_s`` when given; MPPI drops an episode from its batch when its window ends
    (the drone hovers on at HOVER_RPM outside the metrics), so the work is the sum of the episodes'
    lengths, not the longest times E. ``ms_per_step`` is the median wall time of an MPPI call over
    all E episodes, divided by E (batch-amortised ms per episode and control step). ``compile``
    fuses MPPI's horizon step with torch.compile. ``q`` is the Q of MPPI's eq. (3) cost (a preset name,
    a 12-vector diagonal or a 12×12 matrix).
    A crash freezes that drone (its error keeps counting) and never stops the others; MPPI drops a crashed
    episode from its batch at the next control step (the wreck gets HOVER_RPM; its commands leave the
    control-quality metrics, :func:`control_quality`), so a crash costs no more rollouts.
    The PID flies with ``pid_gains`` (default: ``default_gains(Physics.pid_inner_hz)``) and,
    where the physics asks for it (``Physics.pid_inner_hz``), its attitude loop at the physics rate.
    ``drone_ids`` are the simulated drones' indices (``Simulator``; default 0 … E − 1): ``[i]`` flies episode i
    of a larger batch alone, on the same drone with the same gusts, estimate noise and MPPI sampling noise.
    ``sim_seed`` seeds the simulator's draws (``Simulator``: drone i of episode 0 draws from ``[sim_seed, 0, ·, i]``);
    the default 0 is the evaluation's own.
    """
    custom = not isinstance(controller, str)
    if custom and not all(hasattr(controller, a) for a in ("reset", "command", "inner_loop")):
        raise ConfigError(f"controller={controller!r:.80} is neither 'pid', 'mppi' nor a Controller (reset, command, "
                          "inner_loop)")
    if not custom and controller not in ("pid", "mppi"):
        raise ConfigError(f"controller={controller!r} unknown; allowed: ('pid', 'mppi') or a Controller object")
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
    first = stack_samples(trajectories, np.zeros(1))  # (1, E, ·)
    start = DroneState.hover(first.pos[0], first.yaw[0])
    sim = make_sim(physics, E, drone_ids=drone_ids, seed=sim_seed)
    ctrl: Controller
    if custom:
        ctrl = controller
    elif controller == "pid":
        ph = get_physics(physics)
        ctrl = PIDTracker(sim.params, pid_gains or default_gains(ph.pid_inner_hz), inner_hz=ph.pid_inner_hz)
    else:
        # a model of each drone (the oracle of a random family) binds; episode e of the batch draws MPPI's noise
        # from cfg.seed + its drone id: a drone flown alone (drone_ids=[i]) gets the noise of episode i of the
        # batch, as it gets its draws, gusts and estimate noise
        ctrl = MPPITracker(model.for_drones(sim.drone_effects), cfg, q=q, params=sim.params, device=device,
                           compile=compile, seeds=[cfg.seed + i for i in sim.drone_ids])
    ctrl.reset(start, trajectories, durations)

    def policy(k: int, state: DroneState) -> np.ndarray:
        return ctrl.command(state, k * DT_CTRL)

    t0 = time.perf_counter()
    with torch.inference_mode():
        try:
            flight = fly(sim, start, policy, n_steps, progress=progress, inner=ctrl.inner_loop)
        finally:
            sim.close()
    wall = time.perf_counter() - t0
    # the metrics' references, sampled as the controllers sample theirs (on the grid that reaches MPPI's horizon)
    horizon = int(getattr(ctrl, "horizon", 0)) if custom else (cfg.T if controller == "mppi" else 0)
    times = np.arange(n_steps + 1 + horizon) * DT_CTRL
    ref = np.stack([reference(tr, times) for tr in trajectories], axis=1)[: n_steps + 1]  # (S+1, E, 12)
    mask = flight.t[:, None] <= durations[None, :] + 1e-9
    rot = rotations.quat_to_matrix(flight.states[..., 3:7])
    m = tracking_metrics(flight.pos, rot, ref, mask)
    m |= control_quality(flight.rpm, rot, mask, sim.params.max_rpm, flight.crashed)
    crashed = (flight.crashed & mask).any(0)
    df = pd.DataFrame({"episode": np.arange(E), **m, "crashed": crashed, "duration_s": durations})
    step_ms: list[float] = []
    if isinstance(ctrl, MPPITracker):
        df["nonfinite_samples"] = ctrl.nonfinite
        step_ms = ctrl.step_ms
    elif custom:
        step_ms = list(getattr(ctrl, "step_ms", []))
    df["ms_per_step"] = float(np.median(step_ms)) / E if step_ms else np.nan
    return EvalResult(df, flight, ref, wall)


TABLE1_COLUMNS = ("physics", "model", "controller", "q_preset", "n_episodes", "pos_err_mean", "pos_err_std",
                  "rot_err_mean", "rot_err_std", "crash_rate", "ms_per_step", "pos_err_median", "pos_err_ci_lo",
                  "pos_err_ci_hi", "rot_err_median", "rot_err_ci_lo", "rot_err_ci_hi", "du_mean",
                  "motor_limit_frac", "tilt_max")
"""The columns of ``results/table1.csv`` (docs/design.md): the paper's mean ± std, then the median
and the 95 % bootstrap interval of the mean of each error, then control quality (mean |Δu| per step in
RPM, the fraction of steps at a motor limit, the peak tilt in rad; :func:`control_quality`);
:func:`summarize` gives more."""


def summarize(episodes: pd.DataFrame,
              keys: Sequence[str] = ("physics", "model", "controller", "q_preset")) -> pd.DataFrame:
    """Table 1 rows (docs/design.md) from per-episode metrics, one per setup (``keys``), in order of appearance.

    Columns: the keys; n_episodes; pos_err_mean, pos_err_std (sample std, ddof 1), rot_err_mean,
    rot_err_std; crash_rate; ms_per_step (median); pos_rmse (mean), pos_max (max); du_mean (mean),
    motor_limit_frac (mean), tilt_max (max over episodes) where the episodes have them; then
    pos_err_median, pos_err_ci_lo, pos_err_ci_hi and rot_err_median, rot_err_ci_lo, rot_err_ci_hi:
    the median over episodes and the 95 % percentile bootstrap interval of the mean
    (``evaluation.stats.bootstrap_ci``, 2000 resamples, seed ``stats.BOOTSTRAP_SEED``; NaN dropped).
    """
    from quadmppi.evaluation.stats import BOOTSTRAP_SEED, bootstrap_ci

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
        **{c: (c, how) for c, how in (("du_mean", "mean"), ("motor_limit_frac", "mean"), ("tilt_max", "max"))
           if c in episodes.columns},
    ).reset_index()
    if "nonfinite_samples" in episodes.columns:  # MPPI rollout samples whose cost was NaN/inf (0: none)
        out["nonfinite_samples"] = g["nonfinite_samples"].sum().to_numpy()
    for m in ("pos_err", "rot_err"):
        out[f"{m}_median"] = g[m].median().to_numpy()
        ci = [bootstrap_ci(v.to_numpy(), level=0.95, seed=BOOTSTRAP_SEED) for _, v in g[m]]
        out[f"{m}_ci_lo"] = [c[0] for c in ci]
        out[f"{m}_ci_hi"] = [c[1] for c in ci]
    return out


# -- the Table 1 run ------------------------------------------------------------------------------


SEARCHED = "searched"
"""The ``q_preset`` of a row flown with the settings a search found (``quadmppi.tune``): K, T, σ, ESS and Q
read from ``<searched_dir>/<physics>-<model>.json``, everything else as the table's ``mppi_cfg``."""


def _read_result(path: Path) -> dict:
    """A search result file (``quadmppi.tune``'s JSON) as a dict; ConfigError names an unreadable file."""
    import json

    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ConfigError(f"{path} is not a search result of quadmppi.tune ({type(e).__name__}: {e})") from e


def search_base(result: dict) -> str:
    """The Q preset a search result (``quadmppi.tune``'s JSON, loaded) scaled: its hand-tuned peer.

    Results written before the search recorded it scaled "controlled".
    """
    base = result.get("search", {}).get("base_preset", "controlled")
    if base not in Q_PRESETS:
        raise ConfigError(f"search result of {result.get('physics')}-{result.get('model')}: base_preset={base!r} "
                          f"unknown; allowed: {tuple(Q_PRESETS)}")
    return base


def search_bases(setups: Sequence[Setup], searched_dir: str | Path) -> list[Setup]:
    """For each searched setup, the setup of its hand-tuned peer (same physics, model, MPPI; the search's base preset).

    Table 1 flies these on the whole evaluation set beside the searched rows, so that the two are paired over the
    same episodes. ConfigError names a missing or unreadable result file.
    """
    out = []
    for s in setups:
        result = _read_result(Path(searched_dir) / f"{s.physics}-{s.model}.json")
        peer = Setup(s.physics, s.model, "mppi", search_base(result))
        if peer not in out:
            out.append(peer)
    return out


def searched_settings(path: str | Path, base: MPPIConfig, physics: str, model: str) -> tuple[MPPIConfig, list[float]]:
    """The MPPI settings of the search result at ``path`` and its Q diagonal.

    The searched K, T, σ, ESS on the settings the search held fixed (its ``fixed``: the rate weight, noise
    colour, … of ``EXTENDED_MPPI`` when it ran), so that the row flies what the search found even after
    ``EXTENDED_MPPI``
    changed; a result without ``fixed`` (written before it was recorded) takes them from ``base``.
    ConfigError names the file when it is missing, unreadable, for another physics × model, or lacks a field.
    """
    from dataclasses import replace

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"no search result {path} for {physics}-{model} (run `make tune` or "
                          f"`python -m quadmppi.tune --physics {physics} --model {model}`)")
    res = _read_result(path)
    try:
        best = res["best"]
        got = (res["physics"], res["model"])
        fixed = {k: tuple(v) if isinstance(v, list) else v for k, v in res.get("fixed", {}).items()}
        cfg = replace(base, **fixed, K=int(best["K"]), T=int(best["T"]), sigma=float(best["sigma"]),
                      ess=float(best["ess"]))
        q = [float(v) for v in best["q_diag"]]
    except (ValueError, KeyError, TypeError) as e:
        raise ConfigError(f"{path} is not a search result of quadmppi.tune ({type(e).__name__}: {e})") from e
    if got != (physics, model):
        raise ConfigError(f"{path} holds the search of {got[0]}-{got[1]}, not {physics}-{model}")
    if len(q) != 12:
        raise ConfigError(f"{path}: best.q_diag has {len(q)} values; Q's diagonal has 12")
    return cfg, q


@dataclass(frozen=True)
class Setup:
    """One row of Table 1."""

    physics: str
    model: str
    """'none' for the PID, else a model name (analytical, mlp-paper, mlp-residual, oracle)."""
    controller: str
    q_preset: str


def table_setups(physics_list: Iterable[str], presets: Sequence[str], learned: Iterable[str] = LEARNED_NAMES,
                 preset_models: Collection[str] | None = None) -> list[Setup]:
    """Every physics × controller.

    The first preset for all MPPI models of that physics (the model registry's ``models_for``), the
    other presets for ``preset_models`` (default: all models).
    """
    out = []
    for ph in physics_list:
        models = models_for(ph, tuple(learned))
        out.append(Setup(ph, NO_MODEL, "pid", NO_MODEL))
        for i, q in enumerate(presets):
            for m in models:
                if i == 0 or preset_models is None or m in preset_models:
                    out.append(Setup(ph, m, "mppi", q))
    return out


SETUP_COST = {"pid": 0.1, "analytical": 1.0, "oracle": 1.2, "mlp-paper": 2.2, "mlp-residual": 2.2}
"""Relative wall time of a setup by model (the PID by controller), from notebook 03's per-setup times: what an
executor that runs setups side by side starts first (costliest first). Only the order depends on it, never a result."""


def setup_cost(s: Setup) -> float:
    """The relative cost of a setup (:data:`SETUP_COST`; 1 for a model it does not list)."""
    return SETUP_COST["pid"] if s.controller == "pid" else SETUP_COST.get(s.model, 1.0)


def generalisation_setups(setups: Iterable[Setup], models: Collection[str]) -> list[Setup]:
    """The setups flown on the generalisation set: every PID row and the MPPI rows with a model in ``models``."""
    return [s for s in setups if s.controller == "pid" or s.model in models]


def first_figure8(tasks: list[TaskSpec]) -> int:
    """Index of the first figure-8 task (the episode whose trace is plotted)."""
    return next((i for i, t in enumerate(tasks) if t.kind == "figure8"), 0)


TASK_SETS = ("eval", "gen-tune", "gen-report", "slow-tune", "slow-report")
"""Task sets of :func:`run_table`: the evaluation set (Table 1), the two halves of the generalisation set and the
two halves of its slow, smooth family (``tasks.generalisation.slow_tasks``)."""


def task_set_trajectories(name: str, n: int, seed: int, physics: str) -> tuple[list[Trajectory], dict[str, list]]:
    """The trajectories of a task set (:data:`TASK_SETS`; 'eval' drawn with ``seed``) and their per-episode columns."""
    if name == "eval":
        tasks = eval_tasks(n, seed, low_altitude=get_physics(physics).low_altitude)
        cols = {"task": [t.kind for t in tasks], "speed": [t.speed for t in tasks], "height": [t.height for t in tasks]}
        return [t.trajectory() for t in tasks], cols
    if name not in TASK_SETS:
        raise ConfigError(f"task_set={name!r} unknown; allowed: {TASK_SETS}")
    from quadmppi.tasks.generalisation import gen_tasks, slow_tasks

    family, split = name.split("-")
    gen = (gen_tasks if family == "gen" else slow_tasks)(n, split)
    cols = {"task": [t.shape for t in gen], "start": [t.start for t in gen], "speed": [t.speed for t in gen],
            "height": [t.height for t in gen]}
    return [t.trajectory() for t in gen], cols


@dataclass(frozen=True)
class TableRun:
    """One group of rows for :func:`run_tables`: setups flown on the same episodes with the same MPPI settings."""

    setups: Sequence[Setup]
    n_episodes: int
    """Episodes of the task set, the first ``n_episodes`` of its seeded draw."""
    mppi_cfg: MPPIConfig
    trace_dir: str | Path | None = None
    """Where the first figure-8 episode of each setup is saved (None: nowhere)."""


def run_table(
    setups: list[Setup],
    load_model: Callable[[str, str], DynamicsModel],
    n_episodes: int,
    mppi_cfg: MPPIConfig,
    seed: int = EVAL_SEED,
    trace_dir: str | Path | None = None,
    device: str = "cpu",
    progress: bool = True,
    max_duration_s: float | None = None,
    compile: bool = False,
    task_set: str = "eval",
    executor: str | Executor = "serial",
    searched_dir: str | Path | None = None,
    sim_seed: int = 0,
    cache: SetupCache | None = None,
    setup_lines: bool = True,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Evaluate every setup on a seeded task set.

    ``task_set``: 'eval' (Table 1's set, drawn with ``seed``, at low altitude where the physics says
    so) or a half of the generalisation set ('gen-tune', 'gen-report') or of its slow family ('slow-tune',
    'slow-report'; ``seed`` unused).
    ``load_model(physics, name)`` returns a dynamics model. Returns (per-episode metrics, wall time per
    setup). With ``trace_dir`` the first figure-8 episode of each setup is saved as
    ``<physics>-<model>-<controller>-<q_preset>.npz`` (t, states, rpm, ref over its metrics window).
    ``executor``: where the setups run, one task each (``core.executor``: 'serial', 'processes', 'ray' or an
    Executor; the same numbers either way); results and traces come back here, each setup's line is
    printed when it is done, the tables are in setup order. A setup that raises: the serial default
    stops there; with 'processes' or 'ray' the others complete and ``TasksFailed`` names the failed
    setups, its ``episodes`` / ``times`` holding the others. A setup whose ``q_preset`` is
    :data:`SEARCHED` flies the search result in ``searched_dir`` (:func:`searched_settings`). ``sim_seed``: the
    simulator's seed, which draws the drones of a randomised physics and every world's gusts and estimate noise
    (:func:`evaluate`; the default 0 shares drones with the dataset's episode 0, docs/decisions.md).
    ``cache``, ``setup_lines``: as for :func:`run_tables`.
    """
    from quadmppi.core.executor import TasksFailed

    try:
        return run_tables([TableRun(setups, n_episodes, mppi_cfg, trace_dir)], load_model, seed=seed, device=device,
                          progress=progress, max_duration_s=max_duration_s, compile=compile, task_set=task_set,
                          executor=executor, searched_dir=searched_dir, sim_seed=sim_seed, cache=cache,
                          setup_lines=setup_lines)[0]
    except TasksFailed as e:  # the other setups completed: their rows go with the error
        e.episodes, e.times = e.tables[0]
        raise


def run_tables(
    runs: Sequence[TableRun],
    load_model: Callable[[str, str], DynamicsModel],
    seed: int = EVAL_SEED,
    device: str = "cpu",
    progress: bool = True,
    max_duration_s: float | None = None,
    compile: bool = False,
    task_set: str = "eval",
    executor: str | Executor = "serial",
    searched_dir: str | Path | None = None,
    sim_seed: int = 0,
    cache: SetupCache | None = None,
    setup_lines: bool = True,
) -> list[tuple[pd.DataFrame, pd.DataFrame]]:
    """:func:`run_table` for several groups of setups in one map of the executor: (episodes, times) per group.

    Each group's tables are those ``run_table`` gives for it alone (each setup is one task, whatever else
    runs); one map instead of one per group lets the workers start once, keep what they compiled, and
    take the next group's setups while another group's longest setup ends. ``TasksFailed`` carries
    ``tables``, the completed setups' (episodes, times) per group. ``cache`` (``evaluation.cache``): a setup
    whose key is unchanged is read back instead of flown (its wall time is the one it was flown in), a flown
    one is stored. ``setup_lines``: a progress line per finished setup (``core.progress``: setup k of N, its
    episodes and wall time, the time left), for the terminal.
    """
    from dataclasses import asdict

    from quadmppi.core.executor import TasksFailed, using_executor
    from quadmppi.core.progress import Eta, duration, progress_line

    if task_set not in TASK_SETS:
        raise ConfigError(f"task_set={task_set!r} unknown; allowed: {TASK_SETS}")
    items = [(g, s) for g, r in enumerate(runs) for s in r.setups]
    costs = [setup_cost(s) * runs[g].n_episodes for g, s in items]

    def key_parts(k: int, settings: dict) -> dict:
        g, s = items[k]
        searched = Path(searched_dir) / f"{s.physics}-{s.model}.json" \
            if s.q_preset == SEARCHED and searched_dir is not None else None
        return cache.key_parts(s, settings, task_set=task_set, n_episodes=runs[g].n_episodes, seed=seed,
                               sim_seed=sim_seed, device=device,
                               mppi_cfg=asdict(runs[g].mppi_cfg) if s.controller == "mppi" else None,
                               compile=compile, max_duration_s=max_duration_s, trace=runs[g].trace_dir is not None,
                               searched=None if searched is None else input_hash(searched))

    def one(item: tuple[int, Setup]) -> tuple[pd.DataFrame, float, dict[str, list], dict | None]:
        g, s = item
        n_episodes, mppi_cfg, trace_dir = runs[g].n_episodes, runs[g].mppi_cfg, runs[g].trace_dir
        trajs, cols = task_set_trajectories(task_set, n_episodes, seed, s.physics)
        model = None if s.controller == "pid" else load_model(s.physics, s.model)
        cfg, q = mppi_cfg, (s.q_preset if s.controller == "mppi" else "controlled")  # the MPPI cost's Q preset
        if s.controller == "mppi" and s.q_preset == SEARCHED:
            if searched_dir is None:
                raise ConfigError(f"setup {s} flies a search result: give run_table searched_dir")
            cfg, q = searched_settings(Path(searched_dir) / f"{s.physics}-{s.model}.json", mppi_cfg, s.physics,
                                       s.model)
        res = evaluate(s.physics, s.controller, trajs, model=model, mppi_cfg=cfg, q=q, device=device,
                       progress=progress, max_duration_s=max_duration_s, compile=compile, sim_seed=sim_seed)
        trace = None
        if trace_dir is not None:
            i = cols["task"].index("figure8") if "figure8" in cols["task"] else 0
            n = int(np.sum(res.flight.t <= res.episodes.duration_s[i] + 1e-9))  # the metrics window
            trace = {"t": res.flight.t[:n], "states": res.flight.states[:n, i], "rpm": res.flight.rpm[:n - 1, i],
                     "ref": res.ref[:n, i], "duration": trajs[i].duration}
        return res.episodes, res.wall_s, cols, trace

    frames: dict[int, pd.DataFrame] = {}  # by item index: the tables come out in setup order whatever the
    times: dict[int, dict] = {}  # order in which the executor hands the results back

    eta = Eta(sum(costs))
    parts: dict[int, dict] = {}

    def collect(k: int, out: tuple[pd.DataFrame, float, dict[str, list], dict | None], cached: bool = False) -> None:
        (g, s), (episodes, wall_s, cols, trace) = items[k], out
        if cache is not None and not cached:
            cache.put(parts[k], out)
        df = episodes.assign(**asdict(s), **cols)
        frames[k] = df
        times[k] = {**asdict(s), "wall_s": wall_s, "n_episodes": runs[g].n_episodes}
        print(f"{s.physics:14s} {s.controller:4s} {s.model:12s} {s.q_preset:10s} pos {df.pos_err.mean():.4f} m  "
              f"rot {df.rot_err.mean():.4f} rad  crash {df.crashed.mean():.2f}  {wall_s:6.1f} s", flush=True)
        eta.done(costs[k], free=cached)
        if setup_lines:
            how = "read back from the cache" if cached else f"flown in {duration(wall_s)}"
            progress_line(f"setup {len(frames)} of {len(items)} ({s.physics} {s.controller} {s.model} {s.q_preset}, "
                          f"{runs[g].n_episodes} episodes) {how}; {eta.summary()}")
        if trace is not None:
            path = Path(runs[g].trace_dir) / f"{s.physics}-{s.model}-{s.controller}-{s.q_preset}.npz"
            atomic_write(path, lambda tmp, trace=trace: np.savez_compressed(tmp, **trace))

    def tables() -> list[tuple[pd.DataFrame, pd.DataFrame]]:
        out = []
        for g in range(len(runs)):
            ks = [k for k in sorted(frames) if items[k][0] == g]
            out.append((pd.concat([frames[k] for k in ks], ignore_index=True) if ks else pd.DataFrame(),
                        pd.DataFrame([times[k] for k in ks])))
        return out

    try:
        with using_executor(executor) as ex:
            todo, hits = list(range(len(items))), {}
            if cache is not None:
                settings = ex.task_settings()
                parts.update({k: key_parts(k, settings) for k in todo})
                hits = {k: cache.get(parts[k]) for k in todo}
                todo = [k for k in todo if hits[k] is None]
                for k in sorted(set(hits) - set(todo)):
                    collect(k, hits[k], cached=True)
            ex.map(one, [items[k] for k in todo], [" ".join(asdict(items[k][1]).values()) for k in todo],
                   on_result=lambda i, out: collect(todo[i], out), cost=[costs[k] for k in todo])
    except TasksFailed as e:  # the other setups completed: their rows go with the error
        if cache is None:
            e.tables = tables()
            raise
        # the executor counted the setups it flew: name them by their place among all, the read-back ones included
        from quadmppi.core.executor import TaskFailure

        results = [hits.get(k) for k in range(len(items))]
        for i, r in enumerate(e.results):
            results[todo[i]] = r
        err = TasksFailed([TaskFailure(todo[f.index], f.label, f.error, f.traceback) for f in e.failures], results)
        err.tables = tables()
        raise err from e
    return tables()
