"""The interface every simulator backend implements."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import Self

import numpy as np
import numpy.typing as npt

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import CTRL_HZ, DT_PHYSICS, PHYSICS_HZ, SUBSTEPS, QuadParams, cf2x
from quadmppi.core.state import DroneState, crash_flags
from quadmppi.sim.effects import DroneStreams, Effects, EffectsSpec, describe, episode_drones
from quadmppi.sim.effects_state import EffectState

InnerLoop = Callable[[DroneState], np.ndarray]
"""inner(state) -> RPM (N, 4) for the next physics substep, from the (observed) state between substeps."""


class Simulator(ABC):
    """N drones stepped at 48 Hz control, 240 Hz physics (five physics steps per control step).

    ``step`` clips RPM to [0, MAX_RPM]. A drone that touches the ground (the bottom of its
    collision cylinder below z = 0), flips past 90° or becomes non-finite is flagged ``crashed``
    and frozen where it crashed; the rest of the batch flies on.

    ``effects`` (``quadmppi.sim.effects``: motor lag, latency, battery sag, parameter spread, wind,
    estimate noise) are off by default, and then every step is exactly the ideal world's. In episode e
    (the e-th ``reset``, or ``reset(..., episode=e)``) drone i draws its random family's effects from
    ``default_rng([seed, e, 0, i])``, its gusts from ``[seed, e, 1, i]`` and its estimate noise from
    ``[seed, e, 2, i]`` (``effects.DroneStreams``), so an episode replays bit-identically and a drone's draws do
    not depend on how many drones fly beside it; :attr:`draws` records every episode's drones.
    ``drone_ids`` (default 0 … N − 1) are the indices i of the N drones: drone i of a batch flies alone,
    with the same draws, gusts and noise, in a simulator with ``n_drones=1, drone_ids=[i]``.
    """

    physics_hz: int = PHYSICS_HZ
    ctrl_hz: int = CTRL_HZ
    substeps: int = SUBSTEPS
    dt: float = DT_PHYSICS

    def __init__(self, n_drones: int, params: QuadParams | None = None, effects: EffectsSpec = None,
                 seed: int = 0, drone_ids: Sequence[int] | None = None) -> None:
        if isinstance(n_drones, bool) or not isinstance(n_drones, (int, np.integer)) or n_drones < 1:
            raise ConfigError(f"n_drones={n_drones!r} must be a positive integer")
        ids = list(range(n_drones)) if drone_ids is None else list(drone_ids) if isinstance(
            drone_ids, Sequence | np.ndarray) else None
        if (ids is None or len(ids) != n_drones or len(set(ids)) != len(ids)
                or any(isinstance(i, bool) or not isinstance(i, int | np.integer) or i < 0 for i in ids)):
            raise ConfigError(f"drone_ids={drone_ids!r:.80} must be {n_drones} distinct integers ≥ 0 (one per "
                              "drone: the index of its random streams), or None (0 … n_drones − 1)")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ConfigError(f"seed={seed!r} must be an integer ≥ 0 (it seeds the effects' draws and noise)")
        self.n_drones = int(n_drones)
        self.params = params or cf2x()
        self.time = 0.0
        self._crashed = np.zeros(self.n_drones, dtype=bool)
        self._frozen: np.ndarray | None = None  # flat (N, 13) states at the moment of crash
        self.effects = effects
        self.seed = int(seed)
        self.drone_ids = tuple(int(i) for i in ids)
        self._episode = 0
        self._draws: list[dict[str, float]] = []
        self._fx: EffectState | None = None
        self._start_episode(0)  # the drones the first episode will fly (the backend builds them)
        self._motor = np.tile(self.hover_rpm[:, None], (1, 4))
        self._substep_motor = np.tile(self._motor, (self.substeps, 1, 1))
        self._command = self._motor.copy()

    # -- public interface ---------------------------------------------------------------------
    def reset(self, states: DroneState, motor_rpm: npt.ArrayLike | None = None,
              episode: int | None = None) -> DroneState:
        """Place the drones at ``states`` (N drones) and clear crash flags; returns the state.

        Args:
            states: the start states of the N drones.
            motor_rpm: motor speeds (N, 4) (RPM) at the start; default each simulated drone's own hover
                speed √(m g / 4 kf) (the latency buffer holds the commands that keep them there).
            episode: the episode index e ≥ 0 whose draws and noise to use (default: one more than the last).
        """
        if not isinstance(states, DroneState):
            raise ConfigError(f"states must be a DroneState, got {type(states).__name__}")
        if states.n != self.n_drones:
            raise ConfigError(f"states holds {states.n} drones; this simulator has n_drones={self.n_drones}")
        if episode is None:
            episode = self._episode
        elif isinstance(episode, bool) or not isinstance(episode, (int, np.integer)) or episode < 0:
            raise ConfigError(f"episode={episode!r} must be an integer ≥ 0 (or None: the next one)")
        self._start_episode(int(episode))
        self._episode = int(episode) + 1
        if self._fx is not None:
            self._draws += [{"episode": int(episode), "drone": i, **describe(e)}
                            for i, e in zip(self.drone_ids, self._fx.drones, strict=True)]
        motor = self._check_motor_rpm(motor_rpm)
        self._motor = motor
        self._substep_motor = np.tile(motor, (self.substeps, 1, 1))
        self._command = motor.copy()
        if self._fx is not None:
            self._fx.reset(motor)
        self._rebuild()
        self.time = 0.0
        self._crashed = np.zeros(self.n_drones, dtype=bool)
        self._frozen = states.as_array().copy()
        self._set_state(self._frozen)
        if self._fx is not None and self._fx.delayed:
            self._fx.record(self._frozen, fill=True)
        return self.state()

    def _check_motor_rpm(self, motor_rpm: npt.ArrayLike | None) -> np.ndarray:
        if motor_rpm is None:
            return np.tile(self.hover_rpm[:, None], (1, 4))
        arr = np.asarray(motor_rpm, dtype=float)
        if arr.shape == (4,):
            arr = np.tile(arr, (self.n_drones, 1))
        if arr.shape != (self.n_drones, 4) or not np.isfinite(arr).all() or (arr < 0).any():
            raise ConfigError(f"motor_rpm={motor_rpm!r:.80} must be ({self.n_drones}, 4) finite motor speeds ≥ 0 "
                              "(RPM), or None (each drone's hover speed)")
        return arr.copy()

    def _start_episode(self, episode: int) -> None:
        """Resolve the effects of ``episode`` (a random family draws its drones) into :attr:`_fx`."""
        if self.effects is None:
            return
        drones = episode_drones(self.effects, self.seed, episode, self.drone_ids, self.params)
        rngs = [DroneStreams((self.seed, episode, k), self.drone_ids) for k in (1, 2)]
        self._fx = None if drones is None else EffectState(drones, self.params, rngs[0], rngs[1], self.dt)

    @property
    def hover_rpm(self) -> np.ndarray:
        """Each simulated drone's hover speed √(m g / 4 kf) (RPM), shape (N,): nominal unless parameters spread."""
        if self._fx is not None:
            return self._fx.hover_rpm()
        return np.full(self.n_drones, self.params.hover_rpm)

    @property
    def drone_params(self) -> list[QuadParams]:
        """The parameters each drone is simulated with (``params`` scaled by its spread), length N."""
        return list(self._fx.drone_params) if self._fx is not None else [self.params] * self.n_drones

    @property
    def drone_effects(self) -> list[object]:
        """The effects of each drone in the current episode (``quadmppi.sim.effects.Effects``; empty when off)."""
        return list(self._fx.drones) if self._fx is not None else []

    @property
    def motor_rpm(self) -> np.ndarray:
        """Motor speeds now (the last substep's), shape (N, 4) (RPM): with lag, part of the simulator state."""
        return self._motor.copy()

    @property
    def substep_motor_rpm(self) -> np.ndarray:
        """Motor speeds in each physics substep of the last control step, shape (substeps, N, 4) (RPM)."""
        return self._substep_motor.copy()

    @property
    def battery_voltage(self) -> np.ndarray:
        """Loaded pack voltage at the last substep, shape (N,) (V); NaN where battery sag is off."""
        if self._fx is None or not self._fx.battery:
            return np.full(self.n_drones, np.nan)
        return self._fx.voltage.copy()

    @property
    def charge_drawn(self) -> np.ndarray:
        """Charge drawn from each pack since full, shape (N,) (C); 0 where battery sag is off."""
        return self._fx.drawn.copy() if self._fx is not None else np.zeros(self.n_drones)

    @property
    def wind(self) -> np.ndarray:
        """Wind velocity (steady + gust) at each drone at the last substep, world frame, shape (N, 3) (m/s)."""
        return self._fx.wind.copy() if self._fx is not None and self._fx.has_wind else np.zeros((self.n_drones, 3))

    @property
    def has_effects(self) -> bool:
        """Whether any effect is on in the current episode."""
        return self._fx is not None

    @property
    def draws(self) -> object:
        """Every reset episode's drones, one row per episode × drone (a pandas DataFrame).

        Columns ``episode, drone`` and the values of ``quadmppi.sim.effects.describe`` (NaN where an effect is off).
        """
        import pandas as pd

        return pd.DataFrame(self._draws, columns=["episode", "drone", *describe(Effects())])

    def observe(self, state: DroneState) -> DroneState:
        """The state the controller sees: ``state`` plus estimate noise (the same object when that is off)."""
        if self._fx is None or not self._fx.estimate:
            return state
        x = self._fx.observe(state.as_array())
        return DroneState(x[:, 0:3], x[:, 3:7], x[:, 7:10], x[:, 10:13], state.crashed.copy())

    def step(self, rpm: npt.ArrayLike, inner: InnerLoop | None = None) -> DroneState:
        """Apply motor speeds ``rpm`` (N, 4) (RPM) for one control step (1/48 s).

        With effects on, ``rpm`` is the command: the motors reach it late (latency), slowly (lag) and at
        the battery's voltage; :attr:`substep_motor_rpm` holds the speeds each substep flew.

        ``inner`` runs a controller's inner loop at the physics rate, as the Crazyflie's firmware runs its
        attitude loop faster than its position loop: ``rpm`` is the command of the first substep and
        ``inner(state)`` (``state`` = :meth:`observe` of the substep's state) gives each later one;
        :attr:`last_command` is their mean. Its commands pass the latency, lag and sag like any other.
        """
        rpm = self.check_rpm(rpm)
        cmd = rpm
        total = np.zeros_like(rpm) if inner is not None else rpm
        fx = self._fx
        for j in range(self.substeps):
            if inner is not None:
                if j:
                    cmd = self.check_rpm(inner(self.observe(self._substep_state())))
                total = total + cmd
            if fx is None:
                self._physics_step(cmd)
                self._substep_motor[j] = cmd
            else:
                motor = fx.substep(cmd)
                self._physics_step(motor)
                self._substep_motor[j] = motor
            if self._crashed.any():
                self._set_state(self._frozen, self._crashed)
            if fx is not None and fx.delayed:
                fx.record(self._substep_state().as_array())
        self._command = total / self.substeps if inner is not None else rpm
        self._motor = self._substep_motor[-1].copy()
        self.time += self.substeps * self.dt
        x = self._get_state()
        new = self._detect_crash(x) & ~self._crashed
        if new.any():
            self._frozen[new] = x[new]
            self._crashed |= new
        x[self._crashed] = self._frozen[self._crashed]
        self._frozen[~self._crashed] = x[~self._crashed]
        return DroneState(x[:, 0:3], x[:, 3:7], x[:, 7:10], x[:, 10:13], self._crashed.copy())

    @property
    def last_command(self) -> np.ndarray:
        """The last control step's command (N, 4) (RPM): ``rpm``, or with an inner loop its substeps' mean."""
        return self._command.copy()

    def _substep_state(self) -> DroneState:
        """The states between substeps (crashed drones where they crashed)."""
        x = self._get_state()
        if self._frozen is not None:
            x[self._crashed] = self._frozen[self._crashed]
        return DroneState(x[:, 0:3], x[:, 3:7], x[:, 7:10], x[:, 10:13], self._crashed.copy())

    def state(self) -> DroneState:
        """Current states of all drones."""
        x = self._get_state()
        return DroneState(x[:, 0:3], x[:, 3:7], x[:, 7:10], x[:, 10:13], self._crashed.copy())

    def check_rpm(self, rpm: npt.ArrayLike) -> np.ndarray:
        """Validated motor speeds (N, 4) clipped to [params.min_rpm, MAX_RPM]; text, NaN or inf raise ConfigError."""
        try:
            arr = np.asarray(rpm, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"rpm={rpm!r:.80} is not an array of numbers ({exc}); expected ({self.n_drones}, 4) "
                              f"motor speeds in [{self.params.min_rpm:.1f}, {self.params.max_rpm:.1f}] RPM") from None
        if arr.shape == (4,) and self.n_drones == 1:
            arr = arr[None]
        if arr.shape != (self.n_drones, 4):
            raise ConfigError(f"rpm has shape {np.shape(rpm)}; expected ({self.n_drones}, 4) (RPM)")
        if not np.all(np.isfinite(arr)):
            bad = np.argwhere(~np.isfinite(arr))[0]
            raise ConfigError(f"rpm[{bad[0]}, {bad[1]}]={arr[tuple(bad)]} is not finite; "
                              f"RPM must be in [{self.params.min_rpm:.1f}, {self.params.max_rpm:.1f}]")
        return np.clip(arr, self.params.min_rpm, self.params.max_rpm)

    def close(self) -> None:  # noqa: B027 (optional hook, not abstract)
        """Release backend resources (no-op by default)."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- backend hooks ------------------------------------------------------------------------
    def _rebuild(self) -> None:  # noqa: B027 (optional hook, not abstract)
        """Rebuild the backend's world for a new episode (its drones: :attr:`drone_params`); no-op by default."""

    @abstractmethod
    def _set_state(self, x: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Set flat states (N, 13) of the drones selected by ``mask`` (all when None)."""

    @abstractmethod
    def _get_state(self) -> np.ndarray:
        """Flat states (N, 13) of all drones, a fresh array."""

    @abstractmethod
    def _physics_step(self, rpm: np.ndarray) -> None:
        """Advance the physics by one 1/240 s step with motor speeds (N, 4)."""

    def _detect_crash(self, x: np.ndarray) -> np.ndarray:
        """Crash flags (N,) for flat states: ground contact, flipped, or non-finite."""
        return crash_flags(x[:, 2], x[:, 3], x[:, 4], np.all(np.isfinite(x), axis=1),
                           0.5 * self.params.collision_height)
