"""The named worlds ("physics") of every file name and table: one registry entry each.

A :class:`Physics` says which backend simulates it, which aerodynamic extras and realistic effects
are on, whether its tasks are flown near the ground, and which extra effects its exact ("oracle")
model needs. Adding a physics is one entry in :data:`PHYSICS`; the Makefile, the notebooks and the
evaluation read it. Worlds not yet in the pipeline (no datasets, models or Table 1 rows) go into
:data:`STAGED_PHYSICS`: :func:`get_physics`, ``make_sim`` and the Gymnasium env accept them, the
pipeline's :data:`PHYSICS_NAMES` and the Makefile do not list them. This module holds data only: the
simulator layer knows nothing of models.
"""

from __future__ import annotations

from dataclasses import dataclass

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import QuadParams
from quadmppi.sim.crazyflow import crazyflow_params
from quadmppi.sim.effects import MOTOR_TAU_S, Effects, MotorLag, RandomEffects
from quadmppi.sim.nanobench import nanobench_effects
from quadmppi.sim.world import WORLD_BACKENDS

BACKENDS = ("explicit", "pybullet")
"""Our simulator backends: the paper's explicit physics (numpy) and the PyBullet rigid-body world. A physics may also
name a world backend of ``quadmppi.sim.world.WORLD_BACKENDS`` (a simulator nobody here wrote, e.g. 'crazyflow')."""
AERO_EFFECTS = ("ground_effect", "drag", "downwash")
"""Aerodynamic extras the PyBullet backend can switch on."""
LOW_ALTITUDE_DATA_FRACTION = 0.5
"""Fraction of dataset episodes flown at 5–30 cm for a low-altitude physics (the rest at 0.5–1.5 m)."""


@dataclass(frozen=True)
class Physics:
    """One named world."""

    name: str
    """The name used in file names, tables and parameters (e.g. 'pybullet-aero')."""
    backend: str
    """Simulator backend, one of :data:`BACKENDS` or a registered world backend (``sim.world.WORLD_BACKENDS``)."""
    aero: tuple[str, ...] = ()
    """Aerodynamic extras switched on, a subset of :data:`AERO_EFFECTS` (PyBullet backend only)."""
    low_altitude: bool = False
    """True: evaluation tasks are flown at 5–30 cm and half of the dataset's episodes too."""
    oracle_effects: tuple[str, ...] | None = None
    """Effects the analytical model adds to become this world's exact model (None: no oracle row)."""
    description: str = ""
    """One line for the report."""
    effects: Effects | RandomEffects | None = None
    """Realistic effects of the simulated drones (``quadmppi.sim.effects``): one Effects for every drone, a
    RandomEffects family drawn per episode and drone, or None (the ideal rigid body)."""
    pid_inner_hz: float | None = None
    """Rate of the PID's attitude loop (Hz): None, the paper's 48 Hz cascade; 240, the physics rate, as the
    Crazyflie's firmware runs it (a lagged, late motor defeats a 48 Hz attitude loop)."""
    params: QuadParams | None = None
    """The drone as the controllers and the analytical model know it (None: the project's CF2X); a world backend's
    entry gives its world's ``params``."""
    motor_dynamics: bool = False
    """True where the world's motors have dynamics (lag) that no entry in ``effects`` describes, as an external
    simulator's may: the residual network then gets a history (``learning.training.recipe``)."""

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS and self.backend not in WORLD_BACKENDS:
            raise ConfigError(f"Physics {self.name!r}: backend={self.backend!r} unknown; allowed: {BACKENDS} or a "
                              f"registered world backend {tuple(WORLD_BACKENDS)}")
        if self.params is not None and not isinstance(self.params, QuadParams):
            raise ConfigError(f"Physics {self.name!r}: params={self.params!r:.80} must be a QuadParams or None")
        bad = [a for a in self.aero if a not in AERO_EFFECTS]
        if bad:
            raise ConfigError(f"Physics {self.name!r}: aero effect(s) {bad} unknown; allowed: {AERO_EFFECTS}")
        if self.aero and self.backend != "pybullet":
            raise ConfigError(f"Physics {self.name!r}: aero effects need the 'pybullet' backend")
        hz = self.pid_inner_hz
        if hz is not None and (isinstance(hz, bool) or not isinstance(hz, (int, float)) or not 48.0 <= hz <= 240.0):
            raise ConfigError(f"Physics {self.name!r}: pid_inner_hz={hz!r} must be None or a rate in [48, 240] Hz "
                              "(the control rate up to the physics rate)")
        if self.effects is not None and not isinstance(self.effects, Effects | RandomEffects):
            raise ConfigError(f"Physics {self.name!r}: effects={self.effects!r:.80} must be an Effects, a "
                              "RandomEffects or None")

    @property
    def has_oracle(self) -> bool:
        """Whether Table 1 gets an 'oracle' row (the exact model of this world)."""
        return self.oracle_effects is not None

    @property
    def dataset_low_altitude_fraction(self) -> float:
        """Fraction of the dataset's episodes flown at low altitude."""
        return LOW_ALTITUDE_DATA_FRACTION if self.low_altitude else 0.0


PHYSICS: dict[str, Physics] = {
    p.name: p
    for p in (
        Physics("explicit", "explicit", description="the paper's explicit physics: thrust, gravity, torques, ω×Jω"),
        Physics("pybullet", "pybullet", description="PyBullet rigid body with its default damping"),
        Physics("pybullet-aero", "pybullet", aero=("ground_effect", "drag"), low_altitude=True,
                oracle_effects=("ground_effect", "drag", "damping"),
                description="PyBullet with drag and ground effect, flown at 5–30 cm"),
        Physics("realistic", "pybullet", aero=("ground_effect", "drag"), effects=Effects.realistic(),
                oracle_effects=("ground_effect", "drag", "damping"), pid_inner_hz=240.0,
                description="PyBullet with drag and ground effect, motor lag, latency, battery sag, wind and "
                            "estimate noise"),
        Physics("realistic-random", "pybullet", aero=("ground_effect", "drag"),
                effects=RandomEffects(), pid_inner_hz=240.0, oracle_effects=("ground_effect", "drag", "damping"),
                description="realistic, each drone drawing its motor lag, latency, mass, inertia, kf and wind"),
    )
}
"""Every physics of the pipeline by name (the Makefile greps these entries' ``Physics("name"`` lines)."""
PHYSICS_NAMES: tuple[str, ...] = tuple(PHYSICS)
"""The pipeline's physics names, in table order (datasets, trainings and Table 1 rows for each)."""

# Staged worlds: simulated, not yet in the default pipeline. Written ``Physics(name=...)`` so that the Makefile's
# grep (`^ +Physics."name"`) skips them (`make report STAGED=1` adds them to every stage); tests/test_registry.py
# checks that `make names` = PHYSICS_NAMES. Move an entry up into PHYSICS (as ``Physics("name", ...)``) when its
# stages fit the build.
STAGED_PHYSICS: dict[str, Physics] = {
    p.name: p
    for p in (
        Physics(name="pybullet-lag", backend="pybullet", effects=Effects(motor=MotorLag(MOTOR_TAU_S)),
                pid_inner_hz=240.0, description="PyBullet with the Crazyflie's 72 ms first-order motor lag alone"),
        Physics(name="nanobench", backend="pybullet", aero=("drag",), effects=nanobench_effects(), pid_inner_hz=240.0,
                description="a Crazyflie 2.1 calibrated on real NanoBench flights (quadmppi.sim.nanobench): thrust and "
                            "battery sag, voltage exponent, drag, motor lag, gyro noise and estimate delay"),
        Physics(name="crazyflow", backend="crazyflow", params=crazyflow_params(), pid_inner_hz=240.0,
                motor_dynamics=True,
                description="crazyflow's first-principles Crazyflie (JAX): rotor dynamics (≈ 0.1 s), drag, its own "
                            "parameters (quadmppi.sim.crazyflow; pip install -e '.[crazyflow]')"),
    )
}
"""Physics simulated but not yet in the default pipeline, by name."""
STAGED_PHYSICS_NAMES: tuple[str, ...] = tuple(STAGED_PHYSICS)
"""The staged physics names."""


def register_physics(physics: Physics) -> None:
    """Add a physics (e.g. of a world plug-in) to :data:`STAGED_PHYSICS`.

    ``make_sim``, ``evaluate``, the dataset and training then take its name; the pipeline's stages list it (with
    ``STAGED=1``) only where its entry is written in this file.
    """
    if not isinstance(physics, Physics):
        raise ConfigError(f"physics={physics!r:.80} must be a Physics")
    if physics.name in PHYSICS or physics.name in STAGED_PHYSICS:
        raise ConfigError(f"physics {physics.name!r} is already registered")
    STAGED_PHYSICS[physics.name] = physics


def get_physics(name: str | Physics) -> Physics:
    """The registry entry of a physics name (pipeline or staged); unknown names raise ConfigError listing both."""
    if isinstance(name, Physics):
        return name
    if isinstance(name, str) and name in PHYSICS:
        return PHYSICS[name]
    if isinstance(name, str) and name in STAGED_PHYSICS:
        return STAGED_PHYSICS[name]
    raise ConfigError(f"physics={name!r} is unknown; allowed: {PHYSICS_NAMES}; staged (simulator and env "
                      f"only, not in the pipeline): {STAGED_PHYSICS_NAMES}")
