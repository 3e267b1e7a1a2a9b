"""The tuning sweep of notebook 03: one MPPI knob at a time around the chosen setting.

Each grid point flies one Table 1 setup (MPPI-analytical on the explicit physics, Q = "controlled"
by default) on a smaller episode set with ``dataclasses.replace(mppi_cfg, knob=value)``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path

import pandas as pd

from quadmppi.control.mppi import MPPIConfig
from quadmppi.core.errors import ConfigError
from quadmppi.core.executor import Executor, using_executor
from quadmppi.core.progress import Eta, progress_line
from quadmppi.evaluation.cache import SetupCache
from quadmppi.evaluation.runner import Setup, run_table
from quadmppi.models.base import DynamicsModel

KNOBS = ("K", "T", "sigma", "ess", "noise_rho", "du_weight")
"""The MPPIConfig fields the sweep varies."""
SWEEP_SETUP = Setup("explicit", "analytical", "mppi", "controlled")
"""The setup the sweep flies."""
SWEEP_COLUMNS = ["knob", "value", "pos_err_mean", "rot_err_mean", "crash_rate", "du_mean", "ms_per_step",
                 "n_episodes"]
"""The columns of ``results/sweep.csv`` (docs/design.md)."""


def sweep_grid(K: int, T: Iterable[int] = (8, 24), sigma: Iterable[float] = (0.005, 0.02),
               ess: Iterable[float] = (5.0, 50.0), noise_rho: Iterable[float] = (0.0,),
               du_weight: Iterable[float] = (0.0,)) -> list[tuple[str, int | float]]:
    """(knob, value) pairs: K halved, as chosen and doubled, then the given T, sigma, ess, noise_rho, du_weight.

    The defaults bracket notebook 03's setting and switch the coloured noise and the rate cost off.
    """
    if isinstance(K, bool) or not isinstance(K, int) or K < 2:
        raise ConfigError(f"K={K!r} must be an integer ≥ 2 (the grid halves it)")
    return ([("K", v) for v in (K // 2, K, 2 * K)] + [("T", v) for v in T] + [("sigma", v) for v in sigma]
            + [("ess", v) for v in ess] + [("noise_rho", v) for v in noise_rho]
            + [("du_weight", v) for v in du_weight])


def run_sweep(grid: Iterable[tuple[str, int | float]], load_model: Callable[[str, str], DynamicsModel],
              n_episodes: int, mppi_cfg: MPPIConfig, seed: int, setup: Setup = SWEEP_SETUP,
              executor: str | Executor = "serial", cache: SetupCache | None = None,
              **run_kw: str | Path | bool | float | None) -> pd.DataFrame:
    """Fly ``setup`` once per (knob, value) of ``grid`` on ``n_episodes`` episodes.

    One row each with :data:`SWEEP_COLUMNS` (the means over episodes, the median ms per MPPI step).
    ``executor`` (``core.executor``): where the grid points run, one task each (the same numbers at the
    same thread count). ``run_kw`` goes to :func:`~quadmppi.evaluation.runner.run_table` (device,
    compile, max_duration_s, progress). ``n_episodes`` = 0 skips the sweep: an empty frame with the columns.
    ``cache`` (``evaluation.cache``): a point whose key is unchanged is read back, not flown. A progress line per
    finished point goes to the terminal (``core.progress``).
    """
    grid = list(grid)
    for knob, _ in grid:
        if knob not in KNOBS:
            raise ConfigError(f"sweep knob {knob!r} unknown; allowed: {KNOBS}")
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, int) or n_episodes < 0:
        raise ConfigError(f"n_episodes={n_episodes!r} must be an integer ≥ 0")
    if not n_episodes:
        return pd.DataFrame([], columns=SWEEP_COLUMNS)

    points = [(knob, value, replace(mppi_cfg, **{knob: value})) for knob, value in grid]

    def one(point: tuple[str, int | float, MPPIConfig]) -> dict[str, object]:
        knob, value, cfg = point
        ep, _ = run_table([setup], load_model, n_episodes, cfg, seed=seed, cache=cache, setup_lines=False, **run_kw)
        return {"knob": knob, "value": value, "pos_err_mean": ep.pos_err.mean(), "rot_err_mean": ep.rot_err.mean(),
                "crash_rate": ep.crashed.mean(), "du_mean": ep.du_mean.mean(), "ms_per_step": ep.ms_per_step.median(),
                "n_episodes": n_episodes}

    eta = Eta(len(points))

    def finished(i: int, row: dict[str, object]) -> None:
        eta.done(1)
        progress_line(f"sweep point {int(eta.finished)} of {len(points)} ({points[i][0]} = {points[i][1]}, "
                      f"{n_episodes} episodes); {eta.summary()}")

    with using_executor(executor) as ex:  # K·T of each point: the largest start first
        rows = ex.map(one, points, [f"sweep {k}={v}" for k, v, _ in points], cost=[c.K * c.T for _, _, c in points],
                      on_result=finished)
    return pd.DataFrame(rows, columns=SWEEP_COLUMNS)
