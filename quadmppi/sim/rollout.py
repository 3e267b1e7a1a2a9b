"""Closed-loop flight of a batch of drones in a simulator: the one time-step loop everyone uses."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL
from quadmppi.core.state import DroneState
from quadmppi.sim.base import Simulator

Policy = Callable[[int, DroneState], np.ndarray]
"""policy(step, state) -> RPM (N, 4) to apply from time step·DT_CTRL to (step+1)·DT_CTRL."""


@dataclass(frozen=True)
class Flight:
    """What a batch of N drones did over S control steps (48 Hz)."""

    t: np.ndarray
    """Sample times, shape (S+1,) (s); t[0] = 0 is the start state."""
    states: np.ndarray
    """Flat states [pos, quat, vel, ang_vel(body)] (docs/DESIGN.md §2.5), shape (S+1, N, 13)."""
    rpm: np.ndarray
    """Motor speeds applied from t[k] to t[k+1] (after clipping), shape (S, N, 4) (RPM)."""
    crashed: np.ndarray
    """Crash flag after each sample, shape (S+1, N)."""

    @property
    def pos(self) -> np.ndarray:
        """Positions, world frame, shape (S+1, N, 3) (m)."""
        return self.states[..., 0:3]


def fly(
    sim: Simulator,
    start: DroneState,
    policy: Policy,
    n_steps: int,
    progress: bool = False,
) -> Flight:
    """Reset ``sim`` to ``start`` and fly ``n_steps`` control steps with ``policy``."""
    if n_steps < 1:
        raise ConfigError(f"n_steps={n_steps} must be ≥ 1")
    state = sim.reset(start)
    n = state.n
    states = np.empty((n_steps + 1, n, 13))
    rpms = np.empty((n_steps, n, 4))
    crashed = np.zeros((n_steps + 1, n), dtype=bool)
    states[0], crashed[0] = state.as_array(), state.crashed
    steps = range(n_steps)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="flight", leave=False)
    for k in steps:
        rpm = sim.check_rpm(policy(k, state))
        state = sim.step(rpm)
        rpms[k], states[k + 1], crashed[k + 1] = rpm, state.as_array(), state.crashed
    return Flight(np.arange(n_steps + 1) * DT_CTRL, states, rpms, crashed)
