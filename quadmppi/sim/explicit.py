"""The paper's "explicit physics": rigid-body equations integrated at 240 Hz, vectorised in numpy."""

from __future__ import annotations

import numpy as np

from quadmppi.core import rotations
from quadmppi.core.params import QuadParams
from quadmppi.sim.base import Simulator


def motor_wrench(params: QuadParams, rpm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Total thrust (N,) (N) along body z and body torque (N, 3) (N·m) from motor speeds (N, 4).

    Roll/pitch torques are Σ r_i × (0, 0, F_i) over the motor positions r_i; yaw is
    km·Σ s_i·ω_i² with the motors' spin signs s_i.
    """
    w2 = rpm**2
    forces = params.kf * w2
    r = params.motor_positions
    tau = np.stack(
        [forces @ r[:, 1], -(forces @ r[:, 0]), params.km * (w2 @ np.asarray(params.yaw_signs))], axis=-1
    )
    return forces.sum(axis=1), tau


class ExplicitSim(Simulator):
    """Thrust along body z, gravity, motor torques and the gyroscopic term ω×Jω.

    Semi-implicit Euler at 240 Hz: velocities first, then positions; attitude by the quaternion
    exponential map of the **body** rates. No damping, no aerodynamic extras.
    """

    def __init__(self, n_drones: int, params: QuadParams | None = None) -> None:
        super().__init__(n_drones, params)
        self._x = np.zeros((self.n_drones, 13))
        self._x[:, 6] = 1.0
        self._inertia = np.asarray(self.params.inertia)
        self._gravity = np.array([0.0, 0.0, -self.params.gravity])

    def _set_state(self, x: np.ndarray, mask: np.ndarray | None = None) -> None:
        if mask is None:
            self._x[:] = x
        else:
            self._x[mask] = x[mask]

    def _get_state(self) -> np.ndarray:
        return self._x.copy()

    def _physics_step(self, rpm: np.ndarray) -> None:
        x, p, dt = self._x, self.params, self.dt
        q, w = x[:, 3:7], x[:, 10:13]
        thrust, tau = motor_wrench(p, rpm)
        rot = rotations.quat_to_matrix(q)
        acc = rot[:, :, 2] * (thrust / p.mass)[:, None] + self._gravity
        jw = w * self._inertia
        w_dot = (tau - np.cross(w, jw)) / self._inertia
        x[:, 7:10] += acc * dt
        x[:, 0:3] += x[:, 7:10] * dt
        x[:, 10:13] += w_dot * dt
        x[:, 3:7] = rotations.integrate_body_rates(q, x[:, 10:13], dt)
