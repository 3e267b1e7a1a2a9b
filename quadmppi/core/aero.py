"""Aerodynamic extras of the CF2X model (docs/design.md), for numpy arrays and torch tensors.

Used by the PyBullet backend (numpy) and by the aero ``oracle`` dynamics model (torch), so the
simulator and the oracle share one definition of each formula.
"""

from __future__ import annotations

import types
from typing import Any

import numpy as np
import torch

from quadmppi.core.constants import RPM_TO_RAD_S
from quadmppi.core.params import QuadParams

Array = Any


def _lib(x: Array) -> types.ModuleType:
    return torch if isinstance(x, torch.Tensor) else np


def ground_effect_gain(params: QuadParams, prop_height: Array) -> Array:
    """ΔF_i / F_i = k_ge·(r_p / (4·h_i))² for prop heights h_i (m), clipped below at GND_EFF_H_CLIP.

    Elementwise, any shape.
    """
    lib = _lib(prop_height)
    h = lib.clip(prop_height, params.gnd_eff_h_clip, None) if lib is np else torch.clamp(
        prop_height, min=params.gnd_eff_h_clip
    )
    return params.k_ge * (params.prop_radius / (4.0 * h)) ** 2


def ground_effect(params: QuadParams, rpm: Array, prop_height: Array, upright: Array) -> Array:
    """Extra thrust per prop along body z (N), shape (…, 4).

    ΔF_i = kf·ω_i²·k_ge·(r_p / (4·h_i))², with h_i (m) clipped below at GND_EFF_H_CLIP;
    zero unless ``upright`` (…,) (``rotations.upright_parts``: |roll|, |pitch| < π/2).
    """
    return params.kf * rpm**2 * ground_effect_gain(params, prop_height) * upright[..., None]


def drag_body(params: QuadParams, rpm: Array, vel_body: Array) -> Array:
    """Rotor drag force in the body frame (N), shape (…, 3), from body-frame velocity (m/s).

    F = −diag(kxy, kxy, kz) · Σ_i (2π ω_i / 60) · v_body.
    """
    lib = _lib(rpm)
    omega_sum = RPM_TO_RAD_S * (rpm.sum(-1, keepdims=True) if lib is np else rpm.sum(-1, keepdim=True))
    coeff = [params.drag_xy, params.drag_xy, params.drag_z]
    coeff = np.asarray(coeff) if lib is np else torch.tensor(coeff, dtype=rpm.dtype, device=rpm.device)
    return -coeff * omega_sum * vel_body


def downwash_z(params: QuadParams, pos: np.ndarray) -> np.ndarray:
    """World-z downwash force (N) on each of N drones at positions (N, 3) (m), shape (N,).

    For every drone j above drone i (Δz > 0, horizontal distance d < 10 m):
    F_z,i −= α·exp(−½(d/β)²), α = c1·(r_p/(4Δz))², β = c2·Δz + c3.
    """
    dz = pos[None, :, 2] - pos[:, None, 2]  # [i, j] = z_j − z_i
    d = np.linalg.norm(pos[None, :, :2] - pos[:, None, :2], axis=-1)
    above = (dz > 0) & (d < 10.0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        alpha = params.dw_c1 * (params.prop_radius / (4.0 * dz)) ** 2
        beta = params.dw_c2 * dz + params.dw_c3
        f = -alpha * np.exp(-0.5 * (d / beta) ** 2)
    return np.where(above, np.nan_to_num(f, nan=0.0), 0.0).sum(axis=1)
