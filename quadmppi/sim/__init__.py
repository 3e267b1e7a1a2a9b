"""Crazyflie simulators: the paper's explicit physics and a PyBullet rigid-body world."""

from quadmppi.sim.base import Simulator
from quadmppi.sim.effects import (
    Battery,
    DrydenGust,
    Effects,
    EstimateNoise,
    Latency,
    MotorLag,
    ParamSpread,
    RandomEffects,
    Wind,
)
from quadmppi.sim.explicit import ExplicitSim
from quadmppi.sim.physics import (
    AERO_EFFECTS,
    BACKENDS,
    PHYSICS,
    PHYSICS_NAMES,
    STAGED_PHYSICS,
    STAGED_PHYSICS_NAMES,
    Physics,
    get_physics,
    register_physics,
)


def make_sim(physics: str | Physics, n_drones: int, **kwargs: object) -> Simulator:
    """Simulator of ``n_drones`` for a registered physics (see :data:`PHYSICS`).

    Keyword arguments go to the backend (``params``, ``damping``, ``seed``, …), which validates them;
    ``aero`` and ``effects`` default to the physics' own.
    """
    spec = get_physics(physics)
    if spec.effects is not None:
        kwargs.setdefault("effects", spec.effects)
    if spec.backend not in BACKENDS:  # a world nobody here wrote (sim/world.py)
        from quadmppi.sim.world import WorldSim

        return WorldSim(n_drones, spec.backend, **kwargs)  # type: ignore[arg-type]
    if spec.params is not None:
        kwargs.setdefault("params", spec.params)
    if spec.backend == "explicit":
        return ExplicitSim(n_drones, **kwargs)
    from quadmppi.sim.pybullet import PyBulletSim

    kwargs.setdefault("aero", spec.aero)
    return PyBulletSim(n_drones, **kwargs)


__all__ = ["AERO_EFFECTS", "PHYSICS", "PHYSICS_NAMES", "STAGED_PHYSICS", "STAGED_PHYSICS_NAMES", "Battery",
           "DrydenGust", "Effects", "EstimateNoise", "ExplicitSim", "Latency", "MotorLag", "ParamSpread", "Physics",
           "RandomEffects", "Simulator", "Wind", "get_physics", "make_sim", "register_physics"]
