"""MPPI for the Crazyflie in one line: RPM bounds [0, MAX_RPM], nominal HOVER_RPM, the paper's eq. (3) cost."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import torch

from quadmppi.control.cost import CRASH_COST, TrackingCost, resolve_q
from quadmppi.control.mppi import MPPI, MPPIConfig, RolloutModel
from quadmppi.core.params import QuadParams, cf2x

EXTENDED_MPPI = MPPIConfig(sigma=0.0075, nominal="feedforward", noise_rho=0.8, du_weight=6.0, error_gain=0.5,
                           error_gain_min=0.05, error_slope=0.05, sigma_floor=0.1, sigma_full_error=0.02)
"""Our MPPI (notebook 03's defaults, docs/decisions.md): K 512, T 16, ESS 20, the flatness warm
start, AR(1) noise ρ 0.8 at σ 0.75 % of hover, narrowed to 10 % of it as the position error goes to 0 (full from
2 cm), the control-rate weight 6 (relative to Q), the model-error estimate with its gain chosen online in
[0.05, 0.5] and its velocity slope (memory ≈ 20 steps ≈ 0.4 s); the paper's plain form is ``MPPIConfig()``."""

OBSERVED = (7, 8, 9, 10, 11, 12)
"""State components whose model error ``MPPIConfig.error_gain`` estimates: the velocity (world, m/s)
and the body rates (rad/s) of the 13-state [pos, quat, vel, ang_vel]."""


SLOPED = (7, 8, 9)
"""Observed components whose estimate varies along the horizon with ``MPPIConfig.error_slope``: the
velocities (an unmodelled damping or drag); a slope on the body rates made the paper's network fly worse
(docs/decisions.md)."""


def position_weight(q: str | Sequence[float] | Sequence[Sequence[float]] | np.ndarray) -> float:
    """Mean of Q's three position weights (the diagonal's first three entries; cost units per m²)."""
    return float(np.mean(np.diag(resolve_q(q))[:3]))


def quad_mppi(
    model: RolloutModel,
    cfg: MPPIConfig | None = None,
    q: str | Sequence[float] | Sequence[Sequence[float]] | np.ndarray = "controlled",
    params: QuadParams | None = None,
    crash_cost: float = CRASH_COST,
    terminal_weight: float = 1.0,
    **kw: int | float | str | torch.device | Sequence[float] | np.ndarray | torch.Tensor | None,
) -> MPPI:
    """:class:`MPPI` over a quadcopter dynamics model with :class:`TrackingCost`: the optimiser alone.

    To fly it along trajectories use :class:`~quadmppi.control.tracker.MPPITracker`, which builds it and does the
    per-step work of :data:`EXTENDED_MPPI` (the feed-forward, the re-solved plan, the error estimates).

    The cost has Q ``q`` (a preset name, a 12-vector diagonal or a 12×12 matrix), ``crash_cost`` and
    ``terminal_weight``; motor speeds are clamped to [params.min_rpm, params.max_rpm], the nominal filled with
    params.hover_rpm on all 4 motors (so ``cfg.sigma`` is a fraction of HOVER_RPM) and the crash
    height is params.collision_height / 2.

    ``cfg.du_weight`` is relative here: the control-rate cost's weight is cfg.du_weight × Q's mean
    position weight (:func:`position_weight`; e.g. 2.4 = 1000 absolute for 'controlled', 60 for 'aggressive'),
    so a preset with light tracking weights is not frozen by a rate cost sized for heavy ones.
    ``params`` default to the CF2X; ``kw`` go to :class:`MPPI` (n_episodes, device, seeds, compile,
    chunk, noise_scale, observe: default :data:`OBSERVED`, sloped: default :data:`SLOPED`).
    """
    p = params or cf2x()
    cfg = cfg or MPPIConfig()
    if cfg.du_weight:  # relative to the tracking cost, so that one setting fits every Q
        cfg = replace(cfg, du_weight=cfg.du_weight * position_weight(q))
    cost = TrackingCost(q, crash_cost, terminal_weight, collision_half_height=0.5 * p.collision_height,
                        device=kw.get("device", "cpu"))
    kw.setdefault("observe", OBSERVED)
    kw.setdefault("sloped", SLOPED)
    return MPPI(model, cost, cfg, p.min_rpm, p.max_rpm, np.full(4, p.hover_rpm), **kw)
