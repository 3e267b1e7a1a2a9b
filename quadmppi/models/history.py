"""Models whose state holds more than the 13 kinematic values, and the one recursion that builds that state.

A model declares ``extra_dim`` components after [pos, quat, vel, ang_vel] (``DynamicsModel``). The
kinematic part is measured; the extra part (motor speeds, the commands still in a latency buffer, …)
is not, so it is *carried*: from a hover start ``initial_extra``, then at every step the extra part of
the model's own one-step prediction from the last state and the command applied. :func:`augmented_states`
runs that recursion over a logged flight (the one place a state with history is built from data) and
:class:`~quadmppi.control.mppi.MPPI` runs the same recursion online, so both give the same states (tested).
A model that estimates something from its measurements (``DynamicsModel.observe``, e.g. the drone estimate of
``models.estimate``) updates it in that recursion, at measured steps only; its rollouts hold it.

:class:`MotorLagModel` is such a model: the analytical model with first-order motors and a command
latency of whole 240 Hz substeps, exactly as ``sim.effects`` simulates them; with the simulated drone's
τ_m, latency and parameters it is the exact model of that drone (the core of the realistic oracle).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, SUBSTEPS, QuadParams
from quadmppi.models.analytical import AnalyticalModel
from quadmppi.models.base import Components, DynamicsModel
from quadmppi.sim.effects import Battery, Effects


def augmented_states(model: DynamicsModel, states: torch.Tensor, rpm: torch.Tensor,
                     measured: Callable[[torch.Tensor], torch.Tensor] | None = None) -> torch.Tensor:
    """The model's states (S+1, …, state_dim) along a logged flight: states (S+1, …, 13), commands (S, …, 4).

    x̃_0 = [x_0, initial_extra(x_0)], x̃_{k+1} = [x_{k+1}, model.observe(x̃_k, u_k, extra part of
    model.step(x̃_k, u_k))]: the measured kinematics, the carried history. A Markov model gets its states back
    unchanged. ``measured`` (for a model that ``observes``): x̃_k as the controller would have measured it (e.g.
    ``LearnedModel.observed`` with the physics' estimate noise), which ``observe`` is given instead of x̃_k.
    """
    if states.shape[-1] != 13 or rpm.shape[-1] != 4 or states.shape[0] != rpm.shape[0] + 1 \
            or states.shape[1:-1] != rpm.shape[1:-1]:
        raise ConfigError(f"states {tuple(states.shape)} and rpm {tuple(rpm.shape)} must be (S+1, …, 13) and "
                          "(S, …, 4)")
    if not model.extra_dim:
        return states
    with torch.no_grad():
        xs = [torch.cat([states[0], model.initial_extra(states[0])], -1)]
        for k in range(rpm.shape[0]):
            nxt = model.step(xs[-1], rpm[k])
            extra = nxt[..., 13:]
            if model.observes:
                extra = model.observe(xs[-1] if measured is None else measured(xs[-1]), rpm[k], extra)
            xs.append(torch.cat([states[k + 1], extra], -1))
    return torch.stack(xs, 0)


def augmented_rows(model: DynamicsModel, states: np.ndarray, rpm: np.ndarray, key: np.ndarray,
                   measured: Callable[[torch.Tensor], torch.Tensor] | None = None) -> np.ndarray:
    """:func:`augmented_states` over the rows of a table: (M, state_dim) for states (M, 13), rpm (M, 4).

    The rows are grouped by ``key`` (M,) (one drone of one episode), each group contiguous and in time
    order; row i's commands are the ones applied from it to the next row of its group. The groups are
    padded to one length, stepped together and cut back. A Markov model gets ``states`` back. ``measured``:
    as :func:`augmented_states`, given (G, state_dim) states of one step of every group.
    """
    if not model.extra_dim:
        return states
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    ends = np.r_[starts[1:], len(key)]
    L = int((ends - starts).max())
    idx = np.minimum(starts[None, :] + np.arange(L)[:, None], ends[None, :] - 1)  # (L, G), padded by repeats
    x = torch.as_tensor(states[idx], dtype=torch.float32)
    u = torch.as_tensor(rpm[idx[:-1]], dtype=torch.float32)
    was_training = model.training
    model.eval()  # no batch-norm statistics are updated by building the states
    try:
        aug = augmented_states(model, x, u, measured)
    finally:
        model.train(was_training)
    out = np.empty((len(key), model.state_dim), dtype=np.float32)
    valid = np.arange(L)[:, None] < (ends - starts)[None, :]
    out[idx[valid]] = aug.numpy()[valid]
    return out


class MotorLagModel(AnalyticalModel):
    """The analytical model with first-order motors ω̇ = (u − ω)/τ_m and a command latency of d substeps.

    State: the 13 kinematic values, then the four motor speeds (RPM), then the last ⌈d/5⌉ commands
    (RPM, most recent first) that the latency buffer still feeds, then (with a battery) the charge drawn
    (C). In substep j of a control step the motors get the command of substep 5k + j − d (docs/DESIGN.md
    §5.9), scaled by V/V_ref with the pack voltage of the previous substep's current, the motor speeds
    follow it by the exact first-order decay over the substep and the wrench comes from the motor speeds
    (the order of ``sim.effects.EffectState.substep``).

    Args:
        params: the drone's parameters (the simulated drone's own, spread included, for an oracle).
        tau_s: τ_m (s), ≥ 0 (0: the motors follow at once).
        latency_substeps: d, an integer ≥ 0.
        battery: the pack (``sim.effects.Battery``) or None (commands reach the motors unscaled).
        kw: to :class:`AnalyticalModel` (effects, damping, device, name); ``substeps`` is fixed at
            the simulator's 5 (the latency is counted in them).
    """

    def __init__(self, params: QuadParams | None = None, tau_s: float = 0.072, latency_substeps: int = 4,
                 battery: Battery | None = None, **kw: object) -> None:
        if "substeps" in kw:
            raise ConfigError("MotorLagModel integrates at the simulator's 5 substeps; substeps is not a parameter")
        if isinstance(tau_s, bool) or not isinstance(tau_s, int | float) or not math.isfinite(tau_s) or tau_s < 0:
            raise ConfigError(f"tau_s={tau_s!r} must be a finite number ≥ 0 (s)")
        if isinstance(latency_substeps, bool) or not isinstance(latency_substeps, int) or latency_substeps < 0:
            raise ConfigError(f"latency_substeps={latency_substeps!r} must be an integer ≥ 0 (240 Hz substeps)")
        kw.setdefault("name", "motor-lag")
        super().__init__(params, substeps=SUBSTEPS, **kw)
        self.tau_s, self.latency = float(tau_s), latency_substeps
        self.decay = math.exp(-DT_CTRL / SUBSTEPS / tau_s) if tau_s > 0 else 0.0
        if battery is not None and not isinstance(battery, Battery):
            raise ConfigError(f"battery={battery!r} must be a sim.effects.Battery or None")
        self.battery = battery
        self.n_past = -(-latency_substeps // SUBSTEPS)
        self.extra_dim = 4 + 4 * self.n_past + (battery is not None)

    def initial_extra(self, x: torch.Tensor) -> torch.Tensor:
        """The extra state of a hover start (as ``sim.effects.EffectState.reset``).

        Motors at this drone's hover speed, every buffered command the one that holds them there and the
        battery's initial charge drawn.
        """
        h = self.params.hover_rpm
        b = self.battery
        cmd = h if b is None else b.hover_command(h, b.initial_drawn)
        out = x.new_full((*x.shape[:-1], self.extra_dim), cmd)
        out[..., :4] = h
        if b is not None:
            out[..., -1] = b.initial_drawn
        return out

    def held_extra(self, extra: Components, u: list[torch.Tensor]) -> Components:
        """Motors settled at u, every buffered command u, the charge unchanged (``DynamicsModel.held_extra``).

        With a battery the motors settle at u·V/V_ref, V at the current of that speed and the charge drawn so far.
        """
        b, motor = self.battery, list(u)
        if b is not None:
            current = b.current_coeff * (u[0] ** 2 + u[1] ** 2 + u[2] ** 2 + u[3] ** 2)
            volt = torch.clamp(b.v_full - b.dvoc_dq * extra[-1] - b.r_internal * current, min=0.0)
            motor = [c * (volt / b.v_ref) for c in u]
        return motor + list(u) * self.n_past + ([extra[-1]] if b is not None else [])

    def step_soa(self, s: Components, u: list[torch.Tensor], extra: list[torch.Tensor] | None = None) -> Components:
        """One control step on 13 + extra_dim state and 4 RPM tensors (N,)."""
        kin, motor, past = s[:13], s[13:17], [s[17 + 4 * i:21 + 4 * i] for i in range(self.n_past)]
        dt, d, a, b = DT_CTRL / SUBSTEPS, self.latency, self.decay, self.battery
        q = s[-1] if b is not None else None
        for j in range(SUBSTEPS):
            cmd = u if j >= d else past[(d - j - 1) // SUBSTEPS]
            if b is not None:  # the voltage of the previous substep's current; the charge drawn meanwhile
                current = b.current_coeff * (motor[0] ** 2 + motor[1] ** 2 + motor[2] ** 2 + motor[3] ** 2)
                volt = torch.clamp(b.v_full - b.dvoc_dq * q - b.r_internal * current, min=0.0)
                q = q + current * dt
                cmd = [c * (volt / b.v_ref) for c in cmd]
            motor = [c + (m - c) * a for c, m in zip(cmd, motor, strict=True)]
            thrust, tau, w2 = self.motor_accelerations(motor)
            kin = self.substep_soa(kin, thrust, tau, w2, dt, extra)
        out = kin + motor
        for c in ([u, *past][:self.n_past]):
            out = out + list(c)
        return out + ([q] if b is not None else [])


def exact_model(effects: Effects, params: QuadParams | None = None, aero: tuple[str, ...] = (),
                damping: float | None = None, name: str = "oracle", **kw: object) -> MotorLagModel:
    """The exact model of one simulated drone with these ``effects`` (the realistic oracle).

    Its true parameters (``effects.spread`` applied to ``params``, default CF2X), motor lag, latency,
    battery and steady wind; ``aero`` names the backend's extras the drone flies with ('drag',
    'ground_effect') and ``damping`` PyBullet's damping (None: the explicit backend, which has none).
    Gusts and estimate noise are random and no model has them; ``kw`` go to :class:`MotorLagModel`.
    """
    from quadmppi.core.params import cf2x

    if not isinstance(effects, Effects):
        raise ConfigError(f"effects={effects!r} must be an Effects (one drone's)")
    p = params or cf2x()
    if effects.spread is not None:
        p = effects.spread.apply(p)
    extra = tuple(aero) + (("damping",) if damping is not None else ())
    return MotorLagModel(p, tau_s=effects.motor.tau_s if effects.motor else 0.0,
                         latency_substeps=effects.latency.substeps if effects.latency else 0,
                         battery=effects.battery, effects=extra,
                         wind=effects.wind.steady if effects.wind is not None else None,
                         name=name, **({"damping": damping} if damping is not None else {}), **kw)
