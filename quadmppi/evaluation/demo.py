"""The flights shown by notebook 00: open-loop hover and a PID position step in both backends."""

from __future__ import annotations

import numpy as np

from quadmppi.control.pid import PIDController
from quadmppi.core.params import CTRL_HZ
from quadmppi.core.state import DroneState
from quadmppi.sim import make_sim
from quadmppi.sim.rollout import fly

BACKENDS = {
    "explicit": ("explicit", {}),
    "pybullet (damping 0)": ("pybullet", {"damping": 0.0}),
    "pybullet (damping 0.04)": ("pybullet", {}),
}


def hover_and_step(duration_s: float = 4.0, step_m=(0.5, 0.0, 0.3), start=(0.0, 0.0, 1.0)) -> dict[str, dict]:
    """For each backend: an open-loop hover at HOVER_RPM and a PID step to start + step_m (m)."""
    n = int(round(duration_s * CTRL_HZ))
    start = np.asarray(start, dtype=float)
    target = start + np.asarray(step_m, dtype=float)
    out = {}
    for name, (physics, kw) in BACKENDS.items():
        sim = make_sim(physics, 1, **kw)
        hover_rpm = np.full((1, 4), sim.params.hover_rpm)
        hover = fly(sim, DroneState.hover(start[None]), lambda k, s, u=hover_rpm: u, n)
        pid = PIDController(1, sim.params)
        step = fly(sim, DroneState.hover(start[None]), lambda k, s, c=pid: c.compute(s, target), n)
        sim.close()
        out[name] = {"hover": hover, "step": step, "step_target": target}
    return out
