"""Open-loop prediction error of a dynamics model on held-out rows.

Any model with ``rollout`` / ``accelerations``: analytical, oracle or learned.
"""

from __future__ import annotations

from collections.abc import Sequence

import pandas as pd
import torch

from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL
from quadmppi.data.dataset import LABEL_COLS
from quadmppi.learning.training import transitions, windows
from quadmppi.models.base import DynamicsModel

HORIZONS_S = (0.1, 0.25, 0.5, 1.0)


@torch.no_grad()
def prediction_error(model: DynamicsModel, df: pd.DataFrame, horizons: Sequence[float] = HORIZONS_S,
                     stride_s: float = 0.5, max_windows: int = 4000) -> pd.DataFrame:
    """Open-loop rollout error on held-out rows.

    Mean position (m) and attitude (rad) error at each horizon (s), over windows starting every
    ``stride_s`` seconds of every drone.
    """
    steps = [max(1, round(h / DT_CTRL)) for h in horizons]
    xs, us = windows(df, max(steps), stride=max(1, round(stride_s / DT_CTRL)), model=model)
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
def one_step_mse(model: DynamicsModel, df: pd.DataFrame) -> dict[str, float]:
    """Mean squared error of the eq. (2) labels per channel (m²/s⁴ and rad²/s⁴)."""
    x, u, nx = transitions(df, model)
    lin, ang = model.accelerations(x, u)
    true = torch.cat([(nx[:, 7:10] - x[:, 7:10]), (nx[:, 10:13] - x[:, 10:13])], -1) / DT_CTRL
    err = ((torch.cat([lin, ang], -1) - true) ** 2).mean(0)
    return dict(zip(LABEL_COLS, err.tolist(), strict=True))
