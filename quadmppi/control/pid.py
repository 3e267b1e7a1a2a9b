"""Cascaded position → attitude → motor PID for the Crazyflie, in the style of gym-pybullet-drones' DSLPIDControl.

Outer loop (48 Hz, world frame): a PID on position and velocity error gives the desired thrust
*vector* in newtons,

    F_d = P_pos·e_p + I_pos·∫e_p dt + D_pos·e_v + m·a_d + m·g·e_z,    e_p = p_d − p,  e_v = v_d − v,

whose projection on the current body z axis is the collective thrust, converted to a PWM value
by the drone's motor map (``QuadParams.pwm_to_rpm``; the Crazyflie's RPM = 0.2685·PWM + 4070.3).
The desired attitude R_d has its z axis along F_d and its x axis in the plane spanned by z_d and
the heading (cos ψ_d, sin ψ_d, 0).

Inner loop (48 Hz, body frame): with the attitude error e_R = vee(R_dᵀR − RᵀR_d) (upstream's
convention, without the ½ of Lee et al.: e_R ≈ 2× the rotation vector from R_d to R for small
errors, so upstream's gains and integral clips apply unchanged) and the body-rate error
e_ω = ω − ω_d (ω the **body** rates of the state, not finite differences of Euler angles), the
torque command in PWM units is τ = −P_att·e_R − D_att·e_ω + I_att·∫(−e_R) dt, clipped to ±3200.
Motor i gets PWM_i = thrust_pwm + mix_i·τ, clipped to [20000, 65535], then mapped to RPM by the same map and
clipped to [0, MAX_RPM].

All gains are upstream's except the rate (D) gains of the attitude loop: upstream's
20000/20000/12000 make the sampled 48 Hz rate loop linearly unstable (per step the rate error is
multiplied by 1 − α·D·dt ≈ −3 for roll, α ≈ 0.0099 rad/s² per PWM unit at hover), so it only
survives as a limit cycle on the ±3200 torque clip (≈ 0.015 rad attitude chatter, 4–12 mm hover
jitter, 1.7–3 cm mean figure-8 error). 5000/5000/4000 put the closed-loop poles of the sampled
double integrator at |z| ≈ 0.5–0.6 and remove the chatter. Pass ``PIDGains(d_att=(20000, 20000, 12000))``
for upstream's numbers.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields

import numpy as np
import numpy.typing as npt

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import CF_PWM_TO_RPM_OFFSET, CF_PWM_TO_RPM_SLOPE, DT_CTRL, QuadParams, cf2x
from quadmppi.core.state import DroneState
from quadmppi.core.validation import check_fields

PWM2RPM_SCALE: float = CF_PWM_TO_RPM_SLOPE
"""Slope of the Crazyflie motor map RPM = PWM2RPM_SCALE·PWM + PWM2RPM_CONST (RPM/PWM); the PID uses its drone's
``QuadParams.pwm_to_rpm``, whose default this is."""
PWM2RPM_CONST: float = CF_PWM_TO_RPM_OFFSET
"""Offset of the Crazyflie motor map (RPM)."""
PWM_MIN: float = 20000.0
"""Lowest motor PWM the controller commands (PWM units; 9440 RPM)."""
PWM_MAX: float = 65535.0
"""Highest motor PWM (PWM units; 21666 RPM)."""


def _triple(name: str, value: npt.ArrayLike) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ConfigError(f"PIDGains.{name}={value!r} must be 3 finite numbers ≥ 0 (x, y, z)")
    return tuple(float(v) for v in arr)  # type: ignore[return-value]


@dataclass(frozen=True)
class PIDGains:
    """Gains and limits of :class:`PIDController`; per-axis triples are (x, y, z).

    Position gains act in the world frame and produce force in N; attitude gains act in the body
    frame (roll, pitch, yaw axes) and produce torque commands in PWM units.
    """

    p_pos: tuple[float, float, float] = (0.4, 0.4, 1.25)
    """Position P gain, world frame (N/m)."""
    i_pos: tuple[float, float, float] = (0.05, 0.05, 0.05)
    """Position I gain, world frame (N/(m·s))."""
    d_pos: tuple[float, float, float] = (0.2, 0.2, 0.5)
    """Velocity (D) gain, world frame (N·s/m)."""
    p_att: tuple[float, float, float] = (70000.0, 70000.0, 60000.0)
    """Attitude P gain on e_R = vee(R_dᵀR − RᵀR_d), body frame (PWM/rad)."""
    i_att: tuple[float, float, float] = (0.0, 0.0, 500.0)
    """Attitude I gain on ∫(−e_R) dt, body frame (PWM/(rad·s))."""
    d_att: tuple[float, float, float] = (5000.0, 5000.0, 4000.0)
    """Body-rate (D) gain on e_ω = ω − ω_d, body frame (PWM·s/rad); upstream's 20000/20000/12000 chatter at 48 Hz."""
    pos_int_clip_xy: float = 2.0
    """Clip of the x and y position-error integral (m·s)."""
    pos_int_clip_z: float = 0.15
    """Clip of the z position-error integral (m·s)."""
    att_int_clip: float = 1500.0
    """Clip of every attitude-error integral component (rad·s)."""
    att_int_clip_rp: float = 1.0
    """Tighter clip of the roll and pitch attitude-error integrals (rad·s), as upstream."""
    torque_clip: float = 3200.0
    """Clip of each torque command before mixing (PWM units)."""

    def __post_init__(self) -> None:
        check_fields(self)  # NaN/inf, bools and strings never pass as gains
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name.endswith(("_pos", "_att")):
                object.__setattr__(self, f.name, _triple(f.name, value))
            elif not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"PIDGains.{f.name}={value!r} must be a finite number > 0")


INNER_LOOP_GAINS = PIDGains(p_att=(15000.0, 15000.0, 15000.0), d_att=(8000.0, 8000.0, 6000.0))
"""Gains of the PID whose attitude loop runs at the physics' 240 Hz (``PIDController(inner_hz=240)``) in the
``realistic`` worlds, chosen on 8 tasks of seed 777 (not the evaluation set): the 72 ms motor lag and 17 ms
link latency leave little phase margin, so the attitude gains are ≈ ¼ of the 48 Hz loop's (upstream's
P 70000 / D 20000 at 240 Hz crash 7 of those 8 flights, these 1, the one every PID crashes on)."""


def default_gains(inner_hz: float | None) -> PIDGains:
    """The PID's gains for an attitude loop at ``inner_hz`` (``Physics.pid_inner_hz``): fast loop or 48 Hz."""
    return INNER_LOOP_GAINS if inner_hz else PIDGains()


def mixer_matrix(params: QuadParams) -> np.ndarray:
    """Mixer (4, 3): motor i's PWM = thrust_pwm + mix[i] · (τ_roll, τ_pitch, τ_yaw) (PWM units).

    Derived from the geometry, not a sign table: a motor at body (x_i, y_i) adds roll torque
    ∝ +y_i and pitch torque ∝ −x_i (Σ r × F with F along +z), and yaw torque with its spin sign s_i.
    For the CF2X (motors 0 (+,−), 1 (−,−), 2 (−,+), 3 (+,+)): +roll raises 2, 3; +pitch raises 1, 2;
    +yaw raises 1, 3 — rows [−½, −½, −1], [−½, +½, +1], [+½, +½, −1], [+½, −½, +1].
    """
    r = np.asarray(params.motor_positions, dtype=float)
    return np.stack([0.5 * np.sign(r[:, 1]), -0.5 * np.sign(r[:, 0]), np.asarray(params.yaw_signs, float)], axis=1)


def _vee_skew_part(m: np.ndarray) -> np.ndarray:
    """The vee map of a skew-symmetric matrix (…, 3, 3) → (…, 3)."""
    return np.stack([m[..., 2, 1], m[..., 0, 2], m[..., 1, 0]], axis=-1)


def _unit(v: np.ndarray, eps: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors of v (N, 3) and a mask (N,) of those too short to normalise."""
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    tiny = norm[:, 0] < eps
    return v / np.where(norm < eps, 1.0, norm), tiny


class PIDController:
    """Batched cascaded PID for N drones; outputs motor speeds in RPM at the control rate.

    Args:
        n_drones: number of drones N ≥ 1.
        params: quadcopter parameters (default: the project's CF2X).
        gains: gains and limits (default: upstream DSLPIDControl's CF2X gains).
        dt: control period (s), used for the integrals (default 1/48 s).
        inner_hz: rate of the attitude loop (Hz): None runs it once per ``compute`` (the paper's 48 Hz
            cascade); a rate (the physics' 240 Hz) means the caller also runs :meth:`attitude` between
            control steps (``Simulator.step(rpm, inner=pid.attitude)``), as the Crazyflie's firmware runs its
            attitude loop faster than its position loop.
    """

    def __init__(
        self,
        n_drones: int,
        params: QuadParams | None = None,
        gains: PIDGains = PIDGains(),  # frozen, so a shared default is safe
        dt: float = DT_CTRL,
        inner_hz: float | None = None,
    ) -> None:
        if isinstance(n_drones, bool) or not isinstance(n_drones, (int, np.integer)) or n_drones < 1:
            raise ConfigError(f"n_drones={n_drones!r} must be a positive integer")
        if not isinstance(gains, PIDGains):
            raise ConfigError(f"gains must be a PIDGains, got {type(gains).__name__}")
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
            raise ConfigError(f"dt={dt!r} must be a finite number > 0 (s)")
        if inner_hz is not None and (isinstance(inner_hz, bool) or not isinstance(inner_hz, (int, float))
                                     or not math.isfinite(inner_hz) or inner_hz * dt < 1 - 1e-9):
            raise ConfigError(f"inner_hz={inner_hz!r} must be None or a rate (Hz) ≥ the control rate 1/dt = {1 / dt:g}")
        self.n_drones = int(n_drones)
        self.params = params or cf2x()
        self.gains = gains
        self.dt = float(dt)
        self.inner_hz = None if inner_hz is None else float(inner_hz)
        self.inner_dt = self.dt if inner_hz is None else 1.0 / float(inner_hz)
        """Time step of the attitude integral (s): dt, or 1/inner_hz with the fast inner loop."""
        self.mixer = mixer_matrix(self.params)
        self._p_pos, self._i_pos, self._d_pos = (np.asarray(g) for g in (gains.p_pos, gains.i_pos, gains.d_pos))
        self._p_att, self._i_att, self._d_att = (np.asarray(g) for g in (gains.p_att, gains.i_att, gains.d_att))
        self._pos_clip = np.array([gains.pos_int_clip_xy, gains.pos_int_clip_xy, gains.pos_int_clip_z])
        self._att_clip = np.array([gains.att_int_clip_rp, gains.att_int_clip_rp, gains.att_int_clip])
        self._att_clip = np.minimum(self._att_clip, gains.att_int_clip)
        self.desired_rotation = np.tile(np.eye(3), (self.n_drones, 1, 1))
        """Desired body→world rotation of the last ``compute`` call, shape (N, 3, 3)."""
        self._force = np.tile([0.0, 0.0, self.params.mass * self.params.gravity], (self.n_drones, 1))
        self._ang_vel_d = np.zeros((self.n_drones, 3))
        self.reset()

    def reset(self) -> None:
        """Clear the position and attitude integrals (call at the start of each episode)."""
        self._int_pos = np.zeros((self.n_drones, 3))
        self._int_att = np.zeros((self.n_drones, 3))

    # -- input checks ---------------------------------------------------------------------------
    def _batch(self, name: str, value: npt.ArrayLike | None, unit: str) -> np.ndarray:
        n = self.n_drones
        if value is None:
            return np.zeros((n, 3))
        arr = np.asarray(value, dtype=float)
        if arr.shape == (3,):
            arr = np.broadcast_to(arr, (n, 3))
        if arr.shape != (n, 3):
            raise ConfigError(f"{name} has shape {np.shape(value)}; expected ({n}, 3) or (3,) ({unit}, world frame)")
        if not np.all(np.isfinite(arr)):
            raise ConfigError(f"{name} contains NaN or inf; every entry must be finite ({unit})")
        return arr

    def _yaw(self, value: npt.ArrayLike | None) -> np.ndarray:
        n = self.n_drones
        if value is None:
            return np.zeros(n)
        arr = np.asarray(value, dtype=float)
        if arr.shape == ():
            arr = np.full(n, float(arr))
        if arr.shape != (n,):
            raise ConfigError(f"yaw_d has shape {np.shape(value)}; expected ({n},) or a scalar (rad)")
        if not np.all(np.isfinite(arr)):
            raise ConfigError("yaw_d contains NaN or inf; every entry must be finite (rad)")
        return arr

    def _check_state(self, state: DroneState) -> DroneState:
        if not isinstance(state, DroneState):
            raise ConfigError(f"state must be a DroneState, got {type(state).__name__}")
        if state.n != self.n_drones:
            raise ConfigError(f"state holds {state.n} drones; this controller has n_drones={self.n_drones}")
        for name in ("pos", "quat", "vel", "ang_vel"):
            if not np.all(np.isfinite(getattr(state, name))):
                raise ConfigError(f"state.{name} contains NaN or inf; every entry must be finite")
        return state

    # -- control ----------------------------------------------------------------------------------
    def compute(
        self,
        state: DroneState,
        pos_d: npt.ArrayLike,
        vel_d: npt.ArrayLike | None = None,
        acc_d: npt.ArrayLike | None = None,
        yaw_d: npt.ArrayLike | None = None,
        ang_vel_d: npt.ArrayLike | None = None,
    ) -> np.ndarray:
        """Motor speeds (N, 4) (RPM, in [0, MAX_RPM]) for one control step; updates the integrals.

        Args:
            state: current states of the N drones.
            pos_d: desired positions, world frame, (N, 3) or (3,) (m).
            vel_d: desired velocities (feed-forward), world frame, (N, 3) or (3,) (m/s); default 0.
            acc_d: desired accelerations (feed-forward), world frame, (N, 3) or (3,) (m/s²); default 0.
            yaw_d: desired yaw, (N,) or scalar (rad); default 0.
            ang_vel_d: desired body rates, body frame, (N, 3) or (3,) (rad/s); default 0.
        """
        st = self._check_state(state)
        pos_d = self._batch("pos_d", pos_d, "m")
        vel_d = self._batch("vel_d", vel_d, "m/s")
        acc_d = self._batch("acc_d", acc_d, "m/s²")
        yaw_d = self._yaw(yaw_d)
        w_d = self._batch("ang_vel_d", ang_vel_d, "rad/s")
        p = self.params

        # Position loop: desired thrust vector (N), world frame.
        e_p = pos_d - st.pos
        e_v = vel_d - st.vel
        self._int_pos = np.clip(self._int_pos + e_p * self.dt, -self._pos_clip, self._pos_clip)
        force = self._p_pos * e_p + self._i_pos * self._int_pos + self._d_pos * e_v + p.mass * acc_d
        force[:, 2] += p.mass * p.gravity
        # Desired attitude: z along the thrust vector, x towards the heading.
        z_d, no_thrust = _unit(force)
        z_d[no_thrust] = (0.0, 0.0, 1.0)
        heading = np.stack([np.cos(yaw_d), np.sin(yaw_d), np.zeros_like(yaw_d)], axis=-1)
        y_d, degenerate = _unit(np.cross(z_d, heading))
        if degenerate.any():  # thrust along the heading: take y from the heading's normal instead
            side = np.stack([-np.sin(yaw_d), np.cos(yaw_d), np.zeros_like(yaw_d)], axis=-1)
            x_alt, _ = _unit(np.cross(side, z_d))
            y_d[degenerate] = np.cross(z_d, x_alt)[degenerate]
        x_d = np.cross(y_d, z_d)
        rot_d = np.stack([x_d, y_d, z_d], axis=-1)  # columns are the desired body axes
        self.desired_rotation = rot_d
        self._force, self._ang_vel_d = force, w_d
        return self._attitude_loop(st)

    def attitude(self, state: DroneState) -> np.ndarray:
        """Motor speeds (N, 4) (RPM) of the attitude loop alone, at the last ``compute``'s setpoint.

        The inner loop of ``inner_hz`` (``quadmppi.sim.base.Simulator.step(..., inner=pid.attitude)``): the
        thrust is the setpoint's force projected on the body z axis of ``state``, the attitude integral
        advances by 1/inner_hz.
        """
        return self._attitude_loop(self._check_state(state))

    @property
    def inner_loop(self) -> Callable[[DroneState], np.ndarray] | None:
        """The ``inner=`` of ``Simulator.step`` / ``fly``: :meth:`attitude` with the fast loop, else None."""
        return self.attitude if self.inner_hz else None

    def _attitude_loop(self, st: DroneState) -> np.ndarray:
        """Motor speeds (RPM) at the kept setpoint: thrust and the attitude loop's torques, mixed.

        The thrust is the kept force projected on the current body z axis (by the motor map); the torques are in
        PWM units, body frame.
        """
        g, rot, rot_d = self.gains, st.rotation, self.desired_rotation
        thrust = np.maximum(0.0, np.einsum("ni,ni->n", self._force, rot[:, :, 2]))  # along current body z (N)
        slope, offset = self.params.pwm_to_rpm
        thrust_pwm = (np.sqrt(thrust / (4.0 * self.params.kf)) - offset) / slope
        rot_t = rot.swapaxes(-1, -2)
        e_r = _vee_skew_part(rot_d.swapaxes(-1, -2) @ rot - rot_t @ rot_d)
        e_w = st.ang_vel - self._ang_vel_d
        self._int_att = np.clip(self._int_att - e_r * self.inner_dt, -self._att_clip, self._att_clip)
        torque = -self._p_att * e_r - self._d_att * e_w + self._i_att * self._int_att
        torque = np.clip(torque, -g.torque_clip, g.torque_clip)

        pwm = np.clip(thrust_pwm[:, None] + torque @ self.mixer.T, PWM_MIN, PWM_MAX)
        return np.clip(slope * pwm + offset, self.params.min_rpm, self.params.max_rpm)
