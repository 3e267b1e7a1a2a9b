"""The paper's MPPI cost, eq. (3): (x − x_d)ᵀ Q (x − x_d) + 10000·C per time step."""

from __future__ import annotations

import numpy as np
import torch

from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError

Q_PRESETS: dict[str, tuple[float, ...]] = {
    "controlled": (125, 125, 1000, 50, 50, 50, 5, 5, 5, 0, 0, 0),
    "aggressive": (25, 25, 25, 0, 0, 0, 0, 0, 0, 0, 0, 0),
    # Ours: tight position weights, a little attitude and yaw, velocity damping and a small body-rate
    # weight (an unpenalised yaw spins up; see DESIGN §5 tuning notes).
    "tuned": (400, 400, 800, 20, 20, 20, 20, 20, 20, 0.5, 0.5, 0.5),
}
"""Diagonals of Q over the 12-vector [pos (m), rpy (rad), vel (m/s), body rates (rad/s)]."""
CRASH_COST = 10000.0
"""The paper's crash penalty per time step once a sample has crashed."""


def resolve_q(q) -> np.ndarray:
    """A preset name or a 12-vector / 12×12 matrix → a validated PSD 12×12 matrix."""
    if isinstance(q, str):
        if q not in Q_PRESETS:
            raise ConfigError(f"q_preset={q!r} unknown; allowed: {tuple(Q_PRESETS)}")
        return np.diag(np.asarray(Q_PRESETS[q], dtype=float))
    arr = np.asarray(q, dtype=float)
    if arr.shape == (12,):
        arr = np.diag(arr)
    if arr.shape != (12, 12):
        raise ConfigError(f"Q has shape {arr.shape}; it must be 12×12 (or its 12-vector diagonal)")
    if not np.isfinite(arr).all() or not np.allclose(arr, arr.T):
        raise ConfigError("Q must be finite and symmetric")
    if np.linalg.eigvalsh(arr).min() < -1e-9:
        raise ConfigError(f"Q must be positive semi-definite; its smallest eigenvalue is "
                          f"{np.linalg.eigvalsh(arr).min():.3g}")
    return arr


def state_error(x: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """12-vector error (…, 12) of flat states (…, 13) against references (…, 12); angles wrapped."""
    rpy = rotations.quat_to_rpy(x[..., 3:7])
    return torch.cat(
        [x[..., 0:3] - ref[..., 0:3], rotations.wrap_angle(rpy - ref[..., 3:6]),
         x[..., 7:10] - ref[..., 6:9], x[..., 10:13] - ref[..., 9:12]], -1)


def quadratic_cost(err: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """eᵀQe (…,) for errors (…, 12); ``q`` is the diagonal (12,) or the full matrix (12, 12)."""
    if q.ndim == 1:
        return (err * err) @ q
    return ((err @ q) * err).sum(-1)


def crashed(x: torch.Tensor, collision_half_height: float) -> torch.Tensor:
    """Crash indicator C (…,): the model state is on/under the ground, flipped, or non-finite."""
    qx, qy = x[..., 3], x[..., 4]
    flipped = 1 - 2 * (qx * qx + qy * qy) < 0
    return (x[..., 2] < collision_half_height) | flipped | ~torch.isfinite(x).all(-1)


def rpy_components(qx, qy, qz, qw):
    """Roll, pitch, yaw (rad) from quaternion components of any (equal) shape."""
    roll = torch.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    pitch = torch.asin(torch.clamp(2 * (qw * qy - qx * qz), -1.0, 1.0))
    yaw = torch.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    return roll, pitch, yaw


def soa_error(s: list, ref: list, need: list[bool]) -> list:
    """The 12 error components (angles wrapped) of a structure-of-arrays state ``s`` (13 tensors)
    against 12 reference tensors (broadcastable); entries not in ``need`` are None."""
    out: list = [None] * 12
    for i, j in ((0, 0), (1, 1), (2, 2), (6, 7), (7, 8), (8, 9), (9, 10), (10, 11), (11, 12)):
        if need[i]:
            out[i] = s[j] - ref[i]
    if any(need[3:6]):
        for i, a in enumerate(rpy_components(s[3], s[4], s[5], s[6])):
            if need[3 + i]:
                out[3 + i] = torch.remainder(a - ref[3 + i] + torch.pi, 2 * torch.pi) - torch.pi
    return out


def soa_cost(s: list, ref: list, q_diag: torch.Tensor) -> torch.Tensor:
    """Σ_i Q_ii·e_i² for a diagonal Q given as a (12,) tensor (an input of the compiled MPPI step,
    so one graph serves every Q)."""
    err = soa_error(s, ref, [True] * 12)
    total = q_diag[0] * err[0] * err[0]
    for i in range(1, 12):
        total = total + q_diag[i] * err[i] * err[i]
    return total


def soa_crashed(s: list, collision_half_height: float) -> torch.Tensor:
    """Crash indicator C of a structure-of-arrays state: on/under the ground, flipped, or NaN."""
    qx, qy = s[3], s[4]
    bad = (s[2] < collision_half_height) | (1 - 2 * (qx * qx + qy * qy) < 0)
    total = s[0]
    for c in s[1:]:
        total = total + c
    return bad | ~torch.isfinite(total)
