"""A model learned on real flights, as a model MPPI flies: 48 Hz steps on motor speeds (RPM).

The real-flight models (``quadmppi.real.fit.FittedPhysics``, ``quadmppi.real.learn.RealResidual``) step at the
flights' 100 Hz on the firmware's PWM command seen through a pure delay and a first-order motor lag, plus the
battery voltage. :class:`RealFlightModel` wraps one as a :class:`~quadmppi.models.base.DynamicsModel`:

* an RPM command becomes the PWM whose nominal map gives it, PWM = (RPM − 4070.3)/0.2685, clipped to
  [0, 65535] (the inverse of ``quadmppi.real.fit.pwm_to_rpm``);
* one 48 Hz step is two substeps of 1/96 s (the wrapped model's dt becomes 1/96 s; its accelerations are held
  over a substep as they were over a 100 Hz sample);
* the delay is rounded to whole substeps d; substep j of step k is driven by the command of step
  k − ⌈(d − j)/2⌉, so the state carries the last ⌈d/2⌉ commands;
* the lag state m follows m ← m + α·(u_delayed − m), α = 1 − exp(−(1/96 s)/τ) (τ = 0: α = 1), as
  ``quadmppi.real.fit.lag_filter`` does at 100 Hz;
* the battery voltage is held at ``volt`` (default :data:`TYPICAL_LOADED_V`; the drone measures it, MPPI's state
  does not): it sits in the carried state, and the model-error estimates of the controller absorb the sag.

State: [13 kinematic values, m (4), past commands p = PWM/65535 (4 each, most recent first), V (1)].
"""

from __future__ import annotations

import copy
import math
from dataclasses import replace

import pandas as pd
import torch

from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, QuadParams, cf2x
from quadmppi.models.base import Components, DynamicsModel
from quadmppi.real.fit import PITCH_MIX, PWM_TO_RPM, ROLL_MIX, YAW_MIX, FittedPhysics, pwm_to_rpm
from quadmppi.real.flights import PWM_MAX
from quadmppi.real.learn import RealResidual

SUBSTEPS = 2
"""Substeps of the wrapped 100 Hz model per 48 Hz control step (1/96 s each)."""
TYPICAL_LOADED_V = 3.45
"""The loaded in-flight voltage of the shipped flights (V, their median): where a wrapped model holds its battery."""


def rpm_to_command(rpm: torch.Tensor) -> torch.Tensor:
    """The normalised command p = PWM/65535 whose nominal map gives ``rpm`` (…), clipped to [0, 1]."""
    a, b = PWM_TO_RPM
    return torch.clamp((rpm - b) / (a * PWM_MAX), 0.0, 1.0)


class RealFlightModel(DynamicsModel):
    """A real-flight model (fitted physics or fitted physics + residual network) stepped at 48 Hz on RPM.

    Args:
        model: a ``FittedPhysics`` or a ``RealResidual`` without command history (``history=0``).
        volt: the battery voltage the model is held at (V).
        name: the model's name (default ``real-<model.name>``).
    """

    observes = False

    def __init__(self, model: FittedPhysics | RealResidual, volt: float = TYPICAL_LOADED_V,
                 name: str | None = None) -> None:
        super().__init__()
        if not isinstance(model, FittedPhysics | RealResidual):
            raise ConfigError(f"model={type(model).__name__} must be a FittedPhysics or a RealResidual")
        if isinstance(model, RealResidual) and model.history:
            raise ConfigError(f"a RealResidual with history={model.history} needs commands every 2 samples of "
                              "100 Hz; only history=0 steps at 48 Hz")
        if isinstance(volt, bool) or not isinstance(volt, int | float) or not 2.5 <= volt <= 4.5:
            raise ConfigError(f"volt={volt!r} must be a battery voltage in [2.5, 4.5] (V)")
        self.inner = copy.deepcopy(model).eval()
        for param in self.inner.parameters():
            param.requires_grad_(False)
        self.sub_dt = DT_CTRL / SUBSTEPS
        self.inner.dt = self.sub_dt
        base = self.inner.base if isinstance(self.inner, RealResidual) else self.inner
        base.dt = self.sub_dt
        self.fitted = base.params
        self.volt = float(volt)
        self.name = name or f"real-{model.name}"
        self.delay_substeps = int(round(self.fitted.delay / self.sub_dt))
        self.alpha = 1.0 - math.exp(-self.sub_dt / self.fitted.tau) if self.fitted.tau > 0 else 1.0
        self.n_past = -(-self.delay_substeps // SUBSTEPS)
        self.extra_dim = 4 + 4 * self.n_past + 1

    def hover_command(self) -> float:
        """P = PWM/65535 of four equal motors that carry the weight at the held voltage."""
        return self.fitted.hover_pwm(self.volt) / PWM_MAX

    def initial_extra(self, x: torch.Tensor) -> torch.Tensor:
        """Hover: the lag state and every buffered command at the hover command, V at the held voltage."""
        out = x.new_full((*x.shape[:-1], self.extra_dim), self.hover_command())
        out[..., -1] = self.volt
        return out

    def held_extra(self, extra: Components, u: list[torch.Tensor]) -> Components:
        """The commands u (RPM) held long: lag state and buffer at their p, the voltage unchanged."""
        p = [rpm_to_command(c) for c in u]
        return p * (1 + self.n_past) + [extra[-1]]

    def step(self, x: torch.Tensor, rpm: torch.Tensor) -> torch.Tensor:
        """Next state (…, 13 + extra_dim) under motor speeds ``rpm`` (…, 4) held over one 48 Hz step."""
        kin, m = x[..., :13], x[..., 13:17]
        past = [x[..., 17 + 4 * i:21 + 4 * i] for i in range(self.n_past)]
        volt = x[..., -1:]
        p_now = rpm_to_command(rpm)
        commands = [p_now, *past]
        d = self.delay_substeps
        for j in range(SUBSTEPS):
            m = m + self.alpha * (commands[-(-(d - j) // SUBSTEPS) if d > j else 0] - m)
            kin = self.inner.step(kin, torch.cat([m, volt, p_now], -1))
        return torch.cat([kin, m, *commands[:self.n_past], volt], -1)

    def step_soa(self, s: Components, u: list[torch.Tensor]) -> Components:
        """:meth:`step` on components (MPPI's layout); the fitted physics alone in component arithmetic.

        The same equations as ``FittedPhysics.accelerations`` and ``fit.integrate`` written per component, without
        the batched 3×3 products (on a CPU those cost more than the arithmetic); a residual network steps through
        :meth:`step`.
        """
        if isinstance(self.inner, RealResidual):
            return super().step_soa(s, u)
        p_now = [rpm_to_command(c) for c in u]
        kin, m, volt = list(s[:13]), list(s[13:17]), s[-1]
        past = [s[17 + 4 * i:21 + 4 * i] for i in range(self.n_past)]
        commands = [p_now, *past]
        d, alpha, dt, fp = self.delay_substeps, self.alpha, self.sub_dt, self.fitted
        dv = volt - fp.v_ref
        kf, shape = fp.kf + fp.kfv * dv, 1 + fp.kv * dv
        for j in range(SUBSTEPS):
            cmd = commands[-(-(d - j) // SUBSTEPS) if d > j else 0]
            m = [mi + alpha * (ci - mi) for mi, ci in zip(m, cmd, strict=True)]
            px, py, pz, qx, qy, qz, qw, vx, vy, vz, wx, wy, wz = kin
            m2 = [mi * mi for mi in m]
            thrust = kf * (m2[0] + m2[1] + m2[2] + m2[3]) + fp.k1 * (m[0] + m[1] + m[2] + m[3])
            r = rotations.quat_to_matrix_parts(qx, qy, qz, qw)
            vbx = r[0] * vx + r[3] * vy + r[6] * vz  # Rᵀv
            vby = r[1] * vx + r[4] * vy + r[7] * vz
            vbz = r[2] * vx + r[5] * vy + r[8] * vz
            fbx, fby, fbz = -fp.drag_xy * vbx, -fp.drag_xy * vby, thrust - fp.drag_z * vbz
            ax = r[0] * fbx + r[1] * fby + r[2] * fbz
            ay = r[3] * fbx + r[4] * fby + r[5] * fbz
            az = r[6] * fbx + r[7] * fby + r[8] * fbz - fp.gravity
            g = [mi * shape for mi in m2]
            roll = sum(float(c) * gi for c, gi in zip(ROLL_MIX, g, strict=True))
            pitch = sum(float(c) * gi for c, gi in zip(PITCH_MIX, g, strict=True))
            yaw = sum(float(c) * gi for c, gi in zip(YAW_MIX, g, strict=True))
            alx = fp.c_roll * roll - fp.damp_xy * wx + fp.bias[0]
            aly = fp.c_pitch * pitch - fp.damp_xy * wy + fp.bias[1]
            alz = fp.c_yaw * yaw - fp.damp_z * wz + fp.bias[2]
            vx1, vy1, vz1 = vx + ax * dt, vy + ay * dt, vz + az * dt
            wx1, wy1, wz1 = wx + alx * dt, wy + aly * dt, wz + alz * dt
            q1 = rotations.integrate_body_rates_parts(qx, qy, qz, qw, wx1, wy1, wz1, dt)
            kin = [px + 0.5 * (vx + vx1) * dt, py + 0.5 * (vy + vy1) * dt, pz + 0.5 * (vz + vz1) * dt, *q1,
                   vx1, vy1, vz1, wx1, wy1, wz1]
        out = kin + m
        for c in commands[:self.n_past]:
            out = out + list(c)
        return out + [volt]


def hover_params(model: RealFlightModel, params: QuadParams | None = None) -> QuadParams:
    """The drone MPPI assumes with ``model`` (its feed-forward, hover and motor limits).

    ``params`` (default the CF2X) with k_f and k_m scaled so that the hover speed is the model's, the RPM of its
    hover command; the top motor speed is unchanged (the thrust-to-weight scales with k_f).
    """
    p = params or cf2x()
    scale = (p.hover_rpm / float(pwm_to_rpm(model.hover_command() * PWM_MAX))) ** 2
    return replace(p, kf=p.kf * scale, km=p.km * scale, thrust2weight=p.thrust2weight * scale)


RESPONSE_AXES = {"roll": ROLL_MIX, "pitch": PITCH_MIX, "yaw": YAW_MIX, "thrust": (1.0, 1.0, 1.0, 1.0)}
"""Motor patterns of :func:`command_response`: the mixes that raise roll, pitch, yaw and collective thrust."""


def command_response(models: dict[str, tuple[DynamicsModel, float]], delta_rpm: float = 200.0,
                     steps: int = 10) -> pd.DataFrame:
    """What each model predicts a command does: from hover at 1 m, ``delta_rpm`` on each axis's mix for ``steps``.

    ``models`` maps a name to (model, its hover RPM). Each motor gets hover + ``delta_rpm``·pattern (pattern ±1 per
    :data:`RESPONSE_AXES`) for ``steps`` control steps from a settled hover; the response is the difference from
    the same steps at hover, so a model's constant drift (a torque offset) does not count. Returns ``model, axis,
    response, unit``: the body rate of that axis (rad/s) for roll, pitch, yaw, the vertical velocity (m/s) for
    thrust.
    """
    import numpy as np

    def fly(model: DynamicsModel, u: torch.Tensor) -> torch.Tensor:
        x = torch.zeros(1, 13)
        x[0, 2], x[0, 6] = 1.0, 1.0
        x = torch.cat([x, model.initial_extra(x)], -1) if model.extra_dim else x
        with torch.no_grad():
            for _ in range(steps):
                x = model.step(x, u)
        return x[0]

    rows = []
    for name, (model, hover) in models.items():
        still = fly(model, torch.full((1, 4), float(hover)))
        for axis, pattern in RESPONSE_AXES.items():
            u = hover + delta_rpm * torch.as_tensor(np.asarray(pattern, dtype=np.float32))[None]
            i = {"roll": 10, "pitch": 11, "yaw": 12, "thrust": 9}[axis]
            rows.append({"model": name, "axis": axis, "response": float(fly(model, u)[i] - still[i]),
                         "unit": "m/s" if axis == "thrust" else "rad/s", "delta_rpm": delta_rpm,
                         "seconds": steps * DT_CTRL})
    return pd.DataFrame(rows)
