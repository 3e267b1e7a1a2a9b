"""MPPI for the Crazyflie in one line: RPM bounds [0, MAX_RPM], nominal HOVER_RPM, the paper's eq. (3) cost."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from quadmppi.control.cost import CRASH_COST, TrackingCost
from quadmppi.control.mppi import MPPI, MPPIConfig, RolloutModel
from quadmppi.core.params import QuadParams, cf2x


def quad_mppi(
    model: RolloutModel,
    cfg: MPPIConfig | None = None,
    q: str | Sequence[float] | Sequence[Sequence[float]] | np.ndarray = "controlled",
    params: QuadParams | None = None,
    crash_cost: float = CRASH_COST,
    terminal_weight: float = 1.0,
    **kw: int | float | str | torch.device | Sequence[float] | np.ndarray | torch.Tensor | None,
) -> MPPI:
    """:class:`MPPI` over a quadcopter dynamics model with :class:`TrackingCost`.

    The cost has Q ``q`` (a preset name, a 12-vector diagonal or a 12×12 matrix), ``crash_cost`` and
    ``terminal_weight``; motor speeds are clamped to [0, params.max_rpm], the nominal filled with
    params.hover_rpm on all 4 motors (so ``cfg.sigma`` is a fraction of HOVER_RPM) and the crash
    height is params.collision_height / 2.

    ``params`` default to the CF2X; ``kw`` go to :class:`MPPI` (n_episodes, device, seeds, compile,
    chunk, noise_scale).
    """
    p = params or cf2x()
    cost = TrackingCost(q, crash_cost, terminal_weight, collision_half_height=0.5 * p.collision_height,
                        device=kw.get("device", "cpu"))
    return MPPI(model, cost, cfg or MPPIConfig(), 0.0, p.max_rpm, np.full(4, p.hover_rpm), **kw)
