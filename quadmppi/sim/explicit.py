"""The paper's "explicit physics": rigid-body equations integrated at 240 Hz, vectorised in numpy."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from quadmppi.core import rotations
from quadmppi.core.params import QuadParams
from quadmppi.sim.base import Simulator
from quadmppi.sim.effects import EffectsSpec
from quadmppi.sim.effects_state import wind_force_body


def motor_wrench(params: QuadParams, rpm: np.ndarray, kf: np.ndarray | None = None,
                 km: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Total thrust (N,) (N) along body z and body torque (N, 3) (N·m) from motor speeds (N, 4).

    Roll/pitch torques are Σ r_i × (0, 0, F_i) over the motor positions r_i; yaw is
    km·Σ s_i·ω_i² with the motors' spin signs s_i. ``kf``, ``km`` (N,) replace the params' coefficients
    per drone (parameter spread).
    """
    w2 = rpm**2
    forces = (params.kf if kf is None else kf[:, None]) * w2
    r = params.motor_positions
    yaw = w2 @ np.asarray(params.yaw_signs)
    tau = np.stack([forces @ r[:, 1], -(forces @ r[:, 0]), (params.km if km is None else km) * yaw], axis=-1)
    return forces.sum(axis=1), tau


class ExplicitSim(Simulator):
    """Thrust along body z, gravity, motor torques and the gyroscopic term ω×Jω.

    Semi-implicit Euler at 240 Hz: velocities first, then positions; attitude by the quaternion
    exponential map of the **body** rates. No damping, no aerodynamic extras; the realistic
    ``effects`` (``quadmppi.sim.effects``) as in :class:`~quadmppi.sim.base.Simulator` — the wind acts
    through the drag formula's wind part only (this backend has no drag of its own).
    """

    def __init__(self, n_drones: int, params: QuadParams | None = None, effects: EffectsSpec = None,
                 seed: int = 0, drone_ids: Sequence[int] | None = None) -> None:
        super().__init__(n_drones, params, effects, seed, drone_ids)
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
        fx = self._fx
        if fx is not None and fx.spread:
            thrust, tau = motor_wrench(p, rpm, fx.kf, fx.km)
            mass, inertia = fx.mass, fx.inertia
        else:
            thrust, tau = motor_wrench(p, rpm)
            mass, inertia = p.mass, self._inertia
        rot = rotations.quat_to_matrix(q)
        acc = rot[:, :, 2] * (thrust / mass)[:, None] + self._gravity
        if fx is not None and fx.has_wind:
            force = np.einsum("nij,nj->ni", rot, wind_force_body(p, rpm, rot, fx.wind))
            acc = acc + force / np.reshape(mass, (-1, 1))
        jw = w * inertia
        w_dot = (tau - np.cross(w, jw)) / inertia
        x[:, 7:10] += acc * dt
        x[:, 0:3] += x[:, 7:10] * dt
        x[:, 10:13] += w_dot * dt
        x[:, 3:7] = rotations.integrate_body_rates(q, x[:, 10:13], dt)
