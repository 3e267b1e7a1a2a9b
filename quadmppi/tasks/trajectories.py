"""Reference trajectories and their differentially flat desired states (docs/design.md).

Every trajectory implements :class:`Trajectory`: ``sample(t)`` for an array of times t (s) returns
a :class:`TrajectorySample` (position and its derivatives up to jerk in the world frame, ENU z up,
plus yaw). Times before 0 hold the start point, times after ``duration`` the final point, at rest.

Differential flatness turns a sample into the desired attitude and body rates: the thrust axis
z_b is along a + g·e_z, and the heading comes from the trajectory's yaw ψ. Built with
y_c = [−sin ψ, cos ψ, 0], x_b = y_c × z_b / ‖y_c × z_b‖, y_b = z_b × x_b, which is exactly the
project's Euler convention R = Rz(ψ)·Ry(pitch)·Rx(roll): the yaw of the desired rpy *is* ψ.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from quadmppi.core import rotations
from quadmppi.core.constants import GRAVITY  # the default g (m/s²) of the flatness maps below
from quadmppi.core.errors import ConfigError

Plane = Literal["xy", "xz", "yz"]
PLANES: tuple[str, ...] = ("xy", "xz", "yz")
"""Allowed ``Figure8.plane`` values: the two world axes the figure-8 spans."""


@dataclass(frozen=True, eq=False)
class TrajectorySample:
    """Desired flat outputs at M times."""

    pos: np.ndarray
    """Position, world frame (ENU, z up), shape (M, 3) (m)."""
    vel: np.ndarray
    """Velocity, world frame, shape (M, 3) (m/s)."""
    acc: np.ndarray
    """Acceleration, world frame, shape (M, 3) (m/s²)."""
    jerk: np.ndarray
    """Jerk, world frame, shape (M, 3) (m/s³)."""
    yaw: np.ndarray
    """Heading ψ about world z, shape (M,) (rad)."""
    yaw_rate: np.ndarray
    """dψ/dt, shape (M,) (rad/s)."""


@runtime_checkable
class Trajectory(Protocol):
    """Anything the evaluation can fly: a duration and a vectorised ``sample``."""

    @property
    def duration(self) -> float:
        """Length of the trajectory (s)."""
        ...

    def sample(self, t: np.ndarray) -> TrajectorySample:
        """Flat outputs at times t, shape (M,) (s); t < 0 holds the start, t > duration the end."""
        ...


# --------------------------------------------------------------------------- validation helpers


def _scalar(name: str, value: object, lo: float | None = None, closed: bool = False) -> float:
    """Finite float, > lo (or ≥ lo when closed); else ConfigError naming the field."""
    allowed = "a finite number" + ("" if lo is None else f" {'≥' if closed else '>'} {lo:g}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} = {value!r}; allowed: {allowed}") from None
    if not math.isfinite(v) or (lo is not None and (v < lo or (v == lo and not closed))):
        raise ConfigError(f"{name} = {value!r}; allowed: {allowed}")
    return v


def _points(name: str, value: npt.ArrayLike, ndim: int) -> np.ndarray:
    """Finite array of 3-vectors, shape (3,) for ndim 1 or (W, 3) for ndim 2, else ConfigError."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = np.full(0, np.nan)
    if arr.ndim != ndim or arr.shape[-1] != 3 or not np.all(np.isfinite(arr)):
        want = "(3,)" if ndim == 1 else "(W, 3)"
        raise ConfigError(f"{name} = {value!r}; allowed: finite values (no NaN or inf), shape {want}")
    return arr


def _vec3(name: str, value: npt.ArrayLike) -> tuple[float, float, float]:
    x, y, z = _points(name, value, 1).tolist()
    return x, y, z


def _times(t: npt.ArrayLike) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(t, dtype=float))
    if arr.ndim != 1 or not np.all(np.isfinite(arr)):
        raise ConfigError(f"t has shape {arr.shape} or non-finite entries; allowed: finite times, shape (M,)")
    return arr


def _const_sample(pos: np.ndarray, vel: np.ndarray, acc: np.ndarray, jerk: np.ndarray, yaw: float) -> TrajectorySample:
    m = pos.shape[0]
    return TrajectorySample(pos, vel, acc, jerk, np.full(m, yaw), np.zeros(m))


# --------------------------------------------------------------------------- polynomials

_DEG = 7
_K = np.arange(_DEG + 1)


def _basis(tau: np.ndarray | float, n: int) -> np.ndarray:
    """Rows d^n/dτ^n [τ^0 … τ^7] at τ, shape (…, 8)."""
    fac = np.array([math.perm(k, n) for k in _K], dtype=float)  # k!/(k−n)!, 0 for k < n
    return fac * np.asarray(tau, dtype=float)[..., None] ** np.maximum(_K - n, 0)


_REST7 = np.array([0, 0, 0, 0, 35, -84, 70, -20], dtype=float)
"""s(τ) = 35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷: 0 → 1 with zero velocity, acceleration and jerk at both ends."""


def _smooth5(x: np.ndarray, n: int) -> np.ndarray:
    """n-th derivative of the C² smoothstep σ(x) = 10x³ − 15x⁴ + 6x⁵ (n = −1: its integral from 0)."""
    c = {-1: [0, 0, 0, 0, 2.5, -3, 1], 0: [0, 0, 0, 10, -15, 6], 1: [0, 0, 30, -60, 30], 2: [0, 60, -180, 120]}[n]
    return np.polynomial.polynomial.polyval(x, c)


# --------------------------------------------------------------------------- built-ins


@dataclass(frozen=True)
class Hover:
    """Hold a point at rest."""

    pos: tuple[float, float, float]
    """Hover point, world frame, any 3-sequence (m)."""
    duration: float
    """Length (s), > 0."""
    yaw: float = 0.0
    """Constant heading (rad)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "pos", _vec3("pos", self.pos))
        object.__setattr__(self, "duration", _scalar("duration", self.duration, 0.0))
        object.__setattr__(self, "yaw", _scalar("yaw", self.yaw))

    def sample(self, t: npt.ArrayLike) -> TrajectorySample:
        """Flat outputs at times t, shape (M,) (s): the hover point, at rest."""
        m = _times(t).shape[0]
        z = np.zeros((m, 3))
        return _const_sample(np.tile(self.pos, (m, 1)), z, z.copy(), z.copy(), self.yaw)


@dataclass(frozen=True)
class Line:
    """Straight line from rest at ``start`` to rest at ``goal``, then ``hold`` seconds of hover.

    Time scaling s(τ) = 35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷, τ = t / travel_time, has zero velocity,
    acceleration and jerk at both ends. travel_time = ‖goal − start‖ / speed, so the mean speed
    along the path is ``speed``; the peak speed (at mid-path) is 35/16 ≈ 2.19 × ``speed``.
    """

    start: tuple[float, float, float]
    """Start point, world frame, any 3-sequence (m)."""
    goal: tuple[float, float, float]
    """Goal point, world frame, any 3-sequence (m)."""
    speed: float
    """Mean speed along the path (m/s), > 0."""
    hold: float = 1.0
    """Hover time at the goal appended to the duration (s), ≥ 0."""
    yaw: float = 0.0
    """Constant heading (rad)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _vec3("start", self.start))
        object.__setattr__(self, "goal", _vec3("goal", self.goal))
        object.__setattr__(self, "speed", _scalar("speed", self.speed, 0.0))
        object.__setattr__(self, "hold", _scalar("hold", self.hold, 0.0, closed=True))
        object.__setattr__(self, "yaw", _scalar("yaw", self.yaw))

    @property
    def travel_time(self) -> float:
        """Time from start to goal, ‖goal − start‖ / speed (s)."""
        return math.dist(self.start, self.goal) / self.speed

    @property
    def duration(self) -> float:
        """travel_time + hold (s)."""
        return self.travel_time + self.hold

    def sample(self, t: npt.ArrayLike) -> TrajectorySample:
        """Flat outputs at times t, shape (M,) (s); t < 0 holds the start, t > duration the goal."""
        t = _times(t)
        T = self.travel_time
        d = np.subtract(self.goal, self.start)
        tau = np.clip(t / T, 0.0, 1.0) if T > 0 else np.ones_like(t)
        k = 1.0 / T if T > 0 else 0.0  # dτ/dt
        s = [(_basis(tau, n) @ _REST7 * k**n)[:, None] * d for n in range(4)]
        pos, vel, acc, jerk = np.asarray(self.start) + s[0], s[1], s[2], s[3]
        return _const_sample(pos, vel, acc, jerk, self.yaw)


def ramped_phase(t: np.ndarray, w: float, r: float, D: float, ramp_in: bool = True) -> list[np.ndarray]:
    """Phase φ(t) and its first three time derivatives for cruise rate ``w`` (rad/s) ramped over ``r`` s.

    The rate φ̇ = w·σ(u)·σ(d) rises over [0, r] (u = t/r; with ``ramp_in`` False it is w from t = 0 on:
    an immediate start) and falls over [D − r, D] (d = (D − t)/r) by the C² smoothstep σ; φ(0) = 0
    and φ is constant before 0 and after the duration D (s).
    """
    d = np.clip((D - t) / r, 0, 1)  # ramp-out progress
    b0, b1, b2 = (_smooth5(d, n) for n in range(3))
    if ramp_in:
        u = np.clip(t / r, 0, 1)
        a0, a1, a2 = (_smooth5(u, n) for n in range(3))
        phi = w * (r * _smooth5(u, -1) + np.clip(t, r, D - r) - r + r * (0.5 - _smooth5(d, -1)))
    else:
        a0, a1, a2 = (t >= 0).astype(float), 0.0, 0.0
        phi = w * (np.clip(t, 0.0, D - r) + r * (0.5 - _smooth5(d, -1)))
    # φ̇ = w·σ(u)·σ(d): the ramps never overlap, so one factor is 1 wherever the other varies.
    return [phi, w * a0 * b0, w / r * (a1 * b0 - a0 * b1), w / r**2 * (a2 * b0 - 2 * a1 * b1 + a0 * b2)]


def _gerono(phi: np.ndarray, n: int) -> np.ndarray:
    """n-th φ-derivative of the lemniscate of Gerono u(φ) = (sin φ, ½ sin 2φ), shape (M, 2)."""
    return np.stack([np.sin(phi + n * np.pi / 2), 2.0 ** (n - 1) * np.sin(2 * phi + n * np.pi / 2)], axis=-1)


_PHI = np.linspace(0.0, 2 * np.pi, 4096, endpoint=False)
_GERONO_LAP = float(np.mean(np.linalg.norm(_gerono(_PHI, 1), axis=-1)) * 2 * np.pi)
"""Length of one lap of u(φ) for unit scale (m per m of scale); trapezoid rule, spectrally accurate."""


@dataclass(frozen=True)
class Figure8:
    """Figure-8 (lemniscate of Gerono) from rest at ``center``, back to rest after ``laps`` laps.

    p = center + scale·(sin φ, ½ sin 2φ) along the two axes of ``plane`` (other axis constant).
    The phase rate φ̇ rises from 0 to its cruise value ω over ``ramp`` seconds by the C² smoothstep
    σ(x) = 10x³ − 15x⁴ + 6x⁵ and falls back the same way at the end, so velocity, acceleration
    and jerk are continuous and zero at both ends. ω is set so the mean path speed over a lap
    during cruise equals ``speed`` (the instantaneous speed varies along the curve).
    """

    center: tuple[float, float, float]
    """Crossing point, start and (for whole laps) end point, world frame, any 3-sequence (m)."""
    scale: float
    """Half-width along the plane's first axis (m), > 0; the second axis spans ±scale/2."""
    speed: float
    """Mean path speed during cruise (m/s), > 0."""
    plane: Plane = "xy"
    """World axes spanned: "xy" (horizontal, height center[2]), "xz" or "yz" (vertical)."""
    yaw: float = 0.0
    """Constant heading (rad)."""
    laps: float = 1.0
    """Laps of phase 2π flown in total, ramps included, > 0."""
    ramp: float = 2.0
    """Ramp-in (and ramp-out) time of the phase rate (s), > 0."""
    rate: float = field(init=False, repr=False)
    """Cruise phase rate ω (rad/s), derived."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vec3("center", self.center))
        if self.plane not in PLANES:
            raise ConfigError(f"plane = {self.plane!r}; allowed: {PLANES}")
        for name in ("scale", "speed", "laps", "ramp"):
            object.__setattr__(self, name, _scalar(name, getattr(self, name), 0.0))
        object.__setattr__(self, "yaw", _scalar("yaw", self.yaw))
        object.__setattr__(self, "rate", 2 * np.pi * self.speed / (_GERONO_LAP * self.scale))
        if self.ramp > self.laps * self.lap_period:
            raise ConfigError(
                f"ramp = {self.ramp!r} s leaves no time to cruise; allowed: ramp ≤ laps × lap period = "
                f"{self.laps * self.lap_period:.3f} s (or raise laps, lower speed)"
            )

    @property
    def lap_period(self) -> float:
        """Time of one lap at cruise rate, 2π/ω (s)."""
        return 2 * np.pi / self.rate

    @property
    def duration(self) -> float:
        """Total time, laps × lap_period + ramp (s): each ramp covers half the phase of cruising as long."""
        return self.laps * self.lap_period + self.ramp

    def _phase(self, t: np.ndarray) -> list[np.ndarray]:
        """φ and its first three time derivatives (rad, rad/s, rad/s², rad/s³)."""
        return ramped_phase(t, self.rate, self.ramp, self.duration)

    def sample(self, t: npt.ArrayLike) -> TrajectorySample:
        """Flat outputs at times t, shape (M,) (s); t < 0 holds the start, t > duration the end."""
        t = _times(t)
        phi, f1, f2, f3 = self._phase(t)
        u = [_gerono(phi, n) for n in range(4)]
        axes = np.zeros((2, 3))
        axes[[0, 1], ["xyz".index(c) for c in self.plane]] = self.scale
        derivs = [
            u[0],
            u[1] * f1[:, None],
            u[2] * f1[:, None] ** 2 + u[1] * f2[:, None],
            u[3] * f1[:, None] ** 3 + 3 * u[2] * (f1 * f2)[:, None] + u[1] * f3[:, None],
        ]
        pos, vel, acc, jerk = (x @ axes for x in derivs)
        return _const_sample(pos + np.asarray(self.center), vel, acc, jerk, self.yaw)


@dataclass(frozen=True)
class MinSnap:
    """Minimum-snap piecewise 7th-order polynomials through waypoints, at rest at both ends.

    Minimises ∫‖d⁴p/dt⁴‖² dt subject to passing each waypoint at its knot time, with velocity,
    acceleration and jerk zero at the ends. Its optimum is the degree-7 spline that is C⁶ at the
    interior knots, so the QP is solved as that square linear system (8 unknowns per segment and
    axis). Segment times are ``times`` or, when None, distance / speed.
    """

    waypoints: tuple[tuple[float, float, float], ...]
    """Points to pass, world frame, shape (W, 3) with W ≥ 2 (m)."""
    times: tuple[float, ...] | None = None
    """Durations of the W − 1 segments (s), each > 0; None: distance / speed."""
    speed: float = 1.0
    """Mean speed used for segment times when ``times`` is None (m/s), > 0."""
    knots: np.ndarray = field(init=False, repr=False, compare=False)
    """Knot times, shape (W,), knots[0] = 0 (s), derived."""
    coeffs: np.ndarray = field(init=False, repr=False, compare=False)
    """Polynomial coefficients in τ = (t − knot) / segment time, shape (W − 1, 8, 3), derived."""

    def __post_init__(self) -> None:
        wp = _points("waypoints", self.waypoints, 2)
        if wp.shape[0] < 2:
            raise ConfigError(f"waypoints = {self.waypoints!r}; allowed: at least 2 points, shape (W, 3)")
        object.__setattr__(self, "waypoints", tuple(map(tuple, wp.tolist())))
        object.__setattr__(self, "speed", _scalar("speed", self.speed, 0.0))
        if self.times is None:
            seg = np.linalg.norm(np.diff(wp, axis=0), axis=1) / self.speed
            if np.any(seg <= 0):
                raise ConfigError("waypoints: consecutive waypoints coincide; allowed: distinct points or pass times")
        else:
            try:
                seg = np.asarray(self.times, dtype=float).ravel()
            except (TypeError, ValueError):
                seg = np.full(0, np.nan)
            if seg.shape != (wp.shape[0] - 1,) or not np.all(np.isfinite(seg) & (seg > 0)):
                raise ConfigError(f"times = {self.times!r}; allowed: {wp.shape[0] - 1} finite durations > 0 (s)")
            object.__setattr__(self, "times", tuple(seg.tolist()))
        object.__setattr__(self, "knots", np.concatenate([[0.0], np.cumsum(seg)]))
        object.__setattr__(self, "coeffs", _min_snap(wp, seg))
        self.knots.setflags(write=False)
        self.coeffs.setflags(write=False)

    @property
    def duration(self) -> float:
        """Total time, the sum of segment times (s)."""
        return float(self.knots[-1])

    def derivative(self, t: npt.ArrayLike, order: int) -> np.ndarray:
        """order-th time derivative of position at times t (M,), shape (M, 3) (m/s^order); 0 ≤ order ≤ 7."""
        t = _times(t)
        i = np.clip(np.searchsorted(self.knots, t, side="right") - 1, 0, len(self.coeffs) - 1)
        T = np.diff(self.knots)[i]
        tau = np.clip((t - self.knots[i]) / T, 0.0, 1.0)
        out = np.einsum("mk,mkd->md", _basis(tau, order), self.coeffs[i]) / T[:, None] ** order
        if order > 0:  # held at rest outside [0, duration]
            out[(t < 0) | (t > self.duration)] = 0.0
        return out

    def sample(self, t: npt.ArrayLike) -> TrajectorySample:
        """Flat outputs at times t, shape (M,) (s); t < 0 holds the first waypoint, t > duration the last."""
        pos, vel, acc, jerk = (self.derivative(t, n) for n in range(4))
        return _const_sample(pos, vel, acc, jerk, 0.0)


def _min_snap(wp: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Coefficients (N, 8, 3) of the rest-to-rest, C⁶, degree-7 spline through wp (N+1, 3), segment times seg (N,)."""
    n_seg = len(seg)
    A, b = np.zeros((8 * n_seg, 8 * n_seg)), np.zeros((8 * n_seg, 3))
    for n in range(4):  # ends: pos = waypoint, vel = acc = jerk = 0
        A[n, :8], A[4 + n, -8:] = _basis(0.0, n), _basis(1.0, n)
    b[0], b[4] = wp[0], wp[-1]
    for j in range(1, n_seg):  # knot j joins segment j−1 (left, τ = 1) and segment j (right, τ = 0)
        r, left, right = 8 * j, slice(8 * (j - 1), 8 * j), slice(8 * j, 8 * (j + 1))
        A[r, left], A[r + 1, right] = _basis(1.0, 0), _basis(0.0, 0)
        b[r], b[r + 1] = wp[j], wp[j]
        for n in range(1, 7):  # derivative n continuous (row scaled by T_{j−1}^n)
            A[r + 1 + n, left], A[r + 1 + n, right] = _basis(1.0, n), -_basis(0.0, n) * (seg[j - 1] / seg[j]) ** n
    return np.linalg.solve(A, b).reshape(n_seg, 8, 3)


# --------------------------------------------------------------------------- differential flatness


def _frame(
    acc: npt.ArrayLike, yaw: npt.ArrayLike, gravity: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Thrust (…, 3) a + g·e_z and body axes x_b, y_b, z_b (…, 3) in the world frame."""
    acc, yaw = np.asarray(acc, dtype=float), np.asarray(yaw, dtype=float)
    f = acc + np.array([0.0, 0.0, gravity])
    nf = np.linalg.norm(f, axis=-1, keepdims=True)
    if np.any(nf < 1e-9):
        raise ConfigError("acc: a + g·e_z vanishes (free fall); the flat attitude is undefined there")
    z = f / nf
    y_c = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], axis=-1)
    x = np.cross(y_c, z)
    nx = np.linalg.norm(x, axis=-1, keepdims=True)
    if np.any(nx < 1e-9):
        raise ConfigError("acc: thrust axis parallel to the heading's y axis (roll ±90°); the flat yaw is undefined")
    x = x / nx
    return f, x, np.cross(z, x), z


def flat_rotation(acc: npt.ArrayLike, yaw: npt.ArrayLike, gravity: float = GRAVITY) -> np.ndarray:
    """Desired body→world rotation (…, 3, 3) for world acceleration (…, 3) (m/s²) and yaw (…) (rad)."""
    _, x, y, z = _frame(acc, yaw, gravity)
    return np.stack([x, y, z], axis=-1)


def flat_attitude(acc: npt.ArrayLike, yaw: npt.ArrayLike, gravity: float = GRAVITY) -> tuple[np.ndarray, np.ndarray]:
    """Desired attitude: quaternion (…, 4) (x, y, z, w) and rpy (…, 3) (rad), with rpy[..., 2] = yaw wrapped."""
    q = rotations.matrix_to_quat(flat_rotation(acc, yaw, gravity))
    return q, rotations.quat_to_rpy(q)


def flat_body_rates(
    acc: npt.ArrayLike, jerk: npt.ArrayLike, yaw: npt.ArrayLike, yaw_rate: npt.ArrayLike, gravity: float = GRAVITY
) -> np.ndarray:
    """Desired body rates (p, q, r) (…, 3) (rad/s) from world acc (m/s²), jerk (m/s³), yaw (rad), yaw_rate (rad/s).

    p = −h·y_b, q = h·x_b with h = (j − (z_b·j) z_b) / ‖a + g·e_z‖ (Mellinger & Kumar). r is exact for
    this heading construction, r = (q z_b·y_c + ψ̇ x_b·x_c) / (y_b·y_c); Mellinger's r = ψ̇ (e_z·z_b) drops
    the q-term, which is nonzero whenever the drone rolls and pitches at once.
    """
    f, x, y, z = _frame(acc, yaw, gravity)
    jerk, yaw, yaw_rate = (np.asarray(v, dtype=float) for v in (jerk, yaw, yaw_rate))
    h = (jerk - np.sum(z * jerk, axis=-1, keepdims=True) * z) / np.linalg.norm(f, axis=-1, keepdims=True)
    p, q = -np.sum(h * y, axis=-1), np.sum(h * x, axis=-1)
    x_c = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=-1)
    y_c = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], axis=-1)
    r = (q * np.sum(z * y_c, axis=-1) + yaw_rate * np.sum(x * x_c, axis=-1)) / np.sum(y * y_c, axis=-1)
    return np.stack([p, q, r], axis=-1)


def reference(traj: Trajectory, t: np.ndarray, gravity: float = GRAVITY) -> np.ndarray:
    """Desired 12-vector [pos(3), rpy(3), vel(3), body rates(3)] at times t (M,), shape (M, 12) (SI units)."""
    s = traj.sample(t)
    _, rpy = flat_attitude(s.acc, s.yaw, gravity)
    rates = flat_body_rates(s.acc, s.jerk, s.yaw, s.yaw_rate, gravity)
    return np.concatenate([s.pos, rpy, s.vel, rates], axis=-1)


def stack_samples(trajs: Iterable[Trajectory], t: np.ndarray) -> TrajectorySample:
    """Samples of N trajectories at the same times t (M,), stacked along axis 1.

    A :class:`TrajectorySample` whose fields have shapes (M, N, 3) (pos, vel, acc, jerk) and (M, N)
    (yaw, yaw_rate), the layout of a batch of drones over time.
    """
    samples = [tr.sample(t) for tr in trajs]
    if not samples:
        raise ConfigError("stack_samples needs at least one trajectory")
    return TrajectorySample(*(np.stack([getattr(s, f) for s in samples], axis=1)
                              for f in ("pos", "vel", "acc", "jerk", "yaw", "yaw_rate")))


# --------------------------------------------------------------------------- sums of sinusoids


@dataclass(frozen=True)
class SineCurve:
    """A closed or climbing curve that is a sum of sinusoids in its phase, flown at a mean speed.

    p(φ) = start + R_z(heading)·(c(φ) − c(0)), c_i(φ) = Σ_h amp[h][i]·sin(freq[h]·φ + phase[h][i])
    + climb[i]·φ/2π: circles, helices and Lissajous curves. The phase follows :func:`ramped_phase`
    at the cruise rate ω that makes the mean path speed over a lap equal ``speed``; with ``ramp_in``
    False the reference starts at cruise speed (an immediate manoeuvre from hover), otherwise from
    rest. It always ends at rest.
    """

    start: tuple[float, float, float]
    """Start point, world frame (m)."""
    amp: tuple[tuple[float, float, float], ...]
    """Amplitude of each harmonic along world x, y, z before the heading rotation, shape (H, 3) (m)."""
    freq: tuple[float, ...]
    """Phase multiplier of each harmonic, shape (H,) (dimensionless, > 0)."""
    phase: tuple[tuple[float, float, float], ...]
    """Phase offset of each harmonic per axis, shape (H, 3) (rad)."""
    speed: float
    """Mean path speed during cruise (m/s), > 0."""
    climb: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Drift per lap of 2π phase along x, y, z (m): a helix climbs along z."""
    laps: float = 1.0
    """Laps of phase 2π flown, ramps included, > 0."""
    ramp: float = 1.0
    """Ramp time of the phase rate at the end (and the start with ``ramp_in``) (s), > 0."""
    ramp_in: bool = True
    """True: start from rest; False: the reference starts at cruise speed."""
    heading: float = 0.0
    """Rotation of the curve about the vertical through ``start`` (rad)."""
    yaw: float = 0.0
    """Constant heading of the drone (rad)."""
    rate: float = field(init=False, repr=False)
    """Cruise phase rate ω (rad/s), derived."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _vec3("start", self.start))
        amp, phase = _points("amp", self.amp, 2), _points("phase", self.phase, 2)
        freq = np.asarray(self.freq, dtype=float).reshape(-1)
        if amp.shape[1] != 3 or phase.shape != amp.shape or freq.shape != (amp.shape[0],) or not np.all(freq > 0):
            raise ConfigError(f"amp {amp.shape}, phase {phase.shape}, freq {freq.shape}: allowed (H, 3), (H, 3) and "
                              "(H,) with every freq > 0")
        object.__setattr__(self, "amp", tuple(map(tuple, amp.tolist())))
        object.__setattr__(self, "phase", tuple(map(tuple, phase.tolist())))
        object.__setattr__(self, "freq", tuple(freq.tolist()))
        object.__setattr__(self, "climb", _vec3("climb", self.climb))
        for name in ("speed", "laps", "ramp"):
            object.__setattr__(self, name, _scalar(name, getattr(self, name), 0.0))
        for name in ("heading", "yaw"):
            object.__setattr__(self, name, _scalar(name, getattr(self, name)))
        mean_speed = float(np.mean(np.linalg.norm(self._curve(_PHI, 1), axis=-1)))
        if not mean_speed > 0:
            raise ConfigError("amp and climb are all zero: the curve does not move")
        object.__setattr__(self, "rate", self.speed / mean_speed)
        if self.ramp * (2 if self.ramp_in else 1) > self.duration:
            raise ConfigError(f"ramp = {self.ramp!r} s leaves no time to cruise; lower it or raise laps")

    def _curve(self, phi: np.ndarray, n: int) -> np.ndarray:
        """n-th φ-derivative of c(φ), shape (M, 3), in the curve's frame (before the heading rotation)."""
        amp, freq, phase = np.asarray(self.amp), np.asarray(self.freq), np.asarray(self.phase)
        arg = freq[None, :, None] * phi[:, None, None] + phase[None] + n * np.pi / 2
        out = (amp * freq[:, None] ** n * np.sin(arg)).sum(1)
        if n <= 1:
            out = out + np.asarray(self.climb) * (phi[:, None] if n == 0 else 1.0) / (2 * np.pi)
        return out

    @property
    def duration(self) -> float:
        """Total time (s): laps × 2π/ω plus the ramp-out's and ramp-in's half ramps."""
        return self.laps * 2 * np.pi / self.rate + self.ramp * (1.0 if self.ramp_in else 0.5)

    def sample(self, t: npt.ArrayLike) -> TrajectorySample:
        """Flat outputs at times t, shape (M,) (s); t < 0 holds the start, t > duration the end."""
        t = _times(t)
        phi, f1, f2, f3 = ramped_phase(t, self.rate, self.ramp, self.duration, self.ramp_in)
        c = [self._curve(phi, n) for n in range(4)]
        derivs = [
            c[0] - self._curve(np.zeros(1), 0),
            c[1] * f1[:, None],
            c[2] * f1[:, None] ** 2 + c[1] * f2[:, None],
            c[3] * f1[:, None] ** 3 + 3 * c[2] * (f1 * f2)[:, None] + c[1] * f3[:, None],
        ]
        ch, sh = np.cos(self.heading), np.sin(self.heading)
        rot = np.array([[ch, -sh, 0.0], [sh, ch, 0.0], [0.0, 0.0, 1.0]])
        pos, vel, acc, jerk = (x @ rot.T for x in derivs)
        return _const_sample(pos + np.asarray(self.start), vel, acc, jerk, self.yaw)
