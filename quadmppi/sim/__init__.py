"""Crazyflie simulators: the paper's explicit physics and a PyBullet rigid-body world."""

from quadmppi.core.errors import ConfigError
from quadmppi.sim.base import AERO_EFFECTS, PHYSICS_MODES, Simulator
from quadmppi.sim.explicit import ExplicitSim


def make_sim(physics: str, n_drones: int, **kwargs) -> Simulator:
    """Simulator for a physics name: 'explicit', 'pybullet' or 'pybullet-aero' (drag + ground effect)."""
    if physics == "explicit":
        return ExplicitSim(n_drones, **kwargs)
    if physics in ("pybullet", "pybullet-aero"):
        from quadmppi.sim.pybullet import PyBulletSim

        if physics == "pybullet-aero":
            kwargs.setdefault("aero", ("ground_effect", "drag"))
        return PyBulletSim(n_drones, **kwargs)
    raise ConfigError(f"physics={physics!r} is unknown; allowed: {PHYSICS_MODES}")


__all__ = ["AERO_EFFECTS", "PHYSICS_MODES", "ExplicitSim", "Simulator", "make_sim"]
