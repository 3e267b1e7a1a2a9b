"""Closed-loop flight of a batch of drones in a simulator: the one time-step loop everyone uses."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL
from quadmppi.core.state import DroneState
from quadmppi.sim.base import InnerLoop, Simulator

Policy = Callable[[int, DroneState], np.ndarray]
"""policy(step, state) -> RPM (N, 4) to apply from time step·DT_CTRL to (step+1)·DT_CTRL; ``state`` is what
the controller sees (``Simulator.observe``: the true state, plus noise where the estimate effect is on)."""


@dataclass(frozen=True)
class Flight:
    """What a batch of N drones did over S control steps (48 Hz)."""

    t: np.ndarray
    """Sample times, shape (S+1,) (s); t[0] = 0 is the start state."""
    states: np.ndarray
    """Flat states [pos, quat, vel, ang_vel(body)] (docs/design.md), shape (S+1, N, 13)."""
    rpm: np.ndarray
    """Motor speeds applied from t[k] to t[k+1] (after clipping), shape (S, N, 4) (RPM); with an inner loop
    the mean of its substeps' commands."""
    crashed: np.ndarray
    """Crash flag after each sample, shape (S+1, N)."""
    observed: np.ndarray | None = None
    """The states the policy saw (with estimate noise), shape (S+1, N, 13); None where the estimate is exact."""
    motor_rpm: np.ndarray | None = None
    """Motor speeds at each sample (after lag, latency and sag), shape (S+1, N, 4) (RPM); None without effects."""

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
    inner: InnerLoop | None = None,
    episode: int | None = None,
) -> Flight:
    """Reset ``sim`` to ``start`` and fly ``n_steps`` control steps with ``policy``.

    ``episode``: the episode whose effect draws and noise the simulator uses (``Simulator.reset``; None:
    one more than its last — which depends on what this simulator flew before).

    ``inner`` is a controller's inner loop run at every later physics substep (``Simulator.step``); the
    flight's ``rpm`` is then each control step's mean command.

    The policy gets ``sim.observe(state)`` (the true state unless the simulator's estimate noise is on);
    the flight records the true states (``states``, for every metric) and, where they differ, the
    observed ones.
    """
    if n_steps < 1:
        raise ConfigError(f"n_steps={n_steps} must be ≥ 1")
    state = sim.reset(start, episode=episode)
    n = state.n
    states = np.empty((n_steps + 1, n, 13))
    rpms = np.empty((n_steps, n, 4))
    crashed = np.zeros((n_steps + 1, n), dtype=bool)
    states[0], crashed[0] = state.as_array(), state.crashed
    effects = getattr(sim, "has_effects", False)
    observed = np.empty((n_steps + 1, n, 13)) if effects else None
    motor = np.empty((n_steps + 1, n, 4)) if effects else None
    if motor is not None:
        motor[0] = sim.motor_rpm
    steps = range(n_steps)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="flight", leave=False)
    seen = sim.observe(state) if effects else state
    if observed is not None:
        observed[0] = seen.as_array()
    for k in steps:
        rpm = sim.check_rpm(policy(k, seen))
        state = sim.step(rpm, inner)
        if inner is not None:
            rpm = sim.last_command
        rpms[k], states[k + 1], crashed[k + 1] = rpm, state.as_array(), state.crashed
        seen = sim.observe(state) if effects else state
        if effects:
            observed[k + 1], motor[k + 1] = seen.as_array(), sim.motor_rpm
    if observed is not None and (observed == states).all():
        observed = None  # no estimate noise: the policy saw the true states
    return Flight(np.arange(n_steps + 1) * DT_CTRL, states, rpms, crashed, observed, motor)
