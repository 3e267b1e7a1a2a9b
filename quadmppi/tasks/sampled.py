"""Trajectories given by samples: a logged setpoint stream, or the smooth curve its samples were drawn from."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from quadmppi.core.errors import ConfigError
from quadmppi.tasks.trajectories import TrajectorySample, _times


def _checked(name: str, times: npt.ArrayLike, positions: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(times, dtype=float)
    p = np.asarray(positions, dtype=float)
    if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ConfigError(f"{name}.times has shape {t.shape}: it must hold ≥ 2 finite, strictly increasing times (s)")
    if p.shape != (t.size, 3) or not np.all(np.isfinite(p)):
        raise ConfigError(f"{name}.positions has shape {p.shape}; expected ({t.size}, 3) finite positions (m), one "
                          "per time")
    return t - t[0], p


@dataclass(frozen=True, eq=False)
class SetpointStream:
    """Positions at logged times, as a controller receives them: each one held until the next (zero-order hold).

    t = 0 is ``times[0]``; before it the first setpoint holds, after ``duration`` the last. The velocity is
    the slope of the linear interpolation (what a flatness planner needs), except over an interval faster than
    ``max_speed``: that is a step (a jump of the setpoint, e.g. to the landing point), with no velocity a drone could
    follow, so its velocity is zero. Acceleration and jerk are zero.
    """

    times: np.ndarray = field(repr=False)
    """Logged times (M,) (s), strictly increasing."""
    positions: np.ndarray = field(repr=False)
    """Setpoint positions (M, 3), world frame (m)."""
    yaw: float = 0.0
    """Constant heading (rad)."""
    max_speed: float | None = None
    """Slope above which an interval is a step (m/s); None: every interval's slope is its velocity."""

    def __post_init__(self) -> None:
        t, p = _checked("SetpointStream", self.times, self.positions)
        if self.max_speed is not None and not (np.isfinite(self.max_speed) and self.max_speed > 0):
            raise ConfigError(f"SetpointStream.max_speed={self.max_speed!r} must be a positive speed (m/s) or None")
        slope = np.diff(p, axis=0) / np.diff(t)[:, None]  # per interval (m/s)
        if self.max_speed is not None:
            slope[np.linalg.norm(slope, axis=1) > self.max_speed] = 0.0
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "_slope", slope)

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


@dataclass(frozen=True, eq=False)
class SmoothedStream:
    """The smooth curve behind a sampled setpoint stream: a cubic smoothing spline through its samples.

    The spline minimises Σ (p_i − f(t_i))² + λ ∫ f''² dt with λ = 1 / (h ω_c⁴) (h the median sample spacing,
    ω_c = 2π ``cutoff_hz``): for samples h apart that is a low-pass filter of gain 1 / (1 + (f / f_c)⁴), ½ at the
    cutoff, so the curve passes and the logging's jitter is smoothed. An interval faster than ``max_speed`` is a
    step between two curves (e.g. the jump to the landing point): the reference jumps there as the stream does, and
    each side is smoothed on its own; a piece of fewer than 5 samples is held as logged. Velocity, acceleration and
    jerk are the spline's derivatives; t = 0 is ``times[0]``; outside [0, duration] the end positions hold, at rest.
    """

    times: np.ndarray = field(repr=False)
    """Logged times (M,) (s), strictly increasing."""
    positions: np.ndarray = field(repr=False)
    """Setpoint positions (M, 3), world frame (m)."""
    cutoff_hz: float = 2.0
    """Frequency at which the samples pass at half their amplitude (Hz)."""
    max_speed: float | None = None
    """Slope above which an interval is a step (m/s); None: no step, one curve."""
    yaw: float = 0.0
    """Constant heading (rad)."""

    def __post_init__(self) -> None:
        from scipy.interpolate import make_smoothing_spline

        t, p = _checked("SmoothedStream", self.times, self.positions)
        if not (np.isfinite(self.cutoff_hz) and self.cutoff_hz > 0):
            raise ConfigError(f"SmoothedStream.cutoff_hz={self.cutoff_hz!r} must be a positive frequency (Hz)")
        if self.max_speed is not None and not (np.isfinite(self.max_speed) and self.max_speed > 0):
            raise ConfigError(f"SmoothedStream.max_speed={self.max_speed!r} must be a positive speed (m/s) or None")
        lam = 1.0 / (float(np.median(np.diff(t))) * (2 * np.pi * self.cutoff_hz) ** 4)
        steps = np.zeros(t.size - 1, dtype=bool)
        if self.max_speed is not None:
            steps = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t) > self.max_speed
        bounds = np.concatenate([[0], np.flatnonzero(steps) + 1, [t.size]])
        pieces = []  # per piece: the spline and its derivatives 1..3, or None where held as logged
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            spline = make_smoothing_spline(t[a:b], p[a:b], lam=lam) if b - a >= 5 else None
            pieces.append(None if spline is None else [spline] + [spline.derivative(n) for n in (1, 2, 3)])
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "_pieces", pieces)
        object.__setattr__(self, "_starts", t[bounds[:-1]])  # each piece's first time (s)

    @property
    def duration(self) -> float:
        """The last logged time after the first (s)."""
        return float(self.times[-1])

    def sample(self, t: npt.ArrayLike) -> TrajectorySample:
        """The curve and its derivatives at times t (M,) (s)."""
        t = _times(t)
        at = np.clip(t, 0.0, self.duration)
        piece = np.searchsorted(self._starts, at, side="right") - 1
        out = np.zeros((4, t.size, 3))
        for j, splines in enumerate(self._pieces):
            here = piece == j
            if not here.any():
                continue
            if splines is None:  # held as logged
                k = np.searchsorted(self.times, at[here], side="right") - 1
                out[0, here] = self.positions[k]
            else:
                for n, s in enumerate(splines):
                    out[n, here] = s(at[here])
        inside = ((t >= 0) & (t <= self.duration))[:, None]
        m = t.size
        return TrajectorySample(out[0], np.where(inside, out[1], 0.0), np.where(inside, out[2], 0.0),
                                np.where(inside, out[3], 0.0), np.full(m, self.yaw), np.zeros(m))
