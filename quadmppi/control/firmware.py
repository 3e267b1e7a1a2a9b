"""The Crazyflie firmware's default cascaded PID ("controller 1"), written from its documented structure and defaults.

Four loops, each a textbook PID ``out = kp·e + ki·∫e dt + kd·de/dt`` (integral clamped to ``±i_limit``, output to
``±out_limit``), as the firmware runs them in its own units (metres, m/s, **degrees**, deg/s, PWM):

1. **Position** (100 Hz): e = p_sp − p, x and y in the body-yaw frame, z in the world → a velocity setpoint
   (m/s), each axis clamped to ±1.1 m/s. In absolute-position mode the setpoint's own velocity is *not* fed
   forward, so a ramp at speed v is followed v/k_p behind: a lag of 1/k_p = 0.5 s.
2. **Velocity** (100 Hz): e = v_sp − v (body-yaw frame) → desired pitch and roll (deg, ±20°), and
   thrust = 1000·PID_z + 36000 (PWM, at least 20000). The thrust is *not* divided by cos(tilt).
3. **Attitude** (the firmware runs it at 500 Hz; here at the physics rate, 240 Hz): e = angle_d − angle (deg)
   → a body-rate setpoint (deg/s); the yaw error is wrapped to ±180°.
4. **Rate** (same rate): e = ω_d − ω (deg/s) → roll, pitch, yaw commands (PWM units, ±32767), mixed as
   PWM_i = thrust + ½·roll·r_i + ½·pitch·p_i + yaw·s_i with the geometry's signs (``pid.mixer_matrix``), each
   motor clamped to [0, 65535] and mapped to RPM by the drone's motor map (``QuadParams.pwm_to_rpm``).

Gains and limits (:class:`FirmwareGains`) are the firmware's CF2 defaults (``platform_defaults_cf2.h``): position
kp 2 (z: ki 0.5), velocity xy kp 25 ki 1, z kp 25 ki 15, attitude roll/pitch kp 6 ki 3, yaw kp 6 ki 1 kd 0.35,
rate roll/pitch kp 250 ki 500 kd 2.5, yaw kp 120 ki 16.7. Angles follow this project's right-handed
convention (+pitch tips the nose down and accelerates along +x); the firmware's legacy pitch sign is absorbed in
the velocity loop's sign.

:class:`FirmwarePID` is a :class:`~quadmppi.control.tracker.Controller`: ``command`` runs at each 48 Hz control step
and ``inner_loop`` at every physics substep; the position loop runs whenever a 100 Hz tick has passed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from quadmppi.control.pid import mixer_matrix
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, DT_PHYSICS, PWM_FULL, QuadParams, cf2x
from quadmppi.core.state import DroneState
from quadmppi.core.validation import check_fields
from quadmppi.tasks.trajectories import Trajectory, stack_samples

POSITION_HZ = 100.0
"""The firmware's position and velocity loop rate (Hz)."""
FIRMWARE_ATTITUDE_HZ = 500.0
"""The firmware's attitude and rate loop rate (Hz); in our simulators these run at the physics rate (240 Hz)."""


@dataclass(frozen=True)
class AxisGains:
    """One PID axis: gains, integral limit and output limit (0: none), in the loop's own units."""

    kp: float
    ki: float = 0.0
    kd: float = 0.0
    i_limit: float = 5000.0
    """|∫e dt| ≤ i_limit (the firmware's default integration limit is 5000)."""
    out_limit: float = 0.0
    """|out| ≤ out_limit; 0: unlimited."""

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("kp", "ki", "kd", "i_limit", "out_limit"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise ConfigError(f"AxisGains.{name}={v!r} must be a finite number ≥ 0")


@dataclass(frozen=True)
class FirmwareGains:
    """The firmware's default PID (CF2 platform defaults); units per loop in each field's note."""

    pos_xy: AxisGains = AxisGains(2.0, out_limit=1.1)
    """Position x, y (body-yaw frame): (m/s) per m; output ±1.1 m/s (1.0 m/s × 1.1 overhead)."""
    pos_z: AxisGains = AxisGains(2.0, 0.5, out_limit=1.1)
    """Position z: (m/s) per m."""
    vel_xy: AxisGains = AxisGains(25.0, 1.0, out_limit=22.0)
    """Velocity x, y: deg per (m/s); output ±22° (20° × 1.1), then clamped to :attr:`tilt_limit_deg`."""
    vel_z: AxisGains = AxisGains(25.0, 15.0, out_limit=32.767)
    """Velocity z: thousands of PWM per (m/s)."""
    att_rp: AxisGains = AxisGains(6.0, 3.0, i_limit=20.0)
    """Roll and pitch angle: (deg/s) per deg."""
    att_yaw: AxisGains = AxisGains(6.0, 1.0, 0.35, i_limit=360.0)
    """Yaw angle: (deg/s) per deg."""
    rate_rp: AxisGains = AxisGains(250.0, 500.0, 2.5, i_limit=33.3, out_limit=32767.0)
    """Roll and pitch rate: PWM per (deg/s)."""
    rate_yaw: AxisGains = AxisGains(120.0, 16.7, i_limit=166.7, out_limit=32767.0)
    """Yaw rate: PWM per (deg/s)."""
    tilt_limit_deg: float = 20.0
    """Largest commanded roll and pitch (deg)."""
    thrust_base: float = 36000.0
    """Thrust at zero vertical-velocity output (PWM): about the hover command."""
    thrust_min: float = 20000.0
    """Lowest thrust the velocity loop commands (PWM)."""
    thrust_scale: float = 1000.0
    """PWM per unit of the vertical velocity PID's output."""

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("tilt_limit_deg", "thrust_base", "thrust_min", "thrust_scale"):
            v = getattr(self, name)
            if not math.isfinite(v) or v <= 0:
                raise ConfigError(f"FirmwareGains.{name}={v!r} must be a finite number > 0")
        if self.thrust_min > self.thrust_base or self.thrust_base > PWM_FULL:
            raise ConfigError(f"FirmwareGains: thrust_min={self.thrust_min!r} ≤ thrust_base={self.thrust_base!r} ≤ "
                              f"{PWM_FULL:g} PWM is required")


class _Pid:
    """A batch of PID axes (N, A): the firmware's update, error = desired − measured, derivative of the error."""

    def __init__(self, gains: Sequence[AxisGains], n: int, dt: float, wrap_deg: Sequence[bool] | None = None) -> None:
        self.kp, self.ki, self.kd, self.i_lim, self.o_lim = (
            np.array([getattr(g, f) for g in gains]) for f in ("kp", "ki", "kd", "i_limit", "out_limit"))
        self.dt = dt
        self.wrap = np.array(wrap_deg if wrap_deg is not None else [False] * len(gains))
        self.integ = np.zeros((n, len(gains)))
        self.prev = np.zeros((n, len(gains)))

    def reset(self) -> None:
        self.integ[:] = 0.0
        self.prev[:] = 0.0

    def update(self, desired: np.ndarray, measured: np.ndarray) -> np.ndarray:
        err = desired - measured
        if self.wrap.any():
            err = np.where(self.wrap, (err + 180.0) % 360.0 - 180.0, err)
        self.integ = np.clip(self.integ + err * self.dt, -self.i_lim, self.i_lim)
        deriv = (err - self.prev) / self.dt
        self.prev = err
        out = self.kp * err + self.ki * self.integ + self.kd * deriv
        return np.where(self.o_lim > 0, np.clip(out, -self.o_lim, self.o_lim), out)


def euler_deg(state: DroneState) -> np.ndarray:
    """Roll, pitch, yaw (N, 3) (deg) of the state's attitude (ZYX Euler angles)."""
    return np.degrees(state.rpy)


class FirmwareController:
    """What the firmware's controllers share (a :class:`Controller` each): the loop clock and the motor map.

    ``command`` runs the loops at each 48 Hz control step, ``inner_loop`` at every physics substep (1/inner_hz
    later each); a subclass's ``reset`` sets ``_episode``, ``_t`` and ``_n`` and its ``_loop(state)`` returns RPM
    through :meth:`_motor_rpm`, which keeps the motor PWM in ``last_pwm``.
    """

    params: QuadParams
    inner_hz: float
    _n: int = 0

    def command(self, state: DroneState, t: float) -> np.ndarray:
        """Motor speeds (N, 4) (RPM) for the first physics substep of control step t (s)."""
        if self._n == 0:
            raise ConfigError("call reset(state, trajectories) before command")
        self._episode.step_of(t)
        self._t = float(t)
        return self._loop(state)

    @property
    def inner_loop(self) -> Callable[[DroneState], np.ndarray] | None:
        """The controller's loops, one physics substep on (None before ``reset``)."""
        return self._substep if self._n else None

    def _substep(self, state: DroneState) -> np.ndarray:
        self._t += 1.0 / self.inner_hz
        return self._loop(state)

    def _loop(self, state: DroneState) -> np.ndarray:
        raise NotImplementedError

    def _motor_rpm(self, pwm: np.ndarray) -> np.ndarray:
        """RPM (N, 4) of motor PWM (N, 4) in [0, 65535] by the drone's motor map, clipped to its limits."""
        self.last_pwm = pwm
        slope, offset = self.params.pwm_to_rpm
        rpm = np.where(pwm > 0, slope * pwm + offset, 0.0)
        return np.clip(rpm, self.params.min_rpm, self.params.max_rpm)


class FirmwarePID(FirmwareController):
    """The firmware's cascaded PID tracking trajectories' positions (a :class:`Controller`).

    Args:
        params: the drone the controller believes it flies: its motor map turns PWM into RPM.
        gains: the loops' gains (default: the firmware's).
        inner_hz: attitude and rate loop rate (Hz), the physics rate: each ``inner_loop`` call is 1/inner_hz.
        position_hz: position and velocity loop rate (Hz), ≤ inner_hz.
    """

    def __init__(self, params: QuadParams | None = None, gains: FirmwareGains | None = None,
                 inner_hz: float = 1.0 / DT_PHYSICS, position_hz: float = POSITION_HZ) -> None:
        if not isinstance(gains, FirmwareGains | None):
            raise ConfigError(f"gains must be a FirmwareGains or None, got {type(gains).__name__}")
        for name, v in (("inner_hz", inner_hz), ("position_hz", position_hz)):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"{name}={v!r} must be a rate > 0 (Hz)")
        if position_hz > inner_hz or inner_hz * DT_CTRL < 1 - 1e-9:
            raise ConfigError(f"rates must satisfy 48 Hz ≤ inner_hz={inner_hz!r} and position_hz={position_hz!r} ≤ "
                              "inner_hz")
        self.params = params or cf2x()
        self.gains = gains or FirmwareGains()
        self.inner_hz, self.position_hz = float(inner_hz), float(position_hz)
        self.mixer = mixer_matrix(self.params)
        self._ref = None
        self._n = 0

    # -- episode ------------------------------------------------------------------------------------
    def reset(self, state: DroneState, trajectories: Sequence[Trajectory], end_s: npt.ArrayLike | None = None,
              thrust: npt.ArrayLike | None = None) -> None:
        """Start an episode: fresh integrals, the heading held at the start's yaw.

        ``thrust`` (PWM, scalar or (E,)): start in flight, as a real flight's controller is, with the vertical
        velocity integral holding that thrust (default: ``thrust_base``, a controller that has not flown yet).
        """
        from quadmppi.control.tracker import _Episode  # the reference grid shared by every tracker

        self._episode = ep = _Episode(state, trajectories, end_s, 0)
        n, g = ep.E, self.gains
        dt_p, dt_a = 1.0 / self.position_hz, 1.0 / self.inner_hz
        self._pos = _Pid([g.pos_xy, g.pos_xy, g.pos_z], n, dt_p)
        self._vel = _Pid([g.vel_xy, g.vel_xy, g.vel_z], n, dt_p)
        self._att = _Pid([g.att_rp, g.att_rp, g.att_yaw], n, dt_a, wrap_deg=[False, False, True])
        self._rate = _Pid([g.rate_rp, g.rate_rp, g.rate_yaw], n, dt_a)
        self._trajectories = ep.trajectories
        self._yaw_d = euler_deg(state)[:, 2].copy()
        self._angles_d = np.zeros((n, 3))
        self._angles_d[:, 2] = self._yaw_d
        self._thrust = np.full(n, g.thrust_base)
        if thrust is not None:
            held = np.broadcast_to(np.asarray(thrust, dtype=float), (n,))
            if not np.all(np.isfinite(held)) or np.any(held < g.thrust_min) or np.any(held > PWM_FULL):
                raise ConfigError(f"thrust={thrust!r:.80} must be {n} PWM values in [thrust_min={g.thrust_min:g}, "
                                  f"{PWM_FULL:g}]")
            if g.vel_z.ki == 0:
                raise ConfigError("thrust= needs a vertical velocity integral (gains.vel_z.ki > 0)")
            self._vel.integ[:, 2] = (held - g.thrust_base) / (g.thrust_scale * g.vel_z.ki)
            self._thrust = held.copy()
        self._t = 0.0
        self._next_position_t = 0.0
        self._n = n
        self.last_pwm = np.full((n, 4), g.thrust_base)
        """The motor PWM of the last loop (N, 4)."""

    def _setpoint(self, t: float) -> np.ndarray:
        return stack_samples(self._trajectories, np.array([min(t, float(self._episode.end_s.max()))])).pos[0]

    # -- the loops ------------------------------------------------------------------------------------
    def _loop(self, state: DroneState) -> np.ndarray:
        if state.n != self._n:
            raise ConfigError(f"state holds {state.n} drones; the episode has {self._n}")
        angles = euler_deg(state)
        if self._t + 1e-9 >= self._next_position_t:
            self._position_loop(state, self._setpoint(self._t), angles[:, 2])
            self._next_position_t += 1.0 / self.position_hz
        rates_d = self._att.update(self._angles_d, angles)
        out = self._rate.update(rates_d, np.degrees(state.ang_vel))
        return self._motor_rpm(np.clip(self._thrust[:, None] + out @ self.mixer.T, 0.0, PWM_FULL))

    def _position_loop(self, state: DroneState, pos_sp: np.ndarray, yaw_deg: np.ndarray) -> None:
        g = self.gains
        c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))

        def body(v: np.ndarray) -> np.ndarray:  # world → body-yaw frame (x, y), z unchanged
            return np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], v[:, 2]], axis=1)

        vel_sp = self._pos.update(body(pos_sp), body(state.pos))
        out = self._vel.update(vel_sp, body(state.vel))
        lim = g.tilt_limit_deg
        self._angles_d[:, 0] = np.clip(-out[:, 1], -lim, lim)  # +vy wants −roll (right-handed roll about x)
        self._angles_d[:, 1] = np.clip(out[:, 0], -lim, lim)  # +vx wants +pitch (nose down)
        self._thrust = np.clip(out[:, 2] * g.thrust_scale + g.thrust_base, g.thrust_min, PWM_FULL)
