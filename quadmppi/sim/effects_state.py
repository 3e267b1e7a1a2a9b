"""The runtime state of N drones' effects: motor speeds, latency buffers, drawn charge, gusts, estimate noise.

:class:`EffectState` advances the effects of :mod:`quadmppi.sim.effects` one 240 Hz substep at a time for every
drone of a simulator (order: latency buffer → battery scale → motor lag → the backend's wrench); :class:`GustField`
holds the Dryden filters' states.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict

import numpy as np

from quadmppi.core import aero, rotations
from quadmppi.core.params import DT_PHYSICS, QuadParams
from quadmppi.sim.effects import Battery, DroneStreams, DrydenGust, Effects


class GustField:
    """Dryden gusts of N drones, the exact discretisation of the forming filters at a fixed Δt.

    Per drone a 5-state linear system x ← A_d x + L_d n (n ~ N(0, I)), gust = C x in the gust axes; A_d = e^{AΔt},
    L_d L_dᵀ = ∫₀^Δt e^{Aτ} Q e^{Aᵀτ} dτ (Van Loan), Q = π·BBᵀ. Started from the stationary distribution.
    """

    def __init__(self, gusts: list[DrydenGust | None], axes: np.ndarray, rng: np.random.Generator | DroneStreams,
                 dt: float = DT_PHYSICS) -> None:
        from scipy.linalg import expm, solve_continuous_lyapunov

        n = len(gusts)
        self.rng = rng
        self.ad = np.zeros((n, 5, 5))
        self.ld = np.zeros((n, 5, 5))
        self.c = np.zeros((n, 3, 5))
        p0 = np.zeros((n, 5, 5))
        for i, g in enumerate(gusts):
            if g is None:
                continue
            a, q, c = np.zeros((5, 5)), np.zeros((5, 5)), np.zeros((3, 5))
            for axis, (fa, _, fc) in enumerate(g.filters()):
                sl = slice(0, 1) if axis == 0 else slice(2 * axis - 1, 2 * axis + 1)
                a[sl, sl], c[axis, sl] = fa, fc[0]
                q[sl.stop - 1, sl.stop - 1] = math.pi  # B drives each filter's last state
            m = np.zeros((10, 10))
            m[:5, :5], m[:5, 5:], m[5:, 5:] = -a * dt, q * dt, a.T * dt
            em = expm(m)
            ad = em[5:, 5:].T
            self.ad[i], self.ld[i], self.c[i] = ad, _psd_sqrt(ad @ em[:5, 5:]), axes[i] @ c
            p0[i] = solve_continuous_lyapunov(a, -q)
        self.x = np.einsum("nij,nj->ni", np.stack([_psd_sqrt(p) for p in p0]), rng.standard_normal((n, 5)))

    def velocity(self) -> np.ndarray:
        """Current gust velocities, world frame, shape (N, 3) (m/s)."""
        return np.einsum("nij,nj->ni", self.c, self.x)

    def step(self) -> np.ndarray:
        """Advance one Δt; returns the gust velocities, world frame, shape (N, 3) (m/s)."""
        self.x = np.einsum("nij,nj->ni", self.ad, self.x) + np.einsum("nij,nj->ni", self.ld,
                                                                     self.rng.standard_normal(self.x.shape))
        return self.velocity()


def _psd_sqrt(m: np.ndarray) -> np.ndarray:
    """A square root L (L Lᵀ = m) of a symmetric positive semi-definite matrix."""
    w, v = np.linalg.eigh(0.5 * (m + m.T))
    return v * np.sqrt(np.clip(w, 0.0, None))


def wind_force_body(params: QuadParams, rpm: np.ndarray, rot: np.ndarray, wind: np.ndarray) -> np.ndarray:
    """The wind's part of the drag, body frame (N), shape (N, 3): drag_body(ω, −Rᵀw) for world wind w (N, 3) (m/s)."""
    return aero.drag_body(params, rpm, -np.einsum("nji,nj->ni", rot, wind))


class EffectState:
    """The effects' state of N drones during one episode: motor speeds, latency buffer, charge, gusts."""

    def __init__(self, drones: list[Effects], params: QuadParams, rng_gust: np.random.Generator | DroneStreams,
                 rng_noise: np.random.Generator | DroneStreams, dt: float = DT_PHYSICS) -> None:
        n = len(drones)
        self.drones = drones
        self.dt = dt
        self.nominal = params
        self.drone_params = [e.spread.apply(params) if e.spread is not None else params for e in drones]
        self.motor = any(e.motor is not None for e in drones)
        self.decay = np.array([e.motor.decay(dt) if e.motor is not None else 0.0 for e in drones])[:, None]
        self.delay = np.array([e.latency.substeps if e.latency is not None else 0 for e in drones], dtype=int)
        self.latency = bool(self.delay.any())
        self.battery = any(e.battery is not None for e in drones)
        self._batteries = [e.battery for e in drones]
        self.spread = any(e.spread is not None for e in drones)
        self.mass = np.array([p.mass for p in self.drone_params])
        self.inertia = np.array([p.inertia for p in self.drone_params])
        self.kf = np.array([p.kf for p in self.drone_params])
        self.km = np.array([p.km for p in self.drone_params])
        self.kf_factor = self.kf / params.kf
        self.drag_factor = np.array([e.spread.drag if e.spread is not None else 1.0 for e in drones])
        self.has_wind = any(e.wind is not None for e in drones)
        self.steady = np.array([e.wind.steady if e.wind is not None else (0.0, 0.0, 0.0) for e in drones])
        gusts = [e.wind.gust if e.wind is not None and e.wind.gust is not None and max(e.wind.gust.sigma) > 0
                 else None for e in drones]
        self.gusts = (GustField(gusts, np.stack([e.wind.gust_axes() if e.wind is not None else np.eye(3)
                                                 for e in drones]), rng_gust, dt)
                      if any(g is not None for g in gusts) else None)
        self.wind = self.steady + (self.gusts.velocity() if self.gusts is not None else 0.0)
        self.estimate = any(e.estimate is not None for e in drones)
        zero = (0.0, 0.0, 0.0)
        self.noise_std = {k: np.array([getattr(e.estimate, k) if e.estimate is not None else zero for e in drones])
                          for k in ("pos", "att", "vel", "ang_vel")}
        self.rng_noise = rng_noise
        self.estimate_delay = np.array([e.estimate.delay_substeps if e.estimate is not None else 0 for e in drones],
                                       dtype=int)
        self.delayed = bool(self.estimate_delay.any())
        self._history = np.zeros((int(self.estimate_delay.max()) + 1, n, 6))
        self._history_slot = 0
        bat = [b or Battery() for b in self._batteries]
        self._b = {k: np.array([getattr(b, k) for b in bat]) for k in asdict(Battery())}
        self._b_on = np.array([b is not None for b in self._batteries])
        self.drawn = self._b["initial_drawn"] * self._b_on
        self.omega = np.zeros((n, 4))
        self.voltage = np.full(n, np.nan)
        self._buffer = np.zeros((int(self.delay.max()) + 1, n, 4))
        self._slot = 0

    def hover_rpm(self) -> np.ndarray:
        """Each simulated drone's own hover speed √(m g / 4 kf) (RPM), shape (N,)."""
        return np.sqrt(self.mass * self.nominal.gravity / (4.0 * self.kf))

    def reset(self, motor_rpm: np.ndarray) -> None:
        """Motors at ``motor_rpm`` (N, 4), the latency buffer filled with the commands that hold them."""
        self.omega = motor_rpm.copy()
        cmd = motor_rpm.copy()
        if self.battery:
            v, _ = self._voltage(self.omega)
            self.voltage = np.where(self._b_on, v, np.nan)
            up = self._speed_scale(np.maximum(v, 1e-9), inverse=True)
            cmd = np.where(self._b_on[:, None], motor_rpm * up[:, None], cmd)
        self._buffer[:] = cmd
        self._slot = 0

    def _speed_scale(self, v: np.ndarray, inverse: bool = False) -> np.ndarray:
        """(V/V_ref)^β per drone (``Battery.speed_scale``), or (V_ref/V)^β."""
        r = self._b["v_ref"] / v if inverse else v / self._b["v_ref"]
        beta = self._b["speed_exponent"]
        return r if np.all(beta == 1.0) else r**beta

    def _voltage(self, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        b = self._b
        current = b["current_coeff"] * (omega**2).sum(axis=1)
        return np.maximum(b["v_full"] - b["dvoc_dq"] * self.drawn - b["r_internal"] * current, 0.0), current

    def substep(self, cmd: np.ndarray) -> np.ndarray:
        """Advance one physics substep under the clipped command ``cmd`` (N, 4); returns the motor speeds (RPM)."""
        u = cmd
        if self.latency:
            size = self._buffer.shape[0]
            self._buffer[self._slot % size] = cmd
            u = self._buffer[(self._slot - self.delay) % size, np.arange(len(self.delay))]
            self._slot += 1
        if self.battery:
            v, current = self._voltage(self.omega)
            self.voltage = np.where(self._b_on, v, np.nan)
            self.drawn = self.drawn + current * self.dt * self._b_on
            u = np.where(self._b_on[:, None], u * self._speed_scale(v)[:, None], u)
        self.omega = u + (self.omega - u) * self.decay if self.motor else np.array(u, copy=True)
        if self.gusts is not None:
            self.wind = self.steady + self.gusts.step()
        return self.omega

    def record(self, x: np.ndarray, fill: bool = False) -> None:
        """Keep the positions and velocities of flat states x (N, 13) after a substep (``fill``: the whole history)."""
        pv = np.concatenate([x[:, 0:3], x[:, 7:10]], axis=1)
        if fill:
            self._history[:] = pv
            self._history_slot = 0
            return
        self._history_slot += 1
        self._history[self._history_slot % self._history.shape[0]] = pv

    def observe(self, x: np.ndarray) -> np.ndarray:
        """Flat states (N, 13) plus estimate noise, positions and velocities as old as their delay (a new array)."""
        if self.delayed:
            size = self._history.shape[0]
            old = self._history[(self._history_slot - self.estimate_delay) % size, np.arange(x.shape[0])]
            x = x.copy()
            x[:, 0:3], x[:, 7:10] = old[:, 0:3], old[:, 3:6]
        return add_estimate_noise(x, self.noise_std, lambda: self.rng_noise.standard_normal((x.shape[0], 3)))


def add_estimate_noise(x: rotations.Array, std: dict, normal: Callable[[], rotations.Array]) -> rotations.Array:
    """Kinematic states x (N, ≥ 13; numpy or torch) plus estimate noise, as a new array (columns past 13 kept).

    ``std`` holds the standard deviations 'pos' (m), 'att' (rad, a body-frame rotation vector: q ⊗ exp(δθ)),
    'vel' (m/s) and 'ang_vel' (rad/s), each (3,) or (N, 3); ``normal()`` draws (N, 3) standard normals, called
    in that order (the one definition of the noise the controller sees, ``EstimateNoise``).
    """
    out = x.clone() if hasattr(x, "clone") else x.copy()  # torch / numpy
    out[:, 0:3] += std["pos"] * normal()
    out[:, 3:7] = rotations.quat_multiply(x[:, 3:7], rotations.rotvec_to_quat(std["att"] * normal()))
    out[:, 7:10] += std["vel"] * normal()
    out[:, 10:13] += std["ang_vel"] * normal()
    return out
