"""Batched rotation helpers for numpy arrays and torch tensors.

Conventions (docs/design.md): quaternions are (x, y, z, w), body→world. Euler angles are
(roll, pitch, yaw) with R = Rz(yaw)·Ry(pitch)·Rx(roll) (scipy ``'xyz'`` extrinsic, PyBullet's
``getEulerFromQuaternion``). Every function accepts any leading batch shape and returns the same
kind of array it was given (numpy in, numpy out; torch in, torch out).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

Array = Any  # np.ndarray | torch.Tensor


def _is_torch(x: Array) -> bool:
    return isinstance(x, torch.Tensor)


def _stack(xs: list[Array], axis: int = -1) -> Array:
    return torch.stack(xs, dim=axis) if _is_torch(xs[0]) else np.stack(xs, axis=axis)


def _atan2(y: Array, x: Array) -> Array:
    return torch.atan2(y, x) if _is_torch(y) else np.arctan2(y, x)


def _clip(x: Array, lo: float, hi: float) -> Array:
    return torch.clamp(x, lo, hi) if _is_torch(x) else np.clip(x, lo, hi)


def _sqrt(x: Array) -> Array:
    return torch.sqrt(x) if _is_torch(x) else np.sqrt(x)


def _asin(x: Array) -> Array:
    return torch.asin(x) if _is_torch(x) else np.arcsin(x)


def _rsqrt(x: Array) -> Array:
    return torch.rsqrt(x) if _is_torch(x) else 1.0 / np.sqrt(x)


def _where(cond: Array, a: Array, b: Array) -> Array:
    return torch.where(cond, a, b) if _is_torch(cond) else np.where(cond, a, b)


def _clamp_min(x: Array, lo: float) -> Array:
    return torch.clamp(x, min=lo) if _is_torch(x) else np.maximum(x, lo)


def _sin(x: Array) -> Array:
    return torch.sin(x) if _is_torch(x) else np.sin(x)


def _cos(x: Array) -> Array:
    return torch.cos(x) if _is_torch(x) else np.cos(x)


def _norm(x: Array) -> Array:
    return torch.linalg.vector_norm(x, dim=-1, keepdim=True) if _is_torch(x) else np.linalg.norm(
        x, axis=-1, keepdims=True
    )


def wrap_angle(a: Array) -> Array:
    """Wrap angles to [−π, π) (rad). On a tensor ``%`` is ``torch.remainder`` (sign of the divisor)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def quat_normalize(q: Array) -> Array:
    """Unit quaternion (x, y, z, w) of the same rotation."""
    return q / _norm(q)


def quat_multiply(a: Array, b: Array) -> Array:
    """Hamilton product a ⊗ b of (x, y, z, w) quaternions (rotation b first, then a)."""
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return _stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_to_matrix_parts(x: Array, y: Array, z: Array, w: Array) -> list[Array]:
    """The nine entries [r00, r01, r02, r10, …, r22] of a rotation matrix, body→world.

    From unit quaternion components (x, y, z, w) (any equal shapes). The structure-of-arrays form.
    """
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    return [1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
            2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
            2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)]


def quat_to_matrix(q: Array) -> Array:
    """Rotation matrix (…, 3, 3) of unit quaternions (…, 4) (x, y, z, w), body→world."""
    r = quat_to_matrix_parts(q[..., 0], q[..., 1], q[..., 2], q[..., 3])
    return _stack([_stack(r[0:3]), _stack(r[3:6]), _stack(r[6:9])], axis=-2)


def quat_to_rpy_parts(x: Array, y: Array, z: Array, w: Array) -> list[Array]:
    """[roll, pitch, yaw] (rad) of quaternion components (any equal shapes, numpy or torch).

    pitch = asin(clip(2(wy − xz), −1, 1)) in [−π/2, π/2]. The one Euler-angle formula: MPPI's cost
    evaluates it on its structure-of-arrays state.
    """
    roll = _atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = _asin(_clip(2 * (w * y - x * z), -1.0, 1.0))
    yaw = _atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return [roll, pitch, yaw]


def body_z_up_parts(qx: Array, qy: Array) -> Array:
    """R[2, 2] = 1 − 2(qx² + qy²) = cos(roll)·cos(pitch): the world-z component of the body z axis.

    From the quaternion's x and y components (any shape, numpy or torch).
    """
    return 1 - 2 * (qx * qx + qy * qy)


def upright_parts(qx: Array, qy: Array) -> Array:
    """True where the body z axis points up, R[2, 2] > 0 (|roll| and |pitch| < π/2); boolean array."""
    return body_z_up_parts(qx, qy) > 0


def quat_to_rpy(q: Array) -> Array:
    """(roll, pitch, yaw) (rad) of quaternions (…, 4); pitch in [−π/2, π/2]."""
    return _stack(quat_to_rpy_parts(q[..., 0], q[..., 1], q[..., 2], q[..., 3]))


def rpy_to_quat_parts(roll: Array, pitch: Array, yaw: Array) -> list[Array]:
    """Quaternion components [x, y, z, w] of R = Rz(yaw)·Ry(pitch)·Rx(roll) (rad)."""
    hr, hp, hy = roll / 2, pitch / 2, yaw / 2
    cr, sr, cp, sp, cy, sy = _cos(hr), _sin(hr), _cos(hp), _sin(hp), _cos(hy), _sin(hy)
    return [sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy]


def rpy_to_quat(rpy: Array) -> Array:
    """Quaternion (x, y, z, w) of R = Rz(yaw)·Ry(pitch)·Rx(roll) for rpy (…, 3) (rad)."""
    return _stack(rpy_to_quat_parts(rpy[..., 0], rpy[..., 1], rpy[..., 2]))


def rpy_to_matrix(rpy: Array) -> Array:
    """Rotation matrix (…, 3, 3) of Euler angles (…, 3) (rad)."""
    return quat_to_matrix(rpy_to_quat(rpy))


def matrix_to_quat(m: Array) -> Array:
    """Unit quaternion (x, y, z, w), w ≥ 0, of rotation matrices (…, 3, 3).

    Uses the largest-component method, so it is accurate for every rotation.
    """
    if _is_torch(m):
        return torch.from_numpy(matrix_to_quat(m.detach().cpu().double().numpy())).to(m)
    m = np.asarray(m, dtype=float)
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    cands = np.stack(
        [
            np.stack([1 + 2 * m00 - tr, m01 + m10, m02 + m20, m21 - m12], -1),
            np.stack([m01 + m10, 1 + 2 * m11 - tr, m12 + m21, m02 - m20], -1),
            np.stack([m02 + m20, m12 + m21, 1 + 2 * m22 - tr, m10 - m01], -1),
            np.stack([m21 - m12, m02 - m20, m10 - m01, 1 + tr], -1),
        ],
        -2,
    )  # (…, 4, 4): candidate i is 4·q_i·q
    diag = np.stack([cands[..., i, i] for i in range(4)], -1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0, -q, q)


def exp_half_parts(hx: Array, hy: Array, hz: Array) -> list[Array]:
    """Unit quaternion [x, y, z, w] = (h·sin|h|/|h|, cos|h|) of a half-angle vector h = θ·axis/2 (rad).

    Components of any equal shapes; sin|h|/|h| by its Taylor series below |h| = 1e-4.
    """
    n2 = hx * hx + hy * hy + hz * hz
    n = _sqrt(n2)
    k = _where(n < 1e-4, 1 - n2 / 6, _sin(n) / _clamp_min(n, 1e-12))
    return [hx * k, hy * k, hz * k, _cos(n)]


def rotvec_to_quat(v: Array) -> Array:
    """Quaternion exp(v/2) of rotation vectors (…, 3) (rad); exact near zero."""
    return _stack(exp_half_parts(v[..., 0] * 0.5, v[..., 1] * 0.5, v[..., 2] * 0.5))


def integrate_body_rates_parts(
    qx: Array, qy: Array, qz: Array, qw: Array, wx: Array, wy: Array, wz: Array, dt: float
) -> list[Array]:
    """[qx, qy, qz, qw] after dt (s) at constant body rates (wx, wy, wz) (rad/s): q ⊗ exp(ω·dt), renormalised.

    Components of any equal shapes (numpy or torch). The structure-of-arrays form the analytical
    model integrates with (MPPI's hot path).
    """
    h = 0.5 * dt
    dx, dy, dz, c = exp_half_parts(wx * h, wy * h, wz * h)
    nqx = qw * dx + qx * c + qy * dz - qz * dy
    nqy = qw * dy - qx * dz + qy * c + qz * dx
    nqz = qw * dz + qx * dy - qy * dx + qz * c
    nqw = qw * c - qx * dx - qy * dy - qz * dz
    inv = _rsqrt(nqx * nqx + nqy * nqy + nqz * nqz + nqw * nqw)
    return [nqx * inv, nqy * inv, nqz * inv, nqw * inv]


def integrate_body_rates(q: Array, ang_vel_body: Array, dt: float) -> Array:
    """Attitude after dt (s) at constant body rates (…, 3) (rad/s): q ⊗ exp(ω·dt), renormalised."""
    w = ang_vel_body
    return _stack(integrate_body_rates_parts(q[..., 0], q[..., 1], q[..., 2], q[..., 3],
                                             w[..., 0], w[..., 1], w[..., 2], dt))


def rotate(q: Array, v: Array) -> Array:
    """Rotate body vectors v (…, 3) to the world frame by quaternions q (…, 4)."""
    m = quat_to_matrix(q)
    return (m @ v[..., None])[..., 0]


def rotate_inverse(q: Array, v: Array) -> Array:
    """Rotate world vectors v (…, 3) into the body frame of quaternions q (…, 4)."""
    m = quat_to_matrix(q)
    return (v[..., None, :] @ m)[..., 0, :]


def rotation_angle(r_d: Array, r: Array) -> Array:
    """Angle (rad) of the relative rotation R_dᵀ·R between matrices (…, 3, 3), in [0, π]."""
    rel = r_d.swapaxes(-1, -2) @ r if not _is_torch(r) else r_d.transpose(-1, -2) @ r
    tr = rel[..., 0, 0] + rel[..., 1, 1] + rel[..., 2, 2]
    # atan2(‖skew‖, trace−1) is accurate at small and large angles alike.
    s = _stack([rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0], rel[..., 1, 0] - rel[..., 0, 1]])
    return _atan2(_norm(s)[..., 0], tr - 1)
