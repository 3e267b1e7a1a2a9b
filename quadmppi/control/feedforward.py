"""Feed-forward motor speeds from differential flatness: the nominal MPPI samples around.

For a reference with acceleration a, jerk j and heading ψ, the collective thrust is f = m‖a + g·e_z‖
(along the flat thrust axis), the body rates ω_d follow from (a, j, ψ, ψ̇) (``tasks.trajectories.
flat_body_rates``) and the body torque is τ = J·ω̇_d + ω_d × J·ω_d (Euler's equation). The wrench
(f, τ) is mixed to motor speeds by inverting the motor model of docs/DESIGN.md §3.1
(f = kf·Σω_i², τ = (kf·Σ y_i ω_i², −kf·Σ x_i ω_i², km·Σ s_i ω_i²)).

Control step k acts from t_k to t_{k+1} = t_k + DT_CTRL, so its feed-forward uses the mean
acceleration of the step (the trajectory's at the midpoint) and the angular acceleration
(ω_d(t_{k+1}) − ω_d(t_k))/DT_CTRL.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, QuadParams, cf2x
from quadmppi.tasks.trajectories import Trajectory, flat_body_rates, stack_samples


def wrench_matrix(params: QuadParams) -> np.ndarray:
    """A (4, 4) with [f, τx, τy, τz] = A · ω² for squared motor speeds ω² (4,) (N, N·m per RPM²)."""
    r = np.asarray(params.motor_positions, dtype=float)
    return np.stack([np.full(4, params.kf), params.kf * r[:, 1], -params.kf * r[:, 0],
                     params.km * np.asarray(params.yaw_signs, dtype=float)])


def mix(thrust: np.ndarray, torque: np.ndarray, params: QuadParams | None = None) -> np.ndarray:
    """Motor speeds (…, 4) (RPM) producing collective thrust (…,) (N) and body torque (…, 3) (N·m).

    Exact where the solution is inside [0, MAX_RPM]²; outside, each squared speed is clipped to
    [0, MAX_RPM²] (the thrust or torque then falls short).
    """
    p = params or cf2x()
    wrench = np.concatenate([np.asarray(thrust, dtype=float)[..., None], np.asarray(torque, dtype=float)], -1)
    w2 = wrench @ np.linalg.inv(wrench_matrix(p)).T
    return np.sqrt(np.clip(w2, 0.0, p.max_rpm**2))


def feedforward_rpm(trajectories: Sequence[Trajectory], t: np.ndarray, params: QuadParams | None = None
                    ) -> np.ndarray:
    """Feed-forward motor speeds (M, N, 4) (RPM) for the control steps starting at times t (M,) (s).

    N trajectories, one per drone; step k is the command held from t[k] to t[k] + DT_CTRL. A
    reference at rest gives HOVER_RPM on every motor.
    """
    p = params or cf2x()
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or not np.isfinite(t).all():
        raise ConfigError(f"t must be a 1-D array of finite times (s), got shape {t.shape}")
    mid = stack_samples(trajectories, t + 0.5 * DT_CTRL)
    ends = [stack_samples(trajectories, t + d) for d in (0.0, DT_CTRL)]
    w0, w1 = (flat_body_rates(s.acc, s.jerk, s.yaw, s.yaw_rate, p.gravity) for s in ends)
    f = mid.acc + np.array([0.0, 0.0, p.gravity])
    thrust = p.mass * np.linalg.norm(f, axis=-1)
    J = np.asarray(p.inertia, dtype=float)
    w = 0.5 * (w0 + w1)
    torque = J * (w1 - w0) / DT_CTRL + np.cross(w, J * w)
    return mix(thrust, torque, p)
