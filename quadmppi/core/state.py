"""The canonical, batched drone state (docs/design.md)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError

STATE_DIM = 13
"""Length of the flat state vector [pos(3), quat(4), vel(3), ang_vel(3)]."""


def crash_flags(
    z: rotations.Array, qx: rotations.Array, qy: rotations.Array, finite: rotations.Array, collision_half_height: float
) -> rotations.Array:
    """The crash test (numpy or torch, any equal shapes, by operators only).

    True where the centre of mass is less than ``collision_half_height`` (m) above the ground (the
    collision cylinder's bottom is below z = 0), the drone is flipped (body z pointing down,
    R[2, 2] < 0), or its state is not ``finite`` (a boolean array the caller computes, so each layout
    can check finiteness its cheapest way).
    """
    return (z < collision_half_height) | (rotations.body_z_up_parts(qx, qy) < 0) | ~finite


def _as_batch(name: str, value: npt.ArrayLike, width: int, n: int | None) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != width or (n is not None and arr.shape[0] != n):
        want = f"({n if n is not None else 'N'}, {width})"
        raise ConfigError(f"{name} has shape {np.shape(value)}; expected {want}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} contains NaN or inf; every entry must be finite")
    return arr


@dataclass(frozen=True)
class DroneState:
    """States of N drones; a single drone is N = 1."""

    pos: np.ndarray
    """Position of the centre of mass, world frame (ENU), shape (N, 3) (m)."""
    quat: np.ndarray
    """Attitude quaternion (x, y, z, w), body→world, shape (N, 4)."""
    vel: np.ndarray
    """Linear velocity, world frame, shape (N, 3) (m/s)."""
    ang_vel: np.ndarray
    """Angular velocity, **body** frame (body rates p, q, r), shape (N, 3) (rad/s)."""
    crashed: np.ndarray
    """True for drones that touched the ground, went below z = 0 or flipped, shape (N,)."""

    @classmethod
    def create(
        cls,
        pos: npt.ArrayLike,
        quat: npt.ArrayLike | None = None,
        vel: npt.ArrayLike | None = None,
        ang_vel: npt.ArrayLike | None = None,
        crashed: npt.ArrayLike | None = None,
    ) -> DroneState:
        """Validated state; omitted fields default to level, at rest, not crashed."""
        p = _as_batch("pos", pos, 3, None)
        n = p.shape[0]
        q = _as_batch("quat", np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)) if quat is None else quat, 4, n)
        norms = np.linalg.norm(q, axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-3):
            raise ConfigError(f"quat must be unit quaternions (x, y, z, w); got norms {norms}")
        v = _as_batch("vel", np.zeros((n, 3)) if vel is None else vel, 3, n)
        w = _as_batch("ang_vel", np.zeros((n, 3)) if ang_vel is None else ang_vel, 3, n)
        c = np.zeros(n, dtype=bool) if crashed is None else np.asarray(crashed, dtype=bool).reshape(n)
        return cls(p, q / norms[:, None], v, w, c)

    @classmethod
    def hover(cls, pos: npt.ArrayLike, yaw: npt.ArrayLike = 0.0) -> DroneState:
        """Drones at rest at positions (N, 3) (m) with yaw (rad, scalar or (N,))."""
        p = _as_batch("pos", pos, 3, None)
        yaw = np.broadcast_to(np.asarray(yaw, dtype=float), (p.shape[0],))
        rpy = np.stack([np.zeros_like(yaw), np.zeros_like(yaw), yaw], axis=-1)
        return cls.create(p, rotations.rpy_to_quat(rpy))

    @classmethod
    def from_array(cls, x: np.ndarray, crashed: npt.ArrayLike | None = None) -> DroneState:
        """From flat states (N, 13) = [pos, quat, vel, ang_vel]."""
        x = _as_batch("state", x, STATE_DIM, None)
        return cls.create(x[:, 0:3], x[:, 3:7], x[:, 7:10], x[:, 10:13], crashed)

    @property
    def n(self) -> int:
        """Number of drones N."""
        return self.pos.shape[0]

    @property
    def rpy(self) -> np.ndarray:
        """Roll, pitch, yaw, shape (N, 3) (rad)."""
        return rotations.quat_to_rpy(self.quat)

    @property
    def rotation(self) -> np.ndarray:
        """Body→world rotation matrices, shape (N, 3, 3)."""
        return rotations.quat_to_matrix(self.quat)

    @property
    def ang_vel_world(self) -> np.ndarray:
        """Angular velocity in the world frame, shape (N, 3) (rad/s)."""
        return rotations.rotate(self.quat, self.ang_vel)

    def as_array(self) -> np.ndarray:
        """Flat states (N, 13) = [pos, quat, vel, ang_vel(body)]."""
        return np.concatenate([self.pos, self.quat, self.vel, self.ang_vel], axis=1)

    def vector12(self) -> np.ndarray:
        """The paper's cost vector (N, 12) = [pos, rpy, vel, ang_vel(body)]."""
        return np.concatenate([self.pos, self.rpy, self.vel, self.ang_vel], axis=1)
