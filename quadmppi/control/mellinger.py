"""The Crazyflie firmware's Mellinger controller ("controller 2"), written from its documented structure and defaults.

One loop (the firmware runs it at 500 Hz; here at the physics rate, 240 Hz), in the firmware's units (N, PWM):

1. **Force** (N): F = m·(a_sp + g·e_z) + K_p·e_p + K_d·e_v + K_i·∫e_p dt with e_p = p_sp − p, e_v = v_sp − v,
   the integral clamped per axis (±2 m·s in x, y; ±0.4 m·s in z). A position setpoint stream carries no velocity
   or acceleration (v_sp = a_sp = 0), so a ramp at v is followed K_d·v/K_p behind: a lag of K_d/K_p, 0.5 s in x and
   y (0.32 s in z).
2. **Thrust** (PWM): 132000 PWM per N of F·z_B, z_B the body z axis: the tilt is compensated by projecting F.
3. **Attitude**: z_d = F/‖F‖, x_d from the held heading ψ_d (y_d = z_d × [cos ψ_d, sin ψ_d, 0] normalised,
   x_d = y_d × z_d), e_R = vee(R_dᵀR − RᵀR_d) (no ½: the gains absorb it), and the moments (PWM units)
   M = −k_R·e_R − k_ω·ω + k_iM·∫(−e_R) dt + k_dω·d(−ω)/dt, the last on roll and pitch only, each clamped to ±32000;
   with no thrust, no moments and the integrals reset.
4. **Mixing** as the PID's (``control.firmware``): PWM_i = thrust + ½·M_x·r_i + ½·M_y·p_i + M_z·s_i, each motor clamped
   to [0, 65535] and mapped to RPM by the drone's motor map.

Gains (:class:`MellingerGains`) are the firmware's defaults (``controller_mellinger.c``, CF_MASS 29 g of
``platform_defaults_cf2.h``). Angles and moments are in this project's right-handed body frame; the firmware's
legacy pitch and yaw signs are absorbed in the mixer, as for the PID.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
import numpy.typing as npt

from quadmppi.control.firmware import FirmwareController
from quadmppi.control.pid import _unit, _vee_skew_part, mixer_matrix
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, DT_PHYSICS, PWM_FULL, QuadParams, cf2x
from quadmppi.core.state import DroneState
from quadmppi.core.validation import check_fields
from quadmppi.tasks.trajectories import Trajectory, stack_samples

GRAVITY_FIRMWARE = 9.81
"""The firmware's g (m/s²)."""


@dataclass(frozen=True)
class MellingerGains:
    """The firmware's Mellinger defaults; units per field."""

    mass: float = 0.029
    """The mass the controller assumes (kg): the firmware's CF_MASS."""
    mass_thrust: float = 132000.0
    """PWM per N of commanded thrust."""
    kp_xy: float = 0.4
    """N per m."""
    kd_xy: float = 0.2
    """N per (m/s)."""
    ki_xy: float = 0.05
    """N per (m·s)."""
    i_range_xy: float = 2.0
    """|∫e_p dt| ≤ i_range_xy (m·s), x and y."""
    kp_z: float = 1.25
    """N per m."""
    kd_z: float = 0.4
    """N per (m/s)."""
    ki_z: float = 0.05
    """N per (m·s)."""
    i_range_z: float = 0.4
    """|∫e_z dt| ≤ i_range_z (m·s)."""
    kR_xy: float = 70000.0
    """PWM per unit of e_R, roll and pitch."""
    kw_xy: float = 20000.0
    """PWM per rad/s, roll and pitch."""
    ki_m_xy: float = 0.0
    """PWM per unit of ∫e_R dt, roll and pitch."""
    i_range_m_xy: float = 1.0
    """|∫e_R dt| ≤ i_range_m_xy (s), roll and pitch."""
    kR_z: float = 60000.0
    """PWM per unit of e_R, yaw."""
    kw_z: float = 12000.0
    """PWM per rad/s, yaw."""
    ki_m_z: float = 500.0
    """PWM per unit of ∫e_R dt, yaw."""
    i_range_m_z: float = 1500.0
    """|∫e_R dt| ≤ i_range_m_z (s), yaw."""
    kd_omega_rp: float = 200.0
    """PWM per rad/s², on the change of the roll and pitch rates."""
    moment_limit: float = 32000.0
    """|M| ≤ moment_limit (PWM units) per axis."""

    def __post_init__(self) -> None:
        check_fields(self)
        for f in fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v) or v < 0 or (f.name in ("mass", "mass_thrust", "moment_limit") and v == 0):
                raise ConfigError(f"MellingerGains.{f.name}={v!r} must be a finite number ≥ 0 (> 0 for mass, "
                                  "mass_thrust and moment_limit)")


class FirmwareMellinger(FirmwareController):
    """The firmware's Mellinger controller tracking trajectories' positions (a :class:`Controller`).

    Args:
        params: the drone the controller believes it flies: its motor map turns PWM into RPM.
        gains: the controller's gains (default: the firmware's).
        inner_hz: the loop's rate (Hz), the physics rate: each ``inner_loop`` call is 1/inner_hz.
    """

    def __init__(self, params: QuadParams | None = None, gains: MellingerGains | None = None,
                 inner_hz: float = 1.0 / DT_PHYSICS) -> None:
        if not isinstance(gains, MellingerGains | None):
            raise ConfigError(f"gains must be a MellingerGains or None, got {type(gains).__name__}")
        if isinstance(inner_hz, bool) or not isinstance(inner_hz, int | float) or not math.isfinite(inner_hz) \
                or inner_hz * DT_CTRL < 1 - 1e-9:
            raise ConfigError(f"inner_hz={inner_hz!r} must be a rate ≥ 48 Hz")
        self.params = params or cf2x()
        self.gains = gains or MellingerGains()
        self.inner_hz = float(inner_hz)
        self.mixer = mixer_matrix(self.params)
        g = self.gains
        self._kp = np.array([g.kp_xy, g.kp_xy, g.kp_z])
        self._kd = np.array([g.kd_xy, g.kd_xy, g.kd_z])
        self._ki = np.array([g.ki_xy, g.ki_xy, g.ki_z])
        self._i_range = np.array([g.i_range_xy, g.i_range_xy, g.i_range_z])
        self._kR = np.array([g.kR_xy, g.kR_xy, g.kR_z])
        self._kw = np.array([g.kw_xy, g.kw_xy, g.kw_z])
        self._ki_m = np.array([g.ki_m_xy, g.ki_m_xy, g.ki_m_z])
        self._i_range_m = np.array([g.i_range_m_xy, g.i_range_m_xy, g.i_range_m_z])
        self._kd_w = np.array([g.kd_omega_rp, g.kd_omega_rp, 0.0])
        self._n = 0

    def reset(self, state: DroneState, trajectories: Sequence[Trajectory], end_s: npt.ArrayLike | None = None,
              thrust: npt.ArrayLike | None = None) -> None:
        """Start an episode: fresh integrals, the heading held at the start's yaw.

        ``thrust`` (PWM, scalar or (E,)): start in flight with the z integral holding what of that thrust the assumed
        weight does not (clamped to its range), as a controller that has been flying would.
        """
        from quadmppi.control.tracker import _Episode  # the reference grid shared by every tracker

        self._episode = ep = _Episode(state, trajectories, end_s, 0)
        n, g = ep.E, self.gains
        self._trajectories = ep.trajectories
        self._yaw_d = state.rpy[:, 2].copy()
        self._i_pos = np.zeros((n, 3))
        self._i_att = np.zeros((n, 3))
        self._prev_w: np.ndarray | None = None
        if thrust is not None:
            held = np.broadcast_to(np.asarray(thrust, dtype=float), (n,))
            if not np.all(np.isfinite(held)) or np.any(held < 0) or np.any(held > PWM_FULL):
                raise ConfigError(f"thrust={thrust!r:.80} must be {n} PWM values in [0, {PWM_FULL:g}]")
            if g.ki_z > 0:
                extra = held / g.mass_thrust - g.mass * GRAVITY_FIRMWARE
                self._i_pos[:, 2] = np.clip(extra / g.ki_z, -g.i_range_z, g.i_range_z)
        self._t = 0.0
        self._n = n
        self.last_pwm = np.full((n, 4), g.mass * GRAVITY_FIRMWARE * g.mass_thrust)
        """The motor PWM of the last loop (N, 4)."""

    def _loop(self, state: DroneState) -> np.ndarray:
        if state.n != self._n:
            raise ConfigError(f"state holds {state.n} drones; the episode has {self._n}")
        g, dt = self.gains, 1.0 / self.inner_hz
        t = min(self._t, float(self._episode.end_s.max()))
        e_p = stack_samples(self._trajectories, np.array([t])).pos[0] - state.pos
        e_v = -state.vel  # a position setpoint stream: no velocity or acceleration set
        self._i_pos = np.clip(self._i_pos + e_p * dt, -self._i_range, self._i_range)
        force = self._kp * e_p + self._kd * e_v + self._ki * self._i_pos
        force[:, 2] += g.mass * GRAVITY_FIRMWARE
        rot = state.rotation
        thrust = g.mass_thrust * np.einsum("ni,ni->n", force, rot[:, :, 2])
        z_d = _unit(force)[0]
        x_c = np.stack([np.cos(self._yaw_d), np.sin(self._yaw_d), np.zeros(self._n)], axis=1)
        y_d = _unit(np.cross(z_d, x_c))[0]
        rot_d = np.stack([np.cross(y_d, z_d), y_d, z_d], axis=2)  # columns x_d, y_d, z_d
        e_r = _vee_skew_part(np.swapaxes(rot_d, 1, 2) @ rot - np.swapaxes(rot, 1, 2) @ rot_d)
        self._i_att = np.clip(self._i_att - e_r * dt, -self._i_range_m, self._i_range_m)
        w = state.ang_vel
        dw = np.zeros_like(w) if self._prev_w is None else (w - self._prev_w) / dt
        self._prev_w = w.copy()
        moment = -self._kR * e_r - self._kw * w + self._ki_m * self._i_att - self._kd_w * dw
        off = thrust <= 0  # no thrust: no moments, and the integrals start again (as the firmware resets them)
        moment = np.where(off[:, None], 0.0, np.clip(moment, -g.moment_limit, g.moment_limit))
        self._i_pos[off], self._i_att[off] = 0.0, 0.0
        return self._motor_rpm(np.clip(thrust[:, None] + moment @ self.mixer.T, 0.0, PWM_FULL))
