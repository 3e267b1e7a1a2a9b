"""The bootstrap dataset (the paper's §4.1): PID flights of drone formations, stored as parquet.

One row per drone per 48 Hz sample: episode, drone, t, the state, the RPM applied from t to
t + Δt, the eq. (2) labels a_t = (q̇_{t+1} − q̇_t)/Δt (linear: world frame; angular: body rates)
and the task parameters. The last sample of each flight (which has no label) and everything from
a crash on are dropped. ``data/<physics>.json`` holds the metadata and the split by episode.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

import quadmppi
from quadmppi.control.pid import PIDController, default_gains
from quadmppi.core.constants import LOW_ALTITUDE_M
from quadmppi.core.errors import ConfigError
from quadmppi.core.executor import Executor, ProcessExecutor, using_executor
from quadmppi.core.io import atomic_write, atomic_write_text, file_hash, git_commit
from quadmppi.core.params import DT_CTRL
from quadmppi.core.state import DroneState
from quadmppi.core.validation import check_fields
from quadmppi.sim import Simulator, get_physics, make_sim
from quadmppi.sim.rollout import Flight, fly
from quadmppi.tasks.families import TaskSpec, sample_tasks
from quadmppi.tasks.trajectories import stack_samples

STATE_COLS = ["x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "vz", "wx", "wy", "wz"]
"""Flat state columns [pos, quat (x, y, z, w), vel (world), ang_vel (body)] (SI units)."""
RPM_COLS = ["rpm0", "rpm1", "rpm2", "rpm3"]
LABEL_COLS = ["ax", "ay", "az", "dwx", "dwy", "dwz"]
"""Eq. (2) labels: world linear acceleration (m/s²) and body angular acceleration (rad/s²)."""
REF_COLS = ["xd", "yd", "zd"]
"""The PID's desired position at t (world, m)."""
TASK_COLS = ["task", "speed", "height", "scale", "noisy"]
COLUMNS = ["episode", "drone", "t", *STATE_COLS, "roll", "pitch", "yaw", *RPM_COLS, *LABEL_COLS, *REF_COLS, *TASK_COLS]
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class DatasetConfig:
    """How a dataset is generated; stored in its metadata."""

    physics: str = "explicit"
    """A registered physics name (``quadmppi.sim.PHYSICS_NAMES``, or a staged one: ``STAGED_PHYSICS``, where
    ``register_physics`` puts a world plug-in)."""
    n_episodes: int = 100
    """Episodes (one task each)."""
    n_drones: int = 27
    """Drones per episode, flown in a staggered 3×3×3 formation (27) or its first n_drones slots."""
    seed: int = 0
    """Seed of the task draw and the exploration noise."""
    exploration_noise: float = 0.05
    """Std of the band-limited RPM noise added to the PID's commands, as a fraction of HOVER_RPM."""
    noisy_fraction: float = 0.5
    """Fraction of drones (every other one) whose RPM carry exploration noise; 0 is the paper's setting."""
    noise_bandwidth_hz: float = 4.0
    """Corner frequency of the first-order low-pass that shapes the exploration noise (Hz)."""
    low_altitude_fraction: float | None = None
    """Fraction of episodes flown at 5–30 cm (ground effect in the data); None: the physics' own
    (``Physics.dataset_low_altitude_fraction``: 0.5 for a low-altitude physics, else 0)."""
    spacing: float = 0.6
    """Horizontal spacing of the formation (m); layers are 0.2 m apart (0.08 m at low altitude)."""
    val_fraction: float = 0.1
    test_fraction: float = 0.1

    def __post_init__(self) -> None:
        if not isinstance(self.physics, str):
            raise ConfigError(f"physics={self.physics!r} must be a registered physics name")
        get_physics(self.physics)  # the registries as they are now (register_physics adds to them); names the allowed
        if self.low_altitude_fraction is None:
            object.__setattr__(self, "low_altitude_fraction", get_physics(self.physics).dataset_low_altitude_fraction)
        for name in ("n_episodes", "n_drones"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"{name}={v!r} must be an integer ≥ 1")
        if self.n_drones > 27:
            raise ConfigError(f"n_drones={self.n_drones} must be ≤ 27 (the 3×3×3 formation)")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer) or self.seed < 0:
            raise ConfigError(f"seed={self.seed!r} must be an integer ≥ 0")
        check_fields(self)  # every other number finite and a number (NaN, inf, bools, strings refused)
        for name in ("exploration_noise", "noisy_fraction", "low_altitude_fraction", "val_fraction", "test_fraction"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
                raise ConfigError(f"{name}={v!r} must be a number in [0, 1]")
        if self.val_fraction + self.test_fraction >= 1.0:
            raise ConfigError("val_fraction + test_fraction must be < 1")
        if not self.noise_bandwidth_hz > 0 or not self.spacing > 0:
            raise ConfigError("noise_bandwidth_hz and spacing must be > 0")


def formation_offsets(n: int, spacing: float, layer: float) -> np.ndarray:
    """Offsets (n, 3) (m) of a 3×3×3 formation.

    Each layer is shifted by a third of the spacing so no drone is directly above another.
    """
    i, j, k = np.meshgrid(np.arange(3), np.arange(3), np.arange(3), indexing="ij")
    off = np.stack([(i - 1) * spacing + k * spacing / 3, (j - 1) * spacing + k * spacing / 3, k * layer], -1)
    return off.reshape(-1, 3)[:n]


def _band_limited_noise(rng: np.random.Generator, n_steps: int, n: int, std: float, bandwidth: float) -> np.ndarray:
    """First-order low-pass filtered white noise (n_steps, n, 4) with stationary std ``std``."""
    a = np.exp(-2 * np.pi * bandwidth * DT_CTRL)
    white = rng.normal(size=(n_steps, n, 4)) * std * np.sqrt(1 - a * a)
    out = np.empty_like(white)
    out[0] = rng.normal(size=(n, 4)) * std
    for k in range(1, n_steps):
        out[k] = a * out[k - 1] + white[k]
    return out


def noisy_drones(n: int, fraction: float) -> np.ndarray:
    """Which of n drones fly with exploration noise: round(fraction·n) of them, spread evenly."""
    m = int(round(fraction * n))
    out = np.zeros(n, dtype=bool)
    if m:
        out[np.floor(np.arange(m) * n / m + n / (2 * m)).astype(int)] = True
    return out


def fly_episode(cfg: DatasetConfig, task: TaskSpec, episode: int, sim: Simulator | None = None) -> pd.DataFrame:
    """Fly one episode with the PID and return its rows (see the module docstring)."""
    rng = np.random.default_rng([cfg.seed, episode])
    low = task.height < LOW_ALTITUDE_M
    offsets = formation_offsets(cfg.n_drones, cfg.spacing, 0.08 if low else 0.2)
    trajs = [task.trajectory(o) for o in offsets]
    n_steps = int(np.ceil((max(t.duration for t in trajs) + 0.5) / DT_CTRL))
    times = np.arange(n_steps + 1) * DT_CTRL
    ref = stack_samples(trajs, times)  # (S+1, N, ·)
    pos_d, vel_d, acc_d, yaw_d = ref.pos, ref.vel, ref.acc, ref.yaw
    noisy = noisy_drones(cfg.n_drones, cfg.noisy_fraction)
    sim = sim or make_sim(cfg.physics, cfg.n_drones, seed=cfg.seed)
    if sim.seed != cfg.seed:
        raise ConfigError(f"the simulator's seed {sim.seed} is not the dataset's seed {cfg.seed} (the seed draws "
                          "the effects)")
    ph = get_physics(cfg.physics)
    pid = PIDController(cfg.n_drones, sim.params, default_gains(ph.pid_inner_hz), inner_hz=ph.pid_inner_hz)
    noise = _band_limited_noise(rng, n_steps, cfg.n_drones, cfg.exploration_noise * sim.params.hover_rpm,
                                cfg.noise_bandwidth_hz) * noisy[None, :, None]

    def policy(k: int, state: DroneState) -> np.ndarray:
        rpm = pid.compute(state, pos_d[k], vel_d[k], acc_d[k], yaw_d[k])
        return rpm + noise[k]

    # the episode index, not the simulator's count of resets, picks the drones' effects (a worker's simulator
    # flies whichever episodes it is given)
    flight = fly(sim, DroneState.hover(pos_d[0], yaw_d[0]), policy, n_steps,
                 inner=pid.inner_loop, episode=episode)
    return flight_rows(flight, episode, task, noisy, pos_d)


def flight_rows(flight: Flight, episode: int, task: TaskSpec, noisy: np.ndarray, pos_d: np.ndarray) -> pd.DataFrame:
    """Rows of a flight: labelled samples t_0..t_{S−1} of each drone up to (excluding) a crash."""
    from quadmppi.core import rotations

    x, rpm = flight.states, flight.rpm
    s, n = rpm.shape[:2]
    acc = (x[1:, :, 7:10] - x[:-1, :, 7:10]) / DT_CTRL
    ang = (x[1:, :, 10:13] - x[:-1, :, 10:13]) / DT_CTRL
    ok = ~(flight.crashed[1:] | flight.crashed[:-1])
    ok = np.cumprod(ok, axis=0).astype(bool)  # nothing after the first crash
    rpy = rotations.quat_to_rpy(x[:-1, :, 3:7])
    data = {
        "episode": np.full((s, n), episode, dtype=np.int32),
        "drone": np.broadcast_to(np.arange(n, dtype=np.int32), (s, n)),
        "t": np.broadcast_to(flight.t[:-1, None], (s, n)),
    }
    for i, c in enumerate(STATE_COLS):
        data[c] = x[:-1, :, i]
    for i, c in enumerate(["roll", "pitch", "yaw"]):
        data[c] = rpy[..., i]
    for i, c in enumerate(RPM_COLS):
        data[c] = rpm[..., i]
    for i, c in enumerate(LABEL_COLS):
        data[c] = (acc if i < 3 else ang)[..., i % 3]
    for i, c in enumerate(REF_COLS):
        data[c] = pos_d[:s, :, i]
    cols = {k: np.ascontiguousarray(np.swapaxes(v, 0, 1))[np.swapaxes(ok, 0, 1)] for k, v in data.items()}
    df = pd.DataFrame(cols)
    df["task"] = task.kind
    df["speed"], df["height"], df["scale"] = task.speed, task.height, task.scale
    df["noisy"] = np.repeat(noisy, ok.sum(axis=0))
    return df[COLUMNS]


def pid_tracking_error(df: pd.DataFrame) -> dict[str, float]:
    """Mean over drones of the time-mean ‖p − p_d‖ (m): all drones, and the noise-free ones."""
    err = np.linalg.norm(df[["x", "y", "z"]].to_numpy() - df[REF_COLS].to_numpy(), axis=1)
    per = pd.DataFrame({"e": err, "ep": df["episode"], "dr": df["drone"], "noisy": df["noisy"]})
    per = per.groupby(["ep", "dr"]).agg(e=("e", "mean"), noisy=("noisy", "first"))
    return {"all": float(per["e"].mean()), "noise_free": float(per.loc[~per["noisy"], "e"].mean())
            if (~per["noisy"]).any() else float("nan")}


def split_episodes(n_episodes: int, seed: int, val: float, test: float) -> dict[str, list[int]]:
    """Disjoint train/val/test episode ids (every episode is its own task, so no leakage)."""
    perm = np.random.default_rng([seed, 7919]).permutation(n_episodes)
    n_test = max(1, int(round(test * n_episodes))) if n_episodes >= 3 else 0
    n_val = max(1, int(round(val * n_episodes))) if n_episodes >= 3 else 0
    return {
        "test": sorted(perm[:n_test].tolist()),
        "val": sorted(perm[n_test:n_test + n_val].tolist()),
        "train": sorted(perm[n_test + n_val:].tolist()),
    }


@dataclass
class Dataset:
    """A loaded dataset: rows and metadata."""

    df: pd.DataFrame
    meta: dict = field(repr=False)

    @property
    def hash(self) -> str:
        """The sha256 of the parquet file (hex), as stored in the metadata."""
        return self.meta["hash"]

    def split(self, name: str) -> pd.DataFrame:
        """Rows of the 'train', 'val' or 'test' episodes."""
        if name not in SPLITS:
            raise ConfigError(f"split={name!r} unknown; allowed: {SPLITS}")
        return self.df[self.df["episode"].isin(self.meta["split"][name])]

    def drone_draws(self) -> pd.DataFrame:
        """The effects every (episode, drone) of the dataset flew with (``Simulator.draws``' columns).

        ``episode``, ``drone`` and the ``sim.effects.describe`` values, recomputed from its physics and seed.
        ConfigError for a physics without effects (its drones are the nominal CF2X).
        """
        from quadmppi.sim.effects import describe, episode_drones

        cfg = self.meta["config"]
        spec = get_physics(cfg["physics"]).effects
        ids = list(range(cfg["n_drones"]))
        rows = [{"episode": e, "drone": i, **describe(fx)}
                for e in range(cfg["n_episodes"])
                for i, fx in enumerate(episode_drones(spec, cfg["seed"], e, ids) or [])]
        if not rows:
            raise ConfigError(f"the dataset's physics {cfg['physics']!r} has no effects: every drone is the nominal "
                              "CF2X (a randomised family such as 'realistic-random' draws one per drone)")
        return pd.DataFrame(rows)


_SIMS: dict = {}
"""Simulators of this process by (pid, physics, n_drones, seed): a forked worker never reuses its parent's
PyBullet connection (the pid differs), and ``generate_dataset`` closes the parent's at the end."""


def _episode_job(job: tuple[DatasetConfig, TaskSpec, int]) -> pd.DataFrame:
    """One episode in this process, reusing a simulator per (physics, n_drones, seed)."""
    cfg, task, ep = job
    key = (os.getpid(), cfg.physics, cfg.n_drones, cfg.seed)
    if key not in _SIMS:
        _SIMS[key] = make_sim(cfg.physics, cfg.n_drones, seed=cfg.seed)
    return fly_episode(cfg, task, ep, _SIMS[key])


def _close_sims() -> None:
    """Close and forget this process's cached simulators."""
    for key in [k for k in _SIMS if k[0] == os.getpid()]:
        _SIMS.pop(key).close()


def generate_dataset(cfg: DatasetConfig, out_dir: str | Path = "data", progress: bool = True, workers: int = 2,
                     executor: str | Executor | None = None) -> Path:
    """Generate ``out_dir/<physics>.parquet`` and its ``.json`` metadata; returns the parquet path.

    Episodes run in ``workers`` forked processes (``core.executor.ProcessExecutor``), or, with ``executor``
    ('serial', 'processes', 'ray' or a ``core.executor.Executor``), one task per episode there (``workers``
    is then unused); each episode is seeded by (seed, episode), so the file is the same for any number of
    workers and any executor. An episode that raises: the others still run, then ``TasksFailed`` names it.
    """
    import time

    from tqdm.auto import tqdm

    from quadmppi.core.progress import Eta, progress_line

    t0 = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    tasks = sample_tasks(cfg.n_episodes, rng, low_altitude_fraction=cfg.low_altitude_fraction)
    jobs = [(cfg, task, ep) for ep, task in enumerate(tasks)]
    bar = tqdm(total=len(jobs), desc=f"dataset {cfg.physics}", disable=not progress)
    eta, every = Eta(len(jobs)), max(1, len(jobs) // 10)

    def finished(*_: object) -> None:  # the terminal's line about every tenth of the episodes (core.progress)
        bar.update()
        eta.done(1)
        if int(eta.finished) % every == 0 or eta.finished == len(jobs):
            progress_line(f"dataset {cfg.physics}: {int(eta.finished)} of {len(jobs)} episodes; {eta.summary()}")
    if (executor is None or executor == "") and workers > 1 and len(jobs) > 1:
        executor = ProcessExecutor(workers)  # the default: forked worker processes
    if executor is not None and executor != "":
        try:
            with using_executor(executor) as ex:
                frames = ex.map(_episode_job, jobs, [f"{cfg.physics} episode {ep}" for _, _, ep in jobs],
                                on_result=finished)
        finally:
            _close_sims()
    else:
        frames = []
        try:
            for job in jobs:
                frames.append(_episode_job(job))
                finished()
        finally:
            _close_sims()
    bar.close()
    df = pd.concat(frames, ignore_index=True)
    out = Path(out_dir)
    path = out / f"{cfg.physics}.parquet"
    atomic_write(path, lambda tmp: df.to_parquet(tmp, index=False, compression="zstd"))
    meta = {
        "config": asdict(cfg),
        "quadmppi_version": quadmppi.__version__,
        "git_commit": git_commit(dirty_check=False),
        "rows": len(df),
        "columns": COLUMNS,
        "hash": file_hash(path),
        "split": split_episodes(cfg.n_episodes, cfg.seed, cfg.val_fraction, cfg.test_fraction),
        "tasks": [asdict(t) for t in tasks],
        "pid_pos_err_m": pid_tracking_error(df),
        "wall_s": round(time.perf_counter() - t0, 2),
    }
    atomic_write_text(out / f"{cfg.physics}.json", json.dumps(meta, indent=1))
    return path


def dataset_card(ds: Dataset, path: str | Path) -> pd.Series:
    """One dataset's summary (notebook 01): size, task mix, the PID's tracking error, the split, the hash.

    ``ds`` is a loaded :class:`Dataset`, ``path`` its parquet file.
    """
    meta, cfg = ds.meta, ds.meta["config"]
    tasks = pd.Series([t["kind"] for t in meta["tasks"]]).value_counts()
    return pd.Series({
        "physics": cfg["physics"],
        "episodes": cfg["n_episodes"],
        "drones per episode": cfg["n_drones"],
        "rows": meta["rows"],
        "size on disk (MB)": round(Path(path).stat().st_size / 1e6, 2),
        "generation wall time (s)": meta["wall_s"],
        "task mix": ", ".join(f"{k}: {v}" for k, v in tasks.items()),
        "PID mean position error, all drones (m)": round(meta["pid_pos_err_m"]["all"], 4),
        "PID mean position error, noise-free drones (m)": round(meta["pid_pos_err_m"]["noise_free"], 4),
        "split (episodes train/val/test)": "/".join(str(len(meta["split"][k])) for k in ("train", "val", "test")),
        "file hash": meta["hash"][:16] + "…",
    }, name="value")


def load_dataset(path: str | Path) -> Dataset:
    """Load and validate a dataset; says exactly what is wrong with a bad or truncated file."""
    path = Path(path)
    meta_path = path.with_suffix(".json")
    if not path.exists():
        raise ConfigError(f"dataset {path} does not exist; generate it with notebooks/01_dataset.ipynb")
    if not meta_path.exists():
        raise ConfigError(f"dataset metadata {meta_path} is missing; regenerate the dataset")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{meta_path} is not valid JSON ({exc}); regenerate the dataset") from exc
    for key in ("hash", "rows", "split", "config"):
        if key not in meta:
            raise ConfigError(f"{meta_path} lacks the key {key!r}; regenerate the dataset")
    actual = file_hash(path)
    if actual != meta["hash"]:
        raise ConfigError(f"{path} has hash {actual[:12]}… but its metadata says {meta['hash'][:12]}…: "
                          "the file is truncated or was changed; regenerate it")
    try:
        df = pd.read_parquet(path)
    except Exception as exc:
        raise ConfigError(f"{path} is not a readable parquet file: {exc}") from exc
    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise ConfigError(f"{path} lacks columns {missing}")
    if len(df) != meta["rows"]:
        raise ConfigError(f"{path} has {len(df)} rows; its metadata says {meta['rows']}")
    if len(df) == 0:
        raise ConfigError(f"{path} has no rows (every flight crashed at once, or the file was written empty); "
                          "regenerate the dataset")
    num_cols = ["episode", "drone", "t", *STATE_COLS, *RPM_COLS, *LABEL_COLS]
    text = [c for c in num_cols if not pd.api.types.is_numeric_dtype(df[c]) or pd.api.types.is_bool_dtype(df[c])]
    if text:
        raise ConfigError(f"{path}: columns {text} must hold numbers; regenerate the dataset")
    num = df[num_cols].to_numpy(dtype=float)
    if not np.isfinite(num).all():
        bad = [c for c, ok in zip(num_cols, np.isfinite(num).all(0), strict=True) if not ok]
        raise ConfigError(f"{path} has NaN or inf in columns {bad}")
    order = np.lexsort((df["drone"].to_numpy(), df["episode"].to_numpy()))  # stable: file order within a drone
    ep, dr, t = (df[c].to_numpy()[order] for c in ("episode", "drone", "t"))
    stuck = np.flatnonzero((ep[1:] == ep[:-1]) & (dr[1:] == dr[:-1]) & (t[1:] <= t[:-1]))
    if stuck.size:
        k = stuck[0]
        raise ConfigError(f"{path}: column 't' is not strictly increasing for episode {int(ep[k])}, drone "
                          f"{int(dr[k])} (t={t[k]} then t={t[k + 1]}); each drone's rows must be in time order")
    return Dataset(df, meta)
