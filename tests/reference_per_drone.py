"""The oracle of a world whose drones differ: each episode flown alone with its own drone's exact model.

On a randomised family (``realistic-random``) every drone draws its motor lag, latency, parameters and wind, so
no single model is exact for the batch. :func:`drone_oracle` is the exact model of drone i (``models.history.
exact_model`` of its draws) and :func:`evaluate_each_drone` flies episode i alone on that drone
(``Simulator.drone_ids``: the same draws, gusts, estimate noise and MPPI noise as drone i of a batched evaluation),
so its rows pair episode by episode with any other model's: the ceiling of a model that knows each drone. It is the
eager reference; the registry's oracle of such a family (``models.history.DroneBatchOracle``) flies the whole batch
at once with the same numbers to rounding.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import pandas as pd

from quadmppi.core.errors import ConfigError
from quadmppi.sim import RandomEffects, get_physics, make_sim

if TYPE_CHECKING:
    from quadmppi.control.mppi import MPPIConfig
    from quadmppi.core.executor import Executor
    from quadmppi.models.history import MotorLagModel
    from quadmppi.tasks.trajectories import Trajectory


def has_drone_oracles(physics: str) -> bool:
    """Whether ``physics`` draws its drones from a random family (then its oracle is one model per drone)."""
    return isinstance(get_physics(physics).effects, RandomEffects)


def drone_oracle(physics: str, drone: int, device: str = "cpu", sim_seed: int = 0) -> MotorLagModel:
    """The exact model of drone ``drone`` of a randomised physics in an evaluation's episode (its first reset).

    Its drawn motor lag, latency, mass, inertia, kf, km, battery and steady wind, and the backend's drag, ground
    effect and damping; its gusts and estimate noise are random and no model has them. ``sim_seed``: the
    simulator's seed the drone was drawn with (``runner.evaluate``'s; default 0).
    """
    from quadmppi.models.history import exact_model

    if not has_drone_oracles(physics):
        raise ConfigError(f"physics={physics!r} does not draw its drones (no RandomEffects); its one oracle is "
                          "models.registry.physical_model('oracle', physics) where it has one")
    if isinstance(drone, bool) or not isinstance(drone, int | np.integer) or drone < 0:
        raise ConfigError(f"drone={drone!r} must be an integer ≥ 0 (the drone's index in the batch)")
    sim = make_sim(physics, 1, drone_ids=[int(drone)], seed=sim_seed)
    try:
        damping = getattr(sim, "damping", None)  # the PyBullet backend's; the explicit one has none
        return exact_model(sim.drone_effects[0], params=sim.params, aero=tuple(getattr(sim, "aero", ())),
                           damping=damping, device=device)
    finally:
        sim.close()


def evaluate_each_drone(physics: str, trajectories: Sequence[Trajectory], mppi_cfg: MPPIConfig | None = None,
                        q: str | npt.ArrayLike = "controlled", device: str = "cpu", progress: bool = True,
                        max_duration_s: float | None = None, compile: bool = False,
                        executor: str | Executor = "serial", sim_seed: int = 0,
                        episodes: Sequence[int] | None = None) -> tuple[pd.DataFrame, float]:
    """MPPI with each drone's oracle: episode i flown alone on drone i with :func:`drone_oracle` (physics, i).

    Returns the per-episode metrics (``runner.evaluate``'s columns, ``episode`` = i, in the order flown) and the
    summed wall time of the flights (s). ``executor`` (``core.executor``) runs the episodes, one task each, the
    numbers the same on any. ``compile`` compiles each episode's MPPI anew (its model's constants differ), so it
    pays only on long episodes. ``sim_seed``: the simulator's seed (``runner.evaluate``'s: the drones of a batched
    evaluation with that seed). ``episodes``: the indices i to fly (default all), e.g. a batch's crashed ones.
    """
    from tqdm.auto import tqdm

    from quadmppi.core.executor import using_executor
    from quadmppi.evaluation.runner import evaluate

    if not trajectories:
        raise ConfigError("trajectories is empty; give at least one")

    n = len(trajectories)
    idx = list(range(n)) if episodes is None else list(episodes)
    if not idx or len(set(idx)) != len(idx) or any(
            isinstance(i, bool) or not isinstance(i, int | np.integer) or not 0 <= i < n for i in idx):
        raise ConfigError(f"episodes={episodes!r:.80} must be distinct indices in [0, {n}) (or None: all)")

    def one(i: int) -> tuple[pd.DataFrame, float]:
        model = drone_oracle(physics, i, device, sim_seed=sim_seed)
        res = evaluate(physics, "mppi", [trajectories[i]], model=model, mppi_cfg=mppi_cfg, q=q, device=device,
                       progress=False, max_duration_s=max_duration_s, compile=compile, drone_ids=[i],
                       sim_seed=sim_seed)
        return res.episodes.assign(episode=i), res.wall_s

    with tqdm(total=len(idx), desc=f"{physics} oracle per drone", disable=not progress) as bar, \
            using_executor(executor) as ex:
        out = ex.map(one, idx, [f"{physics} oracle drone {i}" for i in idx],
                     on_result=lambda i, r: bar.update(), cost=[trajectories[i].duration for i in idx])
    return pd.concat([df for df, _ in out], ignore_index=True), float(sum(w for _, w in out))
