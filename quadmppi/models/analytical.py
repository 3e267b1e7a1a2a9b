"""The explicit physics as a torch dynamics model, and the aero ``oracle`` built on it.

The equations run on a structure-of-arrays state: 13 tensors of shape (N,) (``Components``), so
every operation is a contiguous vector op; this is the MPPI hot path (docs/decisions.md). The
batched (…, 13) interface of :class:`DynamicsModel` converts to and from it.
"""

from __future__ import annotations

import math
import numbers
from typing import NamedTuple

import torch

from quadmppi.core import aero, rotations
from quadmppi.core.constants import PYBULLET_DEFAULT_DAMPING, RPM_TO_RAD_S
from quadmppi.core.devices import resolve_device
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, SUBSTEPS, QuadParams, cf2x
from quadmppi.models.base import Components, DynamicsModel

ORACLE_EFFECTS = ("ground_effect", "drag", "damping")


class DroneFactors(NamedTuple):
    """One drone per sample: its parameters as factors on the model's own, each a tensor (N,) (or a float).

    What an estimated-base model (``models.learned``, ``MLPConfig.estimated_base``) estimates of a randomised family's
    drone and passes to :meth:`AnalyticalModel.motor_accelerations` / :meth:`AnalyticalModel.substep_soa`.
    """

    mass: torch.Tensor
    """Mass factor (1 = the model's mass)."""
    ixx: torch.Tensor
    """Roll and pitch inertia factor (Ixx = Iyy scale alike)."""
    izz: torch.Tensor
    """Yaw inertia factor."""
    kf: torch.Tensor
    """Thrust coefficient factor."""
    wind_x: torch.Tensor
    """Steady wind, world x (m/s)."""
    wind_y: torch.Tensor
    """Steady wind, world y (m/s)."""
    km: torch.Tensor | float = 1.0
    """Reaction-torque coefficient factor (1: the model's km, what an estimated-base model keeps)."""


class AnalyticalModel(DynamicsModel):
    """Thrust, gravity, motor torques and ω×Jω integrated like the explicit backend (docs/design.md).

    Semi-implicit Euler per substep: v and ω first, then p, and the attitude by the quaternion
    exponential map of the body rates.

    Args:
        params: quadcopter parameters.
        substeps: integration steps per 1/48 s control step (5 = the simulator's 240 Hz, exact).
        effects: extra physics of the PyBullet backend to include; ``ORACLE_EFFECTS`` makes the
            aero oracle (drag and ground-effect formulas, and PyBullet's damping law
            a = −d·v·(1 + |v|) on v and ω).
        damping: the damping coefficient d (1/s) used when 'damping' is in ``effects``.
        wind: a steady wind, world frame (m/s), acting through the rotor-drag law on the airspeed
            v − w (as ``sim.effects.Wind`` does in both backends); None: still air.
        name: the model's name in tables (default 'analytical'; :func:`oracle` and the model
            registry name the exact model of a physics 'oracle' — extra effects alone do not).
    """

    name = "analytical"

    def __init__(
        self,
        params: QuadParams | None = None,
        substeps: int = SUBSTEPS,
        effects: tuple[str, ...] = (),
        damping: float = PYBULLET_DEFAULT_DAMPING,
        device: str | torch.device = "cpu",
        name: str = "analytical",
        wind: tuple[float, float, float] | None = None,
    ) -> None:
        super().__init__()
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ConfigError(f"substeps={substeps!r} must be an integer ≥ 1")
        if isinstance(effects, str) or not isinstance(effects, tuple | list):
            raise ConfigError(f"effects={effects!r} must be a tuple or list of effect names, "
                              f"each one of {ORACLE_EFFECTS}")
        bad = [e for e in effects if e not in ORACLE_EFFECTS]
        if bad:
            raise ConfigError(f"effects {bad} unknown; allowed: {ORACLE_EFFECTS}")
        if (isinstance(damping, bool) or not isinstance(damping, numbers.Real)
                or not math.isfinite(damping) or damping < 0):
            raise ConfigError(f"damping={damping!r} must be a finite number ≥ 0 (1/s)")
        if wind is not None:
            try:
                wind = tuple(float(w) for w in wind)
            except (TypeError, ValueError):
                raise ConfigError(f"wind={wind!r} must be None or 3 finite numbers (world-frame m/s)") from None
            if len(wind) != 3 or not all(math.isfinite(w) for w in wind):
                raise ConfigError(f"wind={wind!r} must be None or 3 finite numbers (world-frame m/s)")
        self.wind = wind
        self.params = params or cf2x()
        self.substeps = substeps
        self.effects = tuple(effects)
        self.damping = float(damping)
        self.name = name
        p = self.params
        self.motors = [(float(r[0]), float(r[1])) for r in p.motor_positions]
        self.yaw_signs = [float(s) for s in p.yaw_signs]
        ix, iy, iz = p.inertia
        self.inertia = (ix, iy, iz)
        self.gyro = ((iz - iy) / ix, (ix - iz) / iy, (iy - ix) / iz)
        self.to(resolve_device(device))

    # -- per control step: the motor wrench is constant over the substeps ----------------------
    def _drone(self, drone: DroneFactors | None) -> tuple:
        """(kf, km, mass, (Ixx, Iyy, Izz), gyro factors, wind or None): the model's own, or ``drone``'s per sample."""
        p = self.params
        if drone is None:
            return p.kf, p.km, p.mass, self.inertia, self.gyro, self.wind
        ix, iy, iz = self.inertia
        ix, iy, iz = ix * drone.ixx, iy * drone.ixx, iz * drone.izz
        return (p.kf * drone.kf, p.km * drone.km, p.mass * drone.mass, (ix, iy, iz),
                ((iz - iy) / ix, (ix - iz) / iy, (iy - ix) / iz), (drone.wind_x, drone.wind_y, 0.0))

    def motor_accelerations(
        self, u: list[torch.Tensor], drone: DroneFactors | None = None
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor, torch.Tensor], list[torch.Tensor]]:
        """Thrust and body angular accelerations from the four motor speeds (RPM), each (N,).

        ``drone``: each sample's own parameters (None: the model's).

        Returns:
            The thrust acceleration along body z (N,) (m/s²), the body angular accelerations 3×(N,)
            (rad/s²) and the squared motor speeds 4×(N,) (RPM²).
        """
        kf, km, mass, (ix, iy, iz), _, _ = self._drone(drone)
        w2 = [ui * ui for ui in u]
        f = [kf * w for w in w2]
        thrust = (f[0] + f[1] + f[2] + f[3]) / mass
        m = self.motors
        tx = (m[0][1] * f[0] + m[1][1] * f[1] + m[2][1] * f[2] + m[3][1] * f[3]) / ix
        ty = -(m[0][0] * f[0] + m[1][0] * f[1] + m[2][0] * f[2] + m[3][0] * f[3]) / iy
        s = self.yaw_signs
        tz = (km / iz) * (s[0] * w2[0] + s[1] * w2[1] + s[2] * w2[2] + s[3] * w2[3])
        return thrust, (tx, ty, tz), w2

    def substep_soa(
        self,
        s: Components,
        thrust: torch.Tensor,
        tau: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
        w2: list[torch.Tensor],
        dt: float,
        extra: list[torch.Tensor] | None = None,
        drone: DroneFactors | None = None,
    ) -> Components:
        """One substep of length dt (s).

        ``extra`` = 6 tensors: added world linear and body angular accelerations (the learned
        residual enters here). ``drone``: each sample's own parameters (None: the model's).
        """
        p = self.params
        kf, _, mass, inertia, gyro, wind = self._drone(drone)
        px, py, pz, qx, qy, qz, qw, vx, vy, vz, wx, wy, wz = s
        # third column of R (body z in world)
        bx = 2 * (qx * qz + qw * qy)
        by = 2 * (qy * qz - qw * qx)
        bz = rotations.body_z_up_parts(qx, qy)
        tx, ty, tz = tau
        if "ground_effect" in self.effects:
            # prop heights: pz + R[2, :]·r_i with R[2, :] = (2(xz − wy), 2(yz + wx), bz)
            r20, r21 = 2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx)
            up = rotations.upright_parts(qx, qy).to(bz.dtype)
            df = [kf * w2[i] * aero.ground_effect_gain(p, pz + r20 * mx + r21 * my) * up
                  for i, (mx, my) in enumerate(self.motors)]
            thrust = thrust + (df[0] + df[1] + df[2] + df[3]) / mass
            ix, iy, _ = inertia
            tx = tx + sum(my * d for (mx, my), d in zip(self.motors, df, strict=True)) / ix
            ty = ty - sum(mx * d for (mx, my), d in zip(self.motors, df, strict=True)) / iy
        ax, ay, az = bx * thrust, by * thrust, bz * thrust - p.gravity
        drag = "drag" in self.effects
        if drag or wind is not None:
            # the drag of the airspeed v − w (with the drag effect), or only the wind's part −w (without it)
            w0, w1, w2_ = wind or (0.0, 0.0, 0.0)
            sx, sy, sz = (vx - w0, vy - w1, vz - w2_) if drag else (-w0, -w1, -w2_)  # the airspeed dragged
            r00, r01 = 1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz)
            r10, r11 = 2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz)
            r20, r21 = 2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx)
            ubx, uby, ubz = (r00 * sx + r10 * sy + r20 * sz, r01 * sx + r11 * sy + r21 * sz,
                             bx * sx + by * sy + bz * sz)
            om = RPM_TO_RAD_S * (w2[0].sqrt() + w2[1].sqrt() + w2[2].sqrt() + w2[3].sqrt()) / mass
            fx, fy, fz = -p.drag_xy * om * ubx, -p.drag_xy * om * uby, -p.drag_z * om * ubz
            ax = ax + r00 * fx + r01 * fy + bx * fz
            ay = ay + r10 * fx + r11 * fy + by * fz
            az = az + r20 * fx + r21 * fy + bz * fz
        gx, gy, gz = gyro
        dwx, dwy, dwz = tx - gx * wy * wz, ty - gy * wz * wx, tz - gz * wx * wy
        if "damping" in self.effects:
            d = self.damping
            sv = d * (1 + torch.sqrt(vx * vx + vy * vy + vz * vz))
            sw = d * (1 + torch.sqrt(wx * wx + wy * wy + wz * wz))
            ax, ay, az = ax - sv * vx, ay - sv * vy, az - sv * vz
            dwx, dwy, dwz = dwx - sw * wx, dwy - sw * wy, dwz - sw * wz
        if extra is not None:
            ax, ay, az = ax + extra[0], ay + extra[1], az + extra[2]
            dwx, dwy, dwz = dwx + extra[3], dwy + extra[4], dwz + extra[5]
        vx, vy, vz = vx + ax * dt, vy + ay * dt, vz + az * dt
        px, py, pz = px + vx * dt, py + vy * dt, pz + vz * dt
        wx, wy, wz = wx + dwx * dt, wy + dwy * dt, wz + dwz * dt
        # q ⊗ exp(ω·dt) at the new body rates, renormalised
        nq = rotations.integrate_body_rates_parts(qx, qy, qz, qw, wx, wy, wz, dt)
        return [px, py, pz, *nq, vx, vy, vz, wx, wy, wz]

    def step_soa(self, s: Components, u: list[torch.Tensor], extra: list[torch.Tensor] | None = None) -> Components:
        """One control step on 13 state and 4 RPM tensors (N,), ``substeps`` substeps of the held motor wrench.

        ``extra``: see :meth:`substep_soa`.
        """
        thrust, tau, w2 = self.motor_accelerations(u)
        dt = DT_CTRL / self.substeps
        for _ in range(self.substeps):
            s = self.substep_soa(s, thrust, tau, w2, dt, extra)
        return s

    def step(
        self,
        x: torch.Tensor,
        rpm: torch.Tensor,
        extra_acc: torch.Tensor | None = None,
        extra_ang_acc: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Next state (…, 13); no input checks.

        ``extra_acc`` (…, 3) (world, m/s²) and ``extra_ang_acc`` (…, 3) (body, rad/s²) are added
        accelerations held over the step (None: zero).
        """
        extra = None
        if extra_acc is not None or extra_ang_acc is not None:
            z = torch.zeros_like(x[..., :3])
            extra = list(torch.cat([z if extra_acc is None else extra_acc,
                                    z if extra_ang_acc is None else extra_ang_acc], -1).unbind(-1))
        return torch.stack(self.step_soa(list(x.unbind(-1)), list(rpm.unbind(-1)), extra), -1)


def oracle(
    params: QuadParams | None = None, damping: float = PYBULLET_DEFAULT_DAMPING, **kw: int | str | torch.device
) -> AnalyticalModel:
    """The exact model of the ``pybullet-aero`` physics: analytical + drag + ground effect + damping.

    ``kw`` go to :class:`AnalyticalModel` (substeps, device).
    """
    return AnalyticalModel(params, effects=ORACLE_EFFECTS, damping=damping, name="oracle", **kw)
