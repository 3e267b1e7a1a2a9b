"""Simulators nobody here wrote, plugged in: the :class:`World` protocol and the registry of world backends.

A world is any simulator of N quadcopters that can be set to a state, stepped with motor commands and read
back. :class:`WorldSim` wraps one into quadmppi's :class:`~quadmppi.sim.base.Simulator` (crash flags and
freezing, RPM checks, the PID's inner loop, the optional realistic effects), so that everything that takes a
physics name — ``make_sim``, ``evaluate`` and Table 1, the dataset, training and the prediction error — flies it.

To plug one in::

    register_world("mysim", "mypackage.adapter:MyWorld")     # or the class itself
    register_physics(Physics("mysim", backend="mysim", params=MyWorld.drone_params()))

``make_sim("mysim", n)`` then builds ``MyWorld(n, seed)``. The shipped adapter is
:class:`quadmppi.sim.crazyflow.CrazyflowWorld` (``pip install .[crazyflow]``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import QuadParams
from quadmppi.core.state import STATE_DIM
from quadmppi.sim.base import Simulator
from quadmppi.sim.effects import EffectsSpec


@runtime_checkable
class World(Protocol):
    """An external simulator of N drones, driven at quadmppi's physics rate (240 Hz).

    States are flat (N, 13) arrays [pos (m, world), quat (x, y, z, w) body→world, vel (m/s, world),
    ang_vel (rad/s, **body**)]; commands are motor speeds (N, 4) in RPM in the Crazyflie's motor order
    0 (+x, −y), 1 (−x, −y), 2 (−x, +y), 3 (+x, +y) with spin signs ``params.yaw_signs``. The world holds whatever
    else it simulates (motor speeds, drag, its own integrator and rate).
    """

    params: QuadParams
    """Its drone in quadmppi's units (``QuadParams.from_si``): what the PID and the analytical model are told."""
    integration_hz: float
    """The rate (Hz) it integrates at internally (a multiple of 240 where it steps in whole substeps)."""

    def set_state(self, x: np.ndarray, motor_rpm: np.ndarray | None) -> None:
        """Place the drones at flat states x (N, 13); with ``motor_rpm`` (N, 4) its motors spin at those speeds."""
        ...

    def get_state(self) -> np.ndarray:
        """The drones' flat states (N, 13), a fresh float64 array."""
        ...

    def step(self, rpm: np.ndarray, dt: float) -> None:
        """Advance dt seconds with the motors commanded to ``rpm`` (N, 4) (RPM) throughout."""
        ...

    def close(self) -> None:
        """Release what it holds."""
        ...


WorldFactory = Callable[[int, int], World]
"""factory(n_drones, seed) → World."""

WORLD_BACKENDS: dict[str, str | WorldFactory] = {"crazyflow": "quadmppi.sim.crazyflow:CrazyflowWorld"}
"""World backends by name: a factory, or ``"module:attribute"`` imported when the first world is built."""


def register_world(name: str, factory: str | WorldFactory) -> None:
    """Register a world backend ``name`` (a ``Physics(backend=name)`` then builds it); a taken name raises."""
    from quadmppi.sim.physics import BACKENDS

    if not isinstance(name, str) or not name or name in BACKENDS or name in WORLD_BACKENDS:
        raise ConfigError(f"world backend name={name!r} must be a new non-empty string; taken: "
                          f"{BACKENDS + tuple(WORLD_BACKENDS)}")
    if not (callable(factory) or (isinstance(factory, str) and ":" in factory)):
        raise ConfigError(f"factory={factory!r:.80} must be callable (n_drones, seed) → World or 'module:attribute'")
    WORLD_BACKENDS[name] = factory


def world_factory(name: str) -> WorldFactory:
    """The factory of a registered world backend; a missing optional package is named with its install line."""
    if name not in WORLD_BACKENDS:
        raise ConfigError(f"world backend {name!r} is not registered; registered: {tuple(WORLD_BACKENDS)}")
    factory = WORLD_BACKENDS[name]
    if isinstance(factory, str):
        module, attr = factory.split(":")
        try:
            factory = getattr(importlib.import_module(module), attr)
        except ImportError as exc:
            raise ConfigError(f"world backend {name!r} needs a package that is not installed ({exc}); "
                              f"install it with: pip install -e '.[{name}]'") from exc
    return factory  # type: ignore[return-value]


class WorldSim(Simulator):
    """A :class:`World` as a quadmppi simulator: 240 Hz substeps, crashes, checks, optional effects.

    ``world`` is a built world, or the name of a registered backend (built with ``n_drones`` and ``seed``).
    Its ``params`` are the simulator's; ``params`` given here must equal them.
    """

    def __init__(self, n_drones: int, world: World | str, params: QuadParams | None = None,
                 effects: EffectsSpec = None, seed: int = 0, drone_ids: Sequence[int] | None = None) -> None:
        built = world_factory(world)(int(n_drones), int(seed)) if isinstance(world, str) else world
        if not isinstance(built, World):
            raise ConfigError(f"world={built!r:.80} does not implement the World protocol (params, integration_hz, "
                              "set_state, get_state, step, close)")
        if params is not None and params != built.params:
            raise ConfigError("params differ from the world's own (World.params): a world simulates its own drone")
        self.world = built
        super().__init__(n_drones, built.params, effects, seed, drone_ids)
        self._x = np.zeros((self.n_drones, STATE_DIM))

    def _set_state(self, x: np.ndarray, mask: np.ndarray | None = None) -> None:
        if mask is None:
            self.world.set_state(np.array(x, dtype=float), self._motor)
            return
        now = self.world.get_state()
        now[mask] = x[mask]
        self.world.set_state(now, None)

    def _get_state(self) -> np.ndarray:
        x = np.asarray(self.world.get_state(), dtype=float)
        if x.shape != (self.n_drones, STATE_DIM):
            raise ConfigError(f"the world returned states of shape {x.shape}; expected ({self.n_drones}, {STATE_DIM})")
        return x.copy()

    def _physics_step(self, rpm: np.ndarray) -> None:
        self.world.step(np.asarray(rpm, dtype=float), self.dt)

    def close(self) -> None:
        """Close the world."""
        self.world.close()
