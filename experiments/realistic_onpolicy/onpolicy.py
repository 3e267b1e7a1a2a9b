"""On-policy data: MPPI's own flights with a learned model, added to the bootstrap dataset (data aggregation).

The PID bootstrap flights (:mod:`quadmppi.data.dataset`) seldom reach the tilts and rates that MPPI flies with a
learned model; where the model is wrong there, MPPI can crash (docs/decisions.md, "On-policy data: not adopted").
Flying MPPI with the model on training tasks and training again on the union puts those states into the data — the
aggregation step of DAgger (Ross et al. 2011) as model-based RL uses it (Nagabandi et al. 2018). The tasks and the
simulated drones come from seeds of their own (``ONPOLICY_SEED``), disjoint from the dataset's drones (seed 0,
episodes 0 … n − 1) and from the evaluation's (seed 0, episode 0) and tasks (``EVAL_SEED``, the tuning seeds).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from quadmppi.core.errors import ConfigError
from quadmppi.core.io import atomic_write, atomic_write_text, file_hash, git_commit
from quadmppi.data.dataset import COLUMNS, Dataset, flight_rows, split_episodes
from quadmppi.sim.rollout import Flight

if TYPE_CHECKING:
    from quadmppi.control.mppi import MPPIConfig
    from quadmppi.core.executor import Executor
    from quadmppi.models.base import DynamicsModel

ONPOLICY_SEED = 4711
"""Seed of the on-policy task draw and of its simulated drones (``Simulator`` seed)."""


@dataclass(frozen=True)
class OnPolicyConfig:
    """Which on-policy flights :func:`fly_onpolicy` adds; stored in the aggregated dataset's metadata."""

    n_episodes: int = 200
    """Episodes, one drone each, from :func:`~quadmppi.evaluation.runner.eval_tasks` of ``seed``."""
    seed: int = ONPOLICY_SEED
    """Seed of the task draw and of the simulator's draws (lag, latency, spread, wind, gusts, noise)."""
    chunk: int = 100
    """Episodes per batched flight (one executor task each); the rows do not depend on it."""
    q: str = "controlled"
    """MPPI's Q preset (``control.quad``)."""
    max_duration_s: float | None = None
    """Cut every episode at this length (s); None: each task's duration + 0.5 s, as the evaluation flies it."""

    def __post_init__(self) -> None:
        for name in ("n_episodes", "chunk"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"{name}={v!r} must be an integer ≥ 1")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed={self.seed!r} must be an integer ≥ 0")
        d = self.max_duration_s
        if d is not None and (isinstance(d, bool) or not isinstance(d, int | float) or not 0 < d < float("inf")):
            raise ConfigError(f"max_duration_s={self.max_duration_s!r} must be None or a finite number > 0 (s)")
        if self.seed == 0:
            raise ConfigError("seed=0 is the dataset's and the evaluation's drone seed; on-policy drones need "
                              "another (default ONPOLICY_SEED)")


def episode_rows(flight: Flight, ref: np.ndarray, durations: np.ndarray, tasks: list, first_episode: int
                 ) -> pd.DataFrame:
    """Dataset rows (``data.dataset.COLUMNS``) of a batched evaluation's flight, one episode per drone.

    Episode i of the batch becomes dataset episode ``first_episode + i``, drone 0, cut at the end of its window
    (``durations`` (E,), s: MPPI stops controlling it there) and, like the bootstrap rows, before a crash.
    ``ref`` (S+1, E, ≥3) holds the reference positions (the ``xd, yd, zd`` columns).
    """
    E = flight.states.shape[1]
    if len(durations) != E or len(tasks) != E or ref.shape[1] != E:
        raise ConfigError(f"durations ({len(durations)}), tasks ({len(tasks)}) and ref ({ref.shape[1]}) must "
                          f"give one entry per episode of the flight ({E})")
    frames = []
    for i in range(E):
        s = int(np.sum(flight.t[1:] <= durations[i] + 1e-9))  # control steps inside the window
        if s < 1:
            continue
        one = Flight(flight.t[:s + 1], flight.states[:s + 1, i:i + 1], flight.rpm[:s, i:i + 1],
                     flight.crashed[:s + 1, i:i + 1])
        frames.append(flight_rows(one, first_episode + i, tasks[i], np.zeros(1, dtype=bool), ref[:s + 1, i:i + 1, :3]))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=COLUMNS)


def fly_onpolicy(physics: str, model: DynamicsModel, cfg: OnPolicyConfig, mppi_cfg: MPPIConfig | None = None,
                 first_episode: int = 0, compile: bool = False, executor: str | Executor = "serial",
                 progress: bool = True) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Fly MPPI with ``model`` on ``cfg.n_episodes`` tasks of ``cfg.seed``; returns (rows, per-episode metrics).

    Episode i flies drone i of seed ``cfg.seed`` (``Simulator.drone_ids``) with MPPI noise seed
    ``mppi_cfg.seed + i`` (``runner.evaluate``), so the rows are the same (to rounding: a batch's sums group by its
    size) however the episodes are chunked, and on any executor. The rows' episodes are numbered from ``first_episode``.
    """
    from tqdm.auto import tqdm

    from quadmppi.control.mppi import MPPIConfig
    from quadmppi.core.executor import using_executor
    from quadmppi.evaluation.runner import eval_tasks, evaluate
    from quadmppi.sim import get_physics

    tasks = eval_tasks(cfg.n_episodes, cfg.seed, low_altitude=get_physics(physics).low_altitude)
    chunks = [list(range(a, min(a + cfg.chunk, cfg.n_episodes))) for a in range(0, cfg.n_episodes, cfg.chunk)]

    base = mppi_cfg or MPPIConfig()

    def one(ids: list[int]) -> tuple[pd.DataFrame, pd.DataFrame]:
        res = evaluate(physics, "mppi", [tasks[i].trajectory() for i in ids], model=model,
                       mppi_cfg=base, q=cfg.q, progress=False,
                       max_duration_s=cfg.max_duration_s, compile=compile, drone_ids=ids, sim_seed=cfg.seed)
        rows = episode_rows(res.flight, res.ref, res.episodes["duration_s"].to_numpy(), [tasks[i] for i in ids],
                            first_episode + ids[0])
        return rows, res.episodes.assign(episode=ids)

    with tqdm(total=len(chunks), desc=f"{physics} on-policy flights", disable=not progress) as bar, \
            using_executor(executor) as ex:
        out = ex.map(one, chunks, [f"{physics} on-policy episodes {c[0]}–{c[-1]}" for c in chunks],
                     on_result=lambda i, r: bar.update(), cost=[float(len(c)) for c in chunks])
    return (pd.concat([r for r, _ in out], ignore_index=True),
            pd.concat([m for _, m in out], ignore_index=True))


def aggregate(ds: Dataset, rows: pd.DataFrame, path: str | Path, source: dict) -> Path:
    """Write the union of ``ds`` and on-policy ``rows`` as a dataset at ``path`` (parquet + json); returns it.

    The new episodes (numbered after the dataset's) are split into train/val/test with the dataset's fractions,
    so early stopping and the test split see on-policy flights too; ``source`` (what flew them: model, seeds,
    MPPI settings) and the base dataset's hash go into the metadata under ``onpolicy``.
    """
    missing = [c for c in COLUMNS if c not in rows.columns]
    if missing:
        raise ConfigError(f"rows lack columns {missing}")
    if rows.empty:
        raise ConfigError("rows is empty: every on-policy flight crashed at once or none was flown")
    new = np.unique(rows["episode"].to_numpy())
    clash = np.intersect1d(new, ds.df["episode"].unique())
    if clash.size:
        raise ConfigError(f"on-policy episodes {clash[:5].tolist()}… are already the dataset's; number them after "
                          f"its last ({int(ds.df['episode'].max())})")
    cfg = ds.meta["config"]
    sub = split_episodes(len(new), cfg.get("seed", 0) + 1, cfg["val_fraction"], cfg["test_fraction"])
    split = {k: sorted(ds.meta["split"][k] + [int(new[j]) for j in sub[k]]) for k in ("train", "val", "test")}
    df = pd.concat([ds.df, rows[COLUMNS]], ignore_index=True)
    path = Path(path)
    atomic_write(path, lambda tmp: df.to_parquet(tmp, index=False, compression="zstd"))
    meta = {**ds.meta, "rows": len(df), "hash": file_hash(path), "split": split,
            "git_commit": git_commit(dirty_check=False),
            "onpolicy": {**source, "base_hash": ds.hash, "episodes": [int(e) for e in new],
                         "rows": len(rows)}}
    atomic_write_text(path.with_suffix(".json"), json.dumps(meta, indent=1, default=_plain))
    return path


def _plain(o: object) -> object:
    """JSON for dataclasses (the configs in ``source``)."""
    if hasattr(o, "__dataclass_fields__"):
        return asdict(o)  # type: ignore[arg-type]
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")
