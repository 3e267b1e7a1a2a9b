"""Random task families shared by the dataset and the evaluation: lines and figure-8s."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from quadmppi.core.errors import ConfigError
from quadmppi.core.validation import check_fields
from quadmppi.tasks.trajectories import Figure8, Line, Trajectory, TrajectorySample

TASK_KINDS = ("line", "figure8")

SPEED_RANGE: tuple[float, float] = (0.5, 1.5)
"""Mean path speeds of the random tasks, uniform in this range (m/s)."""
HEIGHT_RANGE: tuple[float, float] = (0.5, 1.5)
"""Start heights of normal tasks (m)."""
LOW_HEIGHT_RANGE: tuple[float, float] = (0.05, 0.3)
"""Start heights of low-altitude tasks (m), in ground effect; below ``core.constants.LOW_ALTITUDE_M``."""
LINE_LENGTH_RANGE: tuple[float, float] = (1.0, 3.0)
"""Lengths of the line tasks (m)."""
FIGURE8_SCALE_RANGE: tuple[float, float] = (0.5, 1.5)
"""Half-widths of the figure-8 tasks (m)."""
FIGURE8_LAPS: tuple[float, ...] = (1.0, 1.5)
"""Laps a figure-8 task flies, drawn uniformly from these."""


@dataclass(frozen=True)
class TaskSpec:
    """Parameters of one random task (what the dataset stores with every row)."""

    kind: str
    """'line' or 'figure8'."""
    speed: float
    """Mean path speed (m/s)."""
    height: float
    """Flight height of the task's start point (m)."""
    scale: float
    """Figure-8 half-width, or line length (m)."""
    heading: float
    """Direction of the line / orientation of the figure-8 in the horizontal plane (rad)."""
    laps: float = 1.0
    """Figure-8 laps (figure-8 only)."""

    def __post_init__(self) -> None:
        check_fields(self)
        if self.kind not in TASK_KINDS:
            raise ConfigError(f"TaskSpec.kind={self.kind!r} unknown; allowed: {TASK_KINDS}")

    def trajectory(self, offset: npt.ArrayLike = (0.0, 0.0, 0.0), yaw: float = 0.0) -> Trajectory:
        """The task as a trajectory starting at ``offset`` + (0, 0, height) (m)."""
        start = np.asarray(offset, dtype=float) + [0.0, 0.0, self.height]
        if self.kind == "line":
            goal = start + self.scale * np.array([np.cos(self.heading), np.sin(self.heading), 0.0])
            return Line(start, goal, self.speed, hold=1.0, yaw=yaw)
        return _RotatedFigure8(Figure8(tuple(start), self.scale, self.speed, "xy", yaw=yaw, laps=self.laps),
                               self.heading)


@dataclass(frozen=True)
class _RotatedFigure8:
    """A horizontal figure-8 rotated by ``heading`` about the vertical through its centre."""

    base: Figure8
    heading: float

    @property
    def duration(self) -> float:
        return self.base.duration

    def sample(self, t: npt.ArrayLike) -> TrajectorySample:
        s = self.base.sample(t)
        c, si = np.cos(self.heading), np.sin(self.heading)
        rot = np.array([[c, -si, 0.0], [si, c, 0.0], [0.0, 0.0, 1.0]])
        centre = np.asarray(self.base.center)
        return type(s)((s.pos - centre) @ rot.T + centre, s.vel @ rot.T, s.acc @ rot.T, s.jerk @ rot.T,
                       s.yaw, s.yaw_rate)


def sample_tasks(
    n: int,
    rng: np.random.Generator,
    speed: tuple[float, float] = SPEED_RANGE,
    height: tuple[float, float] = HEIGHT_RANGE,
    low_altitude_fraction: float = 0.0,
    low_height: tuple[float, float] = LOW_HEIGHT_RANGE,
) -> list[TaskSpec]:
    """``n`` random tasks: half lines (LINE_LENGTH_RANGE), half figure-8s (FIGURE8_SCALE_RANGE, FIGURE8_LAPS).

    Speeds (m/s) and heights (m) are uniform in the given ranges.
    """
    if n < 1:
        raise ConfigError(f"n={n} tasks must be ≥ 1")
    if not 0.0 <= low_altitude_fraction <= 1.0:
        raise ConfigError(f"low_altitude_fraction={low_altitude_fraction} must be in [0, 1]")
    for name, (lo, hi) in (("speed", speed), ("height", height), ("low_height", low_height)):
        if not (0 < lo <= hi):
            raise ConfigError(f"{name}=({lo}, {hi}) must satisfy 0 < low ≤ high")
    tasks = []
    for i in range(n):
        kind = TASK_KINDS[i % 2]
        low = rng.uniform() < low_altitude_fraction
        h = rng.uniform(*(low_height if low else height))
        v = rng.uniform(*speed)
        heading = rng.uniform(-np.pi, np.pi)
        if kind == "line":
            tasks.append(TaskSpec("line", v, h, rng.uniform(*LINE_LENGTH_RANGE), heading))
        else:
            tasks.append(TaskSpec("figure8", v, h, rng.uniform(*FIGURE8_SCALE_RANGE), heading,
                                  laps=float(rng.choice(FIGURE8_LAPS))))
    return tasks
