"""A Gymnasium ``Env`` for one Crazyflie with RPM actions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from quadmppi.core.errors import ConfigError
from quadmppi.core.state import DroneState


class HoverEnv(gym.Env):
    """Fly one drone to a fixed target position.

    Action: motor speeds (4,) in [0, MAX_RPM] (RPM), motor order 0..3 (docs/design.md), held for one
    48 Hz control step. Observation (13,) float32: [pos (world, m), quat (x, y, z, w, body→world),
    vel (world, m/s), ang_vel (body, rad/s)]. Reward: −‖pos − target‖ (m) per step. The episode
    terminates on a crash and is truncated after ``max_steps``. ``reset`` starts hovering at
    ``start`` plus a uniform offset of up to ``start_noise`` (m) per axis.

    Any registered physics, staged ones included (``realistic``, ``realistic-random``): there the
    observation is the noisy estimate (``Simulator.observe``) while reward and termination use the true
    state (``info["state"]``), and each ``reset`` picks the simulator episode (its drawn drone, gusts and
    noise) from the env's ``np_random``, so ``reset(seed=s)`` replays.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        physics: str = "explicit",
        target: npt.ArrayLike = (0.0, 0.0, 1.0),
        start: npt.ArrayLike = (0.0, 0.0, 1.0),
        start_noise: float = 0.1,
        max_steps: int = 480,
        **sim_kwargs: object,
    ) -> None:
        from quadmppi.sim import make_sim

        if max_steps < 1:
            raise ConfigError(f"max_steps={max_steps} must be ≥ 1")
        if start_noise < 0:
            raise ConfigError(f"start_noise={start_noise} must be ≥ 0 (m)")
        self.sim = make_sim(physics, 1, **sim_kwargs)
        self.target = np.asarray(target, dtype=float)
        self.start = np.asarray(start, dtype=float)
        self.start_noise = float(start_noise)
        self.max_steps = int(max_steps)
        mx = np.float32(self.sim.params.max_rpm)
        self.action_space = gym.spaces.Box(0.0, mx, shape=(4,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(13,), dtype=np.float32)
        self._steps = 0

    def _obs(self, state: DroneState) -> np.ndarray:
        return state.as_array()[0].astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict[str, object]]:
        """Start hovering at ``start`` plus a uniform offset of up to ``start_noise`` (m) per axis.

        Returns the observation (13,) and an empty info dict; ``options`` is unused.
        """
        super().reset(seed=seed)
        offset = self.np_random.uniform(-self.start_noise, self.start_noise, size=3)
        episode = int(self.np_random.integers(2**31)) if self.sim.effects is not None else None
        state = self.sim.reset(DroneState.hover(self.start + offset), episode=episode)
        self._steps = 0
        return self._obs(self.sim.observe(state)), {}

    def step(self, action: npt.ArrayLike) -> tuple[np.ndarray, float, bool, bool, dict[str, object]]:
        """Apply motor speeds ``action`` (4,) (RPM) for one 48 Hz control step.

        Returns (observation, reward −‖pos − target‖ (m), terminated on a crash, truncated after
        ``max_steps``, info ``{"crashed": terminated}``, plus ``"state"``, the true (13,) state, where the
        observation is a noisy estimate).
        """
        state = self.sim.step(np.asarray(action, dtype=float)[None])
        self._steps += 1
        reward = -float(np.linalg.norm(state.pos[0] - self.target))
        terminated = bool(state.crashed[0])
        truncated = self._steps >= self.max_steps
        seen = self.sim.observe(state)
        info: dict[str, object] = {"crashed": terminated}
        if seen is not state:
            info["state"] = self._obs(state)
        return self._obs(seen), reward, terminated, truncated, info

    def close(self) -> None:
        """Close the simulator."""
        self.sim.close()
