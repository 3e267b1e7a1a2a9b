"""The interface every simulator backend implements."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Self

import numpy as np
import numpy.typing as npt

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import CTRL_HZ, DT_PHYSICS, PHYSICS_HZ, SUBSTEPS, QuadParams, cf2x
from quadmppi.core.state import DroneState, crash_flags


class Simulator(ABC):
    """N drones stepped at 48 Hz control, 240 Hz physics (five physics steps per control step).

    ``step`` clips RPM to [0, MAX_RPM]. A drone that touches the ground (the bottom of its
    collision cylinder below z = 0), flips past 90° or becomes non-finite is flagged ``crashed``
    and frozen where it crashed; the rest of the batch flies on.
    """

    physics_hz: int = PHYSICS_HZ
    ctrl_hz: int = CTRL_HZ
    substeps: int = SUBSTEPS
    dt: float = DT_PHYSICS

    def __init__(self, n_drones: int, params: QuadParams | None = None) -> None:
        if isinstance(n_drones, bool) or not isinstance(n_drones, (int, np.integer)) or n_drones < 1:
            raise ConfigError(f"n_drones={n_drones!r} must be a positive integer")
        self.n_drones = int(n_drones)
        self.params = params or cf2x()
        self.time = 0.0
        self._crashed = np.zeros(self.n_drones, dtype=bool)
        self._frozen: np.ndarray | None = None  # flat (N, 13) states at the moment of crash

    # -- public interface ---------------------------------------------------------------------
    def reset(self, states: DroneState) -> DroneState:
        """Place the drones at ``states`` (N drones) and clear crash flags; returns the state."""
        if not isinstance(states, DroneState):
            raise ConfigError(f"states must be a DroneState, got {type(states).__name__}")
        if states.n != self.n_drones:
            raise ConfigError(f"states holds {states.n} drones; this simulator has n_drones={self.n_drones}")
        self.time = 0.0
        self._crashed = np.zeros(self.n_drones, dtype=bool)
        self._frozen = states.as_array().copy()
        self._set_state(self._frozen)
        return self.state()

    def step(self, rpm: npt.ArrayLike) -> DroneState:
        """Apply motor speeds ``rpm`` (N, 4) (RPM) for one control step (1/48 s)."""
        rpm = self.check_rpm(rpm)
        for _ in range(self.substeps):
            self._physics_step(rpm)
            if self._crashed.any():
                self._set_state(self._frozen, self._crashed)
        self.time += self.substeps * self.dt
        x = self._get_state()
        new = self._detect_crash(x) & ~self._crashed
        if new.any():
            self._frozen[new] = x[new]
            self._crashed |= new
        x[self._crashed] = self._frozen[self._crashed]
        self._frozen[~self._crashed] = x[~self._crashed]
        return DroneState(x[:, 0:3], x[:, 3:7], x[:, 7:10], x[:, 10:13], self._crashed.copy())

    def state(self) -> DroneState:
        """Current states of all drones."""
        x = self._get_state()
        return DroneState(x[:, 0:3], x[:, 3:7], x[:, 7:10], x[:, 10:13], self._crashed.copy())

    def check_rpm(self, rpm: npt.ArrayLike) -> np.ndarray:
        """Validated motor speeds (N, 4) clipped to [0, MAX_RPM]; text, NaN or inf raise ConfigError."""
        try:
            arr = np.asarray(rpm, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"rpm={rpm!r:.80} is not an array of numbers ({exc}); expected ({self.n_drones}, 4) "
                              f"motor speeds in [0, {self.params.max_rpm:.1f}] RPM") from None
        if arr.shape == (4,) and self.n_drones == 1:
            arr = arr[None]
        if arr.shape != (self.n_drones, 4):
            raise ConfigError(f"rpm has shape {np.shape(rpm)}; expected ({self.n_drones}, 4) (RPM)")
        if not np.all(np.isfinite(arr)):
            bad = np.argwhere(~np.isfinite(arr))[0]
            raise ConfigError(f"rpm[{bad[0]}, {bad[1]}]={arr[tuple(bad)]} is not finite; "
                              f"RPM must be in [0, {self.params.max_rpm:.1f}]")
        return np.clip(arr, 0.0, self.params.max_rpm)

    def close(self) -> None:  # noqa: B027 (optional hook, not abstract)
        """Release backend resources (no-op by default)."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- backend hooks ------------------------------------------------------------------------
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
