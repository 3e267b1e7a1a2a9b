"""The flights shown by notebook 00: open-loop hover and a PID position step in both backends."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pandas as pd

from quadmppi.control.pid import PIDController
from quadmppi.core.params import CTRL_HZ
from quadmppi.core.state import DroneState
from quadmppi.sim import make_sim
from quadmppi.sim.rollout import fly
from quadmppi.tasks.trajectories import Line, stack_samples

BACKENDS = {
    "explicit": ("explicit", {}),
    "pybullet (damping 0)": ("pybullet", {"damping": 0.0}),
    "pybullet (damping 0.04)": ("pybullet", {}),
}


STEP_SPEED = 0.5
"""Mean speed of the step's reference (m/s): the PID follows a rest-to-rest line to the target.

A raw setpoint jump of 0.58 m saturates the PID's attitude command and flips the drone (measured:
crashed in all three backends); the evaluation's tasks, too, start from a smooth reference."""


def hover_and_step(duration_s: float = 4.0, step_m: npt.ArrayLike = (0.5, 0.0, 0.3),
                   start: npt.ArrayLike = (0.0, 0.0, 1.0)) -> dict[str, dict]:
    """For each backend: an open-loop hover at HOVER_RPM and a PID move from ``start`` to start + step_m (m).

    The move follows a rest-to-rest line at :data:`STEP_SPEED` (feed-forward velocity and
    acceleration included).
    """
    n = int(round(duration_s * CTRL_HZ))
    start = np.asarray(start, dtype=float)
    target = start + np.asarray(step_m, dtype=float)
    ref = stack_samples([Line(start, target, STEP_SPEED, hold=0.0)], np.arange(n + 1) / CTRL_HZ)
    out = {}
    for name, (physics, kw) in BACKENDS.items():
        sim = make_sim(physics, 1, **kw)
        try:
            hover_rpm = np.full((1, 4), sim.params.hover_rpm)
            hover = fly(sim, DroneState.hover(start[None]), lambda k, s, u=hover_rpm: u, n)
            pid = PIDController(1, sim.params)
            step = fly(sim, DroneState.hover(start[None]),
                       lambda k, s, c=pid: c.compute(s, ref.pos[k], ref.vel[k], ref.acc[k], ref.yaw[k]), n)
        finally:
            sim.close()
        out[name] = {"hover": hover, "step": step, "step_target": target}
    return out


def summary(flights: dict[str, dict]) -> pd.DataFrame:
    """Per backend of :func:`hover_and_step`: the hover's drift and the step's final error.

    The hover's largest drift from its start (any axis) and the step's final position error (mm).
    """
    rows = {}
    for name, f in flights.items():
        hover, step = f["hover"].pos[:, 0], f["step"].pos[-1, 0]
        rows[name] = {"hover drift (mm)": 1e3 * float(np.abs(hover - hover[0]).max()),
                      "step final error (mm)": 1e3 * float(np.linalg.norm(step - f["step_target"]))}
    return pd.DataFrame.from_dict(rows, orient="index", columns=["hover drift (mm)", "step final error (mm)"])
