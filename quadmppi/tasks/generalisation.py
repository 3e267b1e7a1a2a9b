"""The generalisation task set: shapes, speeds and starts that neither the dataset nor Table 1 holds.

Four shape families — circles, helices, 3-D Lissajous curves (2:3 in the plane, a vertical hop)
and regular polygons flown as minimum-snap paths through their corners — at mean speeds
0.5–2.5 m/s (the dataset and the evaluation set: lines and figure-8s at 0.5–1.5 m/s) and start
heights 5 cm–2 m. The sinusoid shapes alternate between a smooth start from rest and an
immediate one (the reference leaves at cruise speed while the drone hovers); polygons always
start and stop at rest. Sizes are enlarged where needed so the reference's peak acceleration
stays within :data:`MAX_ACC` (a Crazyflie tilts ≈ 40° for it).

Two disjoint halves with their own seeds: ``tune`` (choose controller settings on it) and
``report`` (the table of the report); never tune on the second.

A second family, the slow set (:func:`slow_tasks`), flies the three sinusoid shapes slowly and smoothly — mean
speeds 0.2–1.0 m/s, always from rest with the speed ramped in, peak acceleration within :data:`SLOW_MAX_ACC` (a
tilt of ≈ 17°) — where a feedback law is precise and what remains of MPPI's error is its own noise; it has its own
two halves and seeds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quadmppi.core.errors import ConfigError
from quadmppi.core.validation import check_fields
from quadmppi.tasks.trajectories import MinSnap, SineCurve, Trajectory

GEN_SHAPES: tuple[str, ...] = ("circle", "helix", "lissajous", "polygon")
"""The shape families (none of them is in the dataset or the evaluation set)."""
GEN_STARTS: tuple[str, ...] = ("rest", "moving")
"""'rest': the reference starts from rest; 'moving': it starts at cruise speed (an immediate manoeuvre)."""
GEN_SPLITS: dict[str, int] = {"tune": 20270, "report": 20271}
"""Seed of each half of the set (the dataset draws with 0, the evaluation set with 12345)."""
GEN_SPEED_RANGE: tuple[float, float] = (0.5, 2.5)
"""Mean path speeds (m/s)."""
SLOW_SPLITS: dict[str, int] = {"tune": 20272, "report": 20273}
"""Seed of each half of the slow set (:func:`slow_tasks`)."""
SLOW_SPEED_RANGE: tuple[float, float] = (0.2, 1.0)
"""Mean path speeds of the slow set (m/s)."""
GEN_HEIGHT_RANGE: tuple[float, float] = (0.05, 2.0)
"""Start heights (m); every shape's path stays at or above its start height, and below 2.5 m."""
GEN_SIZE_RANGE: tuple[float, float] = (0.5, 1.5)
"""Radius of circles, helices and polygons, half-width of Lissajous curves (m), before the MAX_ACC enlargement."""
MAX_ACC: float = 8.0
"""Peak reference acceleration (m/s²); larger shapes are scaled up until they respect it."""
SLOW_SHAPES: tuple[str, ...] = ("circle", "helix", "lissajous")
"""The slow set's shapes: the smooth ones (a polygon stops at every corner)."""
SLOW_MAX_ACC: float = 3.0
"""Peak reference acceleration of the slow set (m/s²)."""
MAX_CRUISE_S: float = 6.0
"""Cruise time cap (s): slow, large shapes fly part of a lap."""
RAMP_S: float = 1.0
"""Speed ramp of the sinusoid shapes (s)."""


@dataclass(frozen=True)
class GenTask:
    """One task of the generalisation set."""

    shape: str
    """One of :data:`GEN_SHAPES`."""
    start: str
    """One of :data:`GEN_STARTS`."""
    speed: float
    """Mean path speed (m/s)."""
    height: float
    """Start height (m)."""
    size: float
    """Radius / half-width after the MAX_ACC enlargement (m)."""
    heading: float
    """Rotation of the shape about the vertical through its start (rad)."""
    detail: float
    """Helix: climb over the flight (m, ±); Lissajous: the vertical hop (m); polygon: corners (3–6)."""
    split: str
    """'tune' or 'report'."""

    def __post_init__(self) -> None:
        check_fields(self)
        if self.shape not in GEN_SHAPES:
            raise ConfigError(f"GenTask.shape={self.shape!r} unknown; allowed: {GEN_SHAPES}")
        if self.start not in GEN_STARTS:
            raise ConfigError(f"GenTask.start={self.start!r} unknown; allowed: {GEN_STARTS}")
        if self.split not in GEN_SPLITS:
            raise ConfigError(f"GenTask.split={self.split!r} unknown; allowed: {tuple(GEN_SPLITS)}")

    def trajectory(self) -> Trajectory:
        """The task as a trajectory starting at (0, 0, height)."""
        return _build(self.shape, self.start, self.speed, self.height, self.size, self.heading, self.detail)


def _build(shape: str, start: str, speed: float, height: float, size: float, heading: float,
           detail: float) -> Trajectory:
    p0 = (0.0, 0.0, height)
    if shape == "polygon":
        n = int(round(detail))
        ang = heading + np.pi + 2 * np.pi * np.arange(n + 1) / n  # corner 0 = the start, centre ahead
        centre = -size * np.array([np.cos(heading + np.pi), np.sin(heading + np.pi)])
        wp = np.stack([centre[0] + size * np.cos(ang), centre[1] + size * np.sin(ang), np.full(n + 1, height)], 1)
        wp[-1] = wp[0]
        return MinSnap(tuple(map(tuple, wp)), speed=speed)
    if shape in ("circle", "helix"):
        amp, freq, phase = ((size, size, 0.0),), (1.0,), ((np.pi / 2, 0.0, 0.0),)
    else:  # lissajous: 2:3 in the plane, a vertical hop detail·(1 − cos φ)/2 ≥ 0
        amp = ((0.0, 0.0, -0.5 * detail), (size, 0.0, 0.0), (0.0, 0.5 * size, 0.0))
        freq, phase = (1.0, 2.0, 3.0), ((0.0, 0.0, np.pi / 2), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    probe = SineCurve(p0, amp, freq, phase, speed, ramp=RAMP_S)
    laps = min(1.0, MAX_CRUISE_S * probe.rate / (2 * np.pi))
    climb = (0.0, 0.0, detail / laps) if shape == "helix" else (0.0, 0.0, 0.0)
    return SineCurve(p0, amp, freq, phase, speed, climb=climb, laps=laps, ramp=RAMP_S,
                     ramp_in=start == "rest", heading=heading)


def _peak_acc(traj: Trajectory) -> float:
    t = np.linspace(0.0, traj.duration, 2000)
    return float(np.linalg.norm(traj.sample(t).acc, axis=-1).max())


def gen_tasks(n: int = 50, split: str = "report") -> list[GenTask]:
    """``n`` seeded tasks of one half of the generalisation set, the shapes in turn.

    Task i has shape GEN_SHAPES[i % 4]; the sinusoid shapes alternate 'rest' and 'moving' starts
    every 4 tasks, polygons always start at rest.
    """
    return _draw(n, split, GEN_SPLITS, GEN_SPEED_RANGE, GEN_SHAPES, MAX_ACC, slow=False)


def slow_tasks(n: int = 40, split: str = "report") -> list[GenTask]:
    """``n`` seeded tasks of one half of the slow set: :data:`SLOW_SHAPES` in turn at :data:`SLOW_SPEED_RANGE`.

    Every task starts from rest with the speed ramped in; sizes, heights, headings and details are drawn as
    :func:`gen_tasks` draws them, with the seeds :data:`SLOW_SPLITS`, and sizes enlarged to :data:`SLOW_MAX_ACC`.
    """
    return _draw(n, split, SLOW_SPLITS, SLOW_SPEED_RANGE, SLOW_SHAPES, SLOW_MAX_ACC, slow=True)


def _draw(n: int, split: str, seeds: dict[str, int], speeds: tuple[float, float], shapes: tuple[str, ...],
          max_acc: float, slow: bool) -> list[GenTask]:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ConfigError(f"n={n!r} must be an integer ≥ 1")
    if split not in seeds:
        raise ConfigError(f"split={split!r} unknown; allowed: {tuple(seeds)}")
    rng = np.random.default_rng(seeds[split])
    out = []
    for i in range(int(n)):
        shape = shapes[i % len(shapes)]
        start = "rest" if shape == "polygon" or slow else GEN_STARTS[(i // len(GEN_SHAPES)) % 2]
        speed, height = rng.uniform(*speeds), rng.uniform(*GEN_HEIGHT_RANGE)
        size, heading = rng.uniform(*GEN_SIZE_RANGE), rng.uniform(-np.pi, np.pi)
        detail = {"circle": 0.0, "helix": rng.uniform(0.2, 0.5) * (1 if height < 1.0 else -1),
                  "lissajous": rng.uniform(0.1, 0.4), "polygon": float(rng.integers(3, 7))}[shape]
        if shape == "helix" and height + detail < GEN_HEIGHT_RANGE[0]:
            detail = -detail
        for _ in range(8):  # enlarge until the peak acceleration fits (acc ∝ 1/size at a given speed)
            a = _peak_acc(_build(shape, start, speed, height, size, heading, detail))
            if a <= max_acc * 1.001:
                break
            size *= a / max_acc
        out.append(GenTask(shape, start, float(speed), float(height), float(size), float(heading), float(detail),
                           split))
    return out
