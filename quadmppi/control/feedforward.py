"""Feed-forward motor speeds from differential flatness: the nominal MPPI samples around.

For a reference with acceleration a, jerk j and heading ψ, the collective thrust is f = m‖a + g·e_z‖
(along the flat thrust axis), the body rates ω_d follow from (a, j, ψ, ψ̇) (``tasks.trajectories.
flat_body_rates``) and the body torque is τ = J·ω̇_d + ω_d × J·ω_d (Euler's equation). The wrench
(f, τ) is mixed to motor speeds by inverting the motor model of docs/design.md
(f = kf·Σω_i², τ = (kf·Σ y_i ω_i², −kf·Σ x_i ω_i², km·Σ s_i ω_i²)).

Control step k acts from t_k to t_{k+1} = t_k + DT_CTRL, so its feed-forward uses the mean
acceleration of the step (the trajectory's at the midpoint) and the angular acceleration
(ω_d(t_{k+1}) − ω_d(t_k))/DT_CTRL.

A reference whose thrust m‖a + g·e_z‖ exceeds what the motors give (thrust2weight·m·g) is planned altitude
first (:func:`within_thrust`): its horizontal acceleration is cut to what the thrust left after the vertical
demand allows, so the plan never tilts the drone past the angle at which it can hold its height. Positions and
velocities keep the reference (the cost still pulls toward it); a reference inside the limit is left as it is.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import fields

import numpy as np

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, QuadParams, cf2x
from quadmppi.tasks.trajectories import (
    Trajectory,
    TrajectorySample,
    flat_attitude,
    flat_body_rates,
    stack_samples,
)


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
    return np.sqrt(np.clip(w2, p.min_rpm**2, p.max_rpm**2))


def within_thrust(s: TrajectorySample, params: QuadParams) -> TrajectorySample:
    """``s`` with each sample's horizontal acceleration and jerk cut to what the motors' thrust allows.

    The demanded specific thrust is a + g·e_z; where its norm exceeds thrust2weight·g (m/s²), the vertical part
    a_z + g is kept (altitude first, within the limit) and the horizontal acceleration scaled by
    c = √((thrust2weight·g)² − (a_z + g)²) / ‖a_xy‖ (0 where the vertical demand alone is over the limit), its
    jerk by the same c (the cut's own rate ignored). Positions, velocities and heading are unchanged. A sample
    set inside the limit everywhere is returned as it is (the same object): the plan of a feasible reference is
    bit for bit the unlimited one.
    """
    limit = params.thrust2weight * params.gravity
    vertical = s.acc[..., 2] + params.gravity
    horizontal = np.linalg.norm(s.acc[..., :2], axis=-1)
    over = horizontal**2 + vertical**2 > limit**2
    if not over.any():
        return s
    room = np.sqrt(np.maximum(limit**2 - np.minimum(vertical, limit) ** 2, 0.0))
    cut = np.where(over, room / np.where(over, horizontal, 1.0), 1.0)[..., None]
    acc, jerk = s.acc.copy(), s.jerk.copy()
    acc[..., :2] *= cut
    jerk[..., :2] *= cut
    acc[..., 2] = np.where(over, np.minimum(vertical, limit) - params.gravity, s.acc[..., 2])
    return TrajectorySample(s.pos, s.vel, acc, jerk, s.yaw, s.yaw_rate)


def _wrench_rpm(mid: TrajectorySample, start: TrajectorySample, end: TrajectorySample, p: QuadParams,
                acc_offset: np.ndarray | None = None, ang_acc_offset: np.ndarray | None = None) -> np.ndarray:
    """Motor speeds (…, 4) of the steps whose midpoint, start and end samples are given (see the module).

    acc_offset (…, 3) (world, m/s²) and ang_acc_offset (…, 3) (body, rad/s²): an acceleration the world
    adds that the model lacks; the drone then has to produce a − acc_offset and ω̇_d − ang_acc_offset.
    """
    da = 0.0 if acc_offset is None else acc_offset
    w0, w1 = (flat_body_rates(s.acc - da, s.jerk, s.yaw, s.yaw_rate, p.gravity) for s in (start, end))
    f = mid.acc - da + np.array([0.0, 0.0, p.gravity])
    thrust = p.mass * np.linalg.norm(f, axis=-1)
    J = np.asarray(p.inertia, dtype=float)
    w = 0.5 * (w0 + w1)
    alpha = (w1 - w0) / DT_CTRL - (0.0 if ang_acc_offset is None else ang_acc_offset)
    torque = J * alpha + np.cross(w, J * w)
    return mix(thrust, torque, p)


def _check_times(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or not np.isfinite(t).all():
        raise ConfigError(f"t must be a 1-D array of finite times (s), got shape {t.shape}")
    return t


def feedforward_rpm(trajectories: Sequence[Trajectory], t: np.ndarray, params: QuadParams | None = None
                    ) -> np.ndarray:
    """Feed-forward motor speeds (M, N, 4) (RPM) for the control steps starting at times t (M,) (s).

    N trajectories, one per drone; step k is the command held from t[k] to t[k] + DT_CTRL. A
    reference at rest gives HOVER_RPM on every motor; one beyond the motors' thrust is planned altitude first
    (:func:`within_thrust`).
    """
    p = params or cf2x()
    t = _check_times(t)
    return _wrench_rpm(*(within_thrust(stack_samples(trajectories, t + d), p) for d in (0.5 * DT_CTRL, 0.0, DT_CTRL)),
                       p)


class FlatPlan:
    """The cost's reference rows and the feed-forward of a batch of trajectories, re-solved for a model error.

    With an estimated unmodelled acceleration a_d (world) the attitude that tracks the path is the one
    whose thrust gives a − a_d, not a: :meth:`window` recomputes the reference attitude, body rates and
    feed-forward RPM of a horizon from the flat outputs with that offset (zero offsets and a reference within
    the thrust: exactly :func:`~quadmppi.tasks.trajectories.reference` and :func:`feedforward_rpm`). Positions and
    velocities, and so every metric, keep the original reference; the acceleration the attitude and
    feed-forward follow is the reference's within the motors' thrust (:func:`within_thrust`).

    Args:
        trajectories: N trajectories, one per drone.
        t: sample times (M,) (s), t[k] = k·DT_CTRL: reference rows are at t[k], step k acts from t[k].
        params: the drone the feed-forward is mixed for (default CF2X).
    """

    def __init__(self, trajectories: Sequence[Trajectory], t: np.ndarray, params: QuadParams | None = None) -> None:
        self.p = params or cf2x()
        t = _check_times(t)
        self.at, self.mid, self.end = (within_thrust(stack_samples(trajectories, t + d), self.p)
                                       for d in (0.0, 0.5 * DT_CTRL, DT_CTRL))
        self.M = len(t)

    def window(self, k: int, T: int, sel: np.ndarray, acc_offset: np.ndarray, ang_acc_offset: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """Reference rows (n, T, 12) at t[k+1 … k+T] and feed-forward RPM (n, T, 4) of steps k … k+T−1.

        sel: the n drones (indices into the N trajectories); acc_offset (world, m/s²) and ang_acc_offset
        (body, rad/s²): the unmodelled accelerations, (n, 3) constant over the horizon or (n, T, 3) one per
        step.
        """
        if k < 0 or k + T + 1 > self.M:
            raise ConfigError(f"window k={k}, T={T} needs samples up to {k + T + 1}; the plan has {self.M}")
        sel = np.asarray(sel)

        def per_step(name: str, a: np.ndarray) -> np.ndarray:  # (1 or T, n, 3), time-major like the samples
            a = np.asarray(a, dtype=float)
            if a.shape == (len(sel), 3):
                return a[None]
            if a.shape == (len(sel), T, 3):
                return np.swapaxes(a, 0, 1)
            raise ConfigError(f"{name} has shape {a.shape}; allowed: ({len(sel)}, 3) or ({len(sel)}, {T}, 3)")

        da, dw = per_step("acc_offset", acc_offset), per_step("ang_acc_offset", ang_acc_offset)

        def cut(s: TrajectorySample, lo: int) -> TrajectorySample:
            return TrajectorySample(*(getattr(s, f.name)[lo:lo + T][:, sel] for f in fields(TrajectorySample)))

        r = cut(self.at, k + 1)
        _, rpy = flat_attitude(r.acc - da, r.yaw, self.p.gravity)
        rates = flat_body_rates(r.acc - da, r.jerk, r.yaw, r.yaw_rate, self.p.gravity)
        ref = np.concatenate([r.pos, rpy, r.vel, rates], axis=-1)
        ff = _wrench_rpm(cut(self.mid, k), cut(self.at, k), cut(self.end, k), self.p, da, dw)
        return np.swapaxes(ref, 0, 1), np.swapaxes(ff, 0, 1)
