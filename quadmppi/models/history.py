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
:class:`DroneBatchOracle` is the exact model of a batch of drones that differ (a randomised family): each row
carries its own drone in its state, stepped by :func:`lagged_step`, the loop an estimated-base network's base runs too.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import torch

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, SUBSTEPS, QuadParams
from quadmppi.models.analytical import AnalyticalModel, DroneFactors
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
    (C). In substep j of a control step the motors get the command of substep 5k + j − d (docs/design.md
    §5.8), scaled by V/V_ref with the pack voltage of the previous substep's current, the motor speeds
    follow it by the exact first-order decay over the substep and the wrench comes from the motor speeds
    (the order of ``sim.effects_state.EffectState.substep``).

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
        """The extra state of a hover start (as ``sim.effects_state.EffectState.reset``).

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
            motor = [c * b.speed_scale(volt) for c in u]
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
                cmd = [c * b.speed_scale(volt) for c in cmd]
            motor = [c + (m - c) * a for c, m in zip(cmd, motor, strict=True)]
            thrust, tau, w2 = self.motor_accelerations(motor)
            kin = self.substep_soa(kin, thrust, tau, w2, dt, extra)
        out = kin + motor
        for c in ([u, *past][:self.n_past]):
            out = out + list(c)
        return out + ([q] if b is not None else [])


def backend_effects(aero: tuple[str, ...], damping: float | None) -> tuple[tuple[str, ...], dict[str, float]]:
    """An analytical model's ``effects`` and keyword arguments for a backend.

    ``aero``: its extras ('drag', 'ground_effect'); ``damping``: PyBullet's damping (None: the explicit backend, none).
    """
    if damping is None:
        return tuple(aero), {}
    return (*aero, "damping"), {"damping": damping}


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
    extra, damping_kw = backend_effects(aero, damping)
    return MotorLagModel(p, tau_s=effects.motor.tau_s if effects.motor else 0.0,
                         latency_substeps=effects.latency.substeps if effects.latency else 0,
                         battery=effects.battery, effects=extra,
                         wind=effects.wind.steady if effects.wind is not None else None,
                         name=name, **damping_kw, **kw)


def lagged_step(base: AnalyticalModel, kin: Components, motor: Components, u: Components, u1: Components,
                u2: Components, decay: torch.Tensor, d: torch.Tensor, drone: DroneFactors,
                battery: Battery | None = None, drawn: torch.Tensor | None = None,
                extra: list[torch.Tensor] | None = None) -> tuple[Components, Components, torch.Tensor | None]:
    """One control step of drones with their own motor lag, latency and parameters, each a tensor (N,).

    ``kin`` 13 and ``motor`` 4 components (RPM), the commands u, u_{t−1}, u_{t−2} (4 each); ``decay``
    e^(−Δt/τ_m) per 240 Hz substep, ``d`` the latency (substeps, 0–10, fractional allowed), ``drone`` the
    parameters ``base`` scales. In substep j the motors get u_{t−L}, L = 0 for d ≤ j, 1 for j < d ≤ j + 5, else
    2, linearly between the two whole latencies around a fractional d; with a ``battery`` scaled by V/V_ref at
    the voltage of the previous substep's current and the charge ``drawn`` (C); ω ← cmd + (ω − cmd)·decay; the
    wrench from ω (the order of :class:`MotorLagModel`); ``extra`` (6) are added accelerations. Returns the
    next kinematics, motor speeds and charge drawn (None without a battery).
    """
    dt = DT_CTRL / SUBSTEPS
    for j in range(SUBSTEPS):
        w0, w1 = torch.clamp(j + 1 - d, 0.0, 1.0), torch.clamp(j + 6 - d, 0.0, 1.0)
        cmd = [w0 * a + (w1 - w0) * b + (1 - w1) * e for a, b, e in zip(u, u1, u2, strict=True)]
        if battery is not None:
            current = battery.current_coeff * (motor[0] ** 2 + motor[1] ** 2 + motor[2] ** 2 + motor[3] ** 2)
            volt = torch.clamp(battery.v_full - battery.dvoc_dq * drawn - battery.r_internal * current, min=0.0)
            drawn = drawn + current * dt
            cmd = [c * battery.speed_scale(volt) for c in cmd]
        motor = [m_c + (m - m_c) * decay for m_c, m in zip(cmd, motor, strict=True)]
        thrust, torque, w2 = base.motor_accelerations(motor, drone)
        kin = base.substep_soa(kin, thrust, torque, w2, dt, extra, drone)
    return kin, motor, drawn


DRONE_FIELDS = ("decay", "latency", "mass", "ixx", "izz", "kf", "km", "wind_x", "wind_y")
"""The per-drone constants a :class:`DroneBatchOracle` state carries, last, in this order: e^(−Δt/τ_m) per
substep, latency (substeps), the factors of mass, Ixx = Iyy, Izz, kf and km, and the steady wind (world x, y, m/s)."""
MAX_BATCH_LATENCY = 2 * SUBSTEPS
"""The longest latency (substeps) two buffered commands cover."""


class DroneBatchOracle(AnalyticalModel):
    """The exact models of a batch of drones that differ, in one model: row e of a batch is drone e.

    Each drone's motor lag, latency, mass, inertia, kf, km and steady wind (``Effects`` as a randomised
    family draws them) ride in its state as constants (:data:`DRONE_FIELDS`), so MPPI rolls out, keeps and
    drops episodes as for any model with a history; step by step it equals :class:`MotorLagModel` of each
    drone (``exact_model``; tested). State: 13 kinematic values, the motor speeds (4, RPM), u_{t−1} and
    u_{t−2} (4 each, RPM), the charge drawn (C, with a battery), then the drone's constants.

    Args:
        drones: one ``sim.effects.Effects`` per row, in batch order (``Simulator.drone_effects``), or None:
            unbound, for a physics whose drones are drawn per evaluation; :meth:`for_drones` binds it.
            The drones share one battery (or none); Ixx = Iyy; the steady wind is horizontal; latency ≤ 10.
        params: the nominal parameters the drones' spread scales (default CF2X).
        aero: the backend's extras the drones fly with ('drag', 'ground_effect').
        damping: PyBullet's damping (None: the explicit backend, none).
        battery: the pack of an unbound model's drones (a bound model takes its drones').
    """

    def __init__(self, drones: Sequence[Effects] | None = None, params: QuadParams | None = None,
                 aero: tuple[str, ...] = (), damping: float | None = None, battery: Battery | None = None,
                 name: str = "oracle", device: str | torch.device = "cpu") -> None:
        extra, damping_kw = backend_effects(aero, damping)
        super().__init__(params, substeps=SUBSTEPS, effects=extra, name=name, device=device, **damping_kw)
        self.aero, self._damping_arg, self._device_arg = tuple(aero), damping, device
        self.drones: tuple[Effects, ...] | None = None
        if drones is not None:
            drones = tuple(drones)
            if not drones or not all(isinstance(e, Effects) for e in drones):
                raise ConfigError("drones must be a non-empty sequence of sim.effects.Effects (one per row)")
            batteries = {e.battery for e in drones}
            if len(batteries) != 1:
                raise ConfigError(f"the drones must share one battery (or none); got {len(batteries)} different")
            battery = batteries.pop()
            self.drones = drones
            self._constants = torch.tensor([self._drone_row(i, e) for i, e in enumerate(drones)],
                                           dtype=torch.float32)  # (E, len(DRONE_FIELDS))
            self._hover = [e.spread.apply(self.params).hover_rpm if e.spread else self.params.hover_rpm
                           for e in drones]
        if battery is not None and not isinstance(battery, Battery):
            raise ConfigError(f"battery={battery!r} must be a sim.effects.Battery or None")
        self.battery = battery
        self.extra_dim = 12 + (battery is not None) + len(DRONE_FIELDS)

    def _drone_row(self, i: int, e: Effects) -> list[float]:
        """The constants of drone ``i`` (:data:`DRONE_FIELDS`), refused with its values where it cannot be one row."""
        tau = e.motor.tau_s if e.motor else 0.0
        lat = e.latency.substeps if e.latency else 0
        if lat > MAX_BATCH_LATENCY:
            raise ConfigError(f"drone {i}: latency {lat} substeps; a DroneBatchOracle covers 0–{MAX_BATCH_LATENCY}")
        sp = e.spread
        mass, (ix, iy, iz), kf, km = (sp.mass, sp.inertia, sp.kf, sp.km) if sp else (1.0, (1.0, 1.0, 1.0), 1.0, 1.0)
        if ix != iy:
            raise ConfigError(f"drone {i}: inertia factors {sp.inertia} need Ixx = Iyy (one factor for both)")
        wind = e.wind.steady if e.wind is not None else (0.0, 0.0, 0.0)
        if wind[2] != 0.0:
            raise ConfigError(f"drone {i}: steady wind {wind} m/s must be horizontal (z = 0)")
        decay = math.exp(-DT_CTRL / SUBSTEPS / tau) if tau > 0 else 0.0
        return [decay, float(lat), mass, ix, iz, kf, km, wind[0], wind[1]]

    def for_drones(self, drones: Sequence[Effects]) -> DroneBatchOracle:
        """This model bound to ``drones`` (an unbound one), or itself if already bound to exactly these.

        A model bound to other drones is refused: its rows would fly the wrong drones.
        """
        drones = tuple(drones)
        if self.drones is not None:
            if self.drones != drones:
                raise ConfigError(f"this DroneBatchOracle is bound to {len(self.drones)} other drones than the "
                                  f"{len(drones)} flown; build it unbound (drones=None) to fly any batch")
            return self
        return DroneBatchOracle(drones, self.params, self.aero, self._damping_arg, name=self.name,
                                device=self._device_arg)

    def initial_extra(self, x: torch.Tensor) -> torch.Tensor:
        """The extra state of hover starts x (…, E, 13), row e drone e's.

        Motors at its hover speed, the buffer holding its hover command, the battery's initial charge drawn, its
        constants.
        """
        if self.drones is None:
            raise ConfigError("an unbound DroneBatchOracle has no drones: bind it with for_drones(sim.drone_effects)")
        E = len(self.drones)
        if x.ndim < 2 or x.shape[-2] != E:
            raise ConfigError(f"states {tuple(x.shape)} must be (…, {E}, 13): one row per bound drone")
        b = self.battery
        hover = torch.tensor(self._hover, dtype=x.dtype, device=x.device)
        cmd = hover if b is None else torch.tensor([b.hover_command(h, b.initial_drawn) for h in self._hover],
                                                   dtype=x.dtype, device=x.device)
        parts = [hover[:, None].expand(E, 4), cmd[:, None].expand(E, 8)]
        if b is not None:
            parts.append(x.new_full((E, 1), b.initial_drawn))
        parts.append(self._constants.to(x))
        return torch.cat(parts, -1).expand(*x.shape[:-1], self.extra_dim).clone()

    def held_extra(self, extra: Components, u: list[torch.Tensor]) -> Components:
        """Motors settled at u (·V/V_ref with a battery), both buffered commands u, charge and constants kept."""
        b, motor = self.battery, list(u)
        if b is not None:
            current = b.current_coeff * (u[0] ** 2 + u[1] ** 2 + u[2] ** 2 + u[3] ** 2)
            volt = torch.clamp(b.v_full - b.dvoc_dq * extra[12] - b.r_internal * current, min=0.0)
            motor = [c * b.speed_scale(volt) for c in u]
        return motor + list(u) + list(u) + list(extra[12:])

    def step_soa(self, s: Components, u: list[torch.Tensor], extra: list[torch.Tensor] | None = None) -> Components:
        """One control step on 13 + extra_dim state and 4 RPM tensors (N,)."""
        b = self.battery
        i = 25 + (b is not None)
        c = s[i:]
        drone = DroneFactors(c[2], c[3], c[4], c[5], c[7], c[8], c[6])
        kin, motor, drawn = lagged_step(self, s[:13], s[13:17], u, s[17:21], s[21:25], c[0], c[1], drone, b,
                                        s[25] if b is not None else None, extra)
        return kin + motor + list(u) + list(s[17:21]) + ([drawn] if b is not None else []) + list(c)

    def step(self, x: torch.Tensor, rpm: torch.Tensor) -> torch.Tensor:
        """Next state (…, 13 + extra_dim); no input checks."""
        return torch.stack(self.step_soa(list(x.unbind(-1)), list(rpm.unbind(-1))), -1)
