"""A trajectory given by samples: a logged setpoint stream, held between its logged times."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from quadmppi.core.errors import ConfigError
from quadmppi.tasks.trajectories import TrajectorySample, _times


@dataclass(frozen=True, eq=False)
class SetpointStream:
    """Positions at logged times, as a controller receives them: each one held until the next (zero-order hold).

    t = 0 is ``times[0]``; before it the first setpoint holds, after ``duration`` the last. The velocity is
    the slope of the linear interpolation (what a flatness planner needs); acceleration and jerk are zero.
    """

    times: np.ndarray = field(repr=False)
    """Logged times (M,) (s), strictly increasing."""
    positions: np.ndarray = field(repr=False)
    """Setpoint positions (M, 3), world frame (m)."""
    yaw: float = 0.0
    """Constant heading (rad)."""

    def __post_init__(self) -> None:
        t = np.asarray(self.times, dtype=float)
        p = np.asarray(self.positions, dtype=float)
        if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise ConfigError(f"SetpointStream.times has shape {t.shape}: it must hold ≥ 2 finite, strictly increasing "
                              "times (s)")
        if p.shape != (t.size, 3) or not np.all(np.isfinite(p)):
            raise ConfigError(f"SetpointStream.positions has shape {p.shape}; expected ({t.size}, 3) finite "
                              "positions (m), one per time")
        object.__setattr__(self, "times", t - t[0])
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "_slope", np.diff(p, axis=0) / np.diff(self.times)[:, None])  # per interval (m/s)

    @property
    def duration(self) -> float:
        """The last logged time after the first (s)."""
        return float(self.times[-1])

    def sample(self, t: npt.ArrayLike) -> TrajectorySample:
        """The setpoint in force at times t (M,) (s) and the interpolation's slope there."""
        t = _times(t)
        k = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, self.times.size - 1)
        pos = self.positions[k]
        inside = (t >= 0) & (t < self.duration)
        vel = np.where(inside[:, None], self._slope[np.minimum(k, self._slope.shape[0] - 1)], 0.0)
        zeros = np.zeros_like(pos)
        m = t.size
        return TrajectorySample(pos, vel, zeros, zeros.copy(), np.full(m, self.yaw), np.zeros(m))
