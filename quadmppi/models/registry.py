"""Every dynamics model by name: one registry entry each (the names of every file and table).

``analytical`` and ``oracle`` are built from the physics; the learned models come from a
checkpoint (see :mod:`quadmppi.learning.checkpoints`). ``none`` marks the PID rows of Table 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from quadmppi.core.constants import PYBULLET_DEFAULT_DAMPING
from quadmppi.core.errors import ConfigError
from quadmppi.models.analytical import AnalyticalModel
from quadmppi.models.learned import LEARNED_MODELS
from quadmppi.sim.effects import Effects, RandomEffects
from quadmppi.sim.physics import Physics, get_physics

NO_MODEL = "none"
"""The model name of rows without a dynamics model (the PID)."""


@dataclass(frozen=True)
class ModelSpec:
    """One named dynamics model."""

    name: str
    """The name used in file names and tables."""
    learned: bool
    """True: trained by notebook 02 and loaded from ``models/<physics>-<name>.pt``."""
    oracle: bool = False
    """True: the exact model of a physics (only where the physics declares its oracle effects)."""
    description: str = ""
    """One line for the report."""

    def available_for(self, physics: str | Physics) -> bool:
        """Whether this model has a row for ``physics``."""
        return not self.oracle or get_physics(physics).has_oracle


MODELS: dict[str, ModelSpec] = {
    s.name: s
    for s in (
        ModelSpec("analytical", learned=False, description="the explicit physics in torch (nominal CF2X)"),
        *(ModelSpec(k, learned=True, description=f"learned ({k})") for k in LEARNED_MODELS),
        ModelSpec("oracle", learned=False, oracle=True, description="analytical + the world's true extra effects"),
    )
}
"""Every model by name."""
MODEL_NAMES: tuple[str, ...] = tuple(MODELS)
"""The allowed model names (without 'none')."""
LEARNED_NAMES: tuple[str, ...] = tuple(n for n, s in MODELS.items() if s.learned)
"""The models trained from data."""


def get_model_spec(name: str) -> ModelSpec:
    """The registry entry of a model name; unknown names raise ConfigError listing the allowed ones."""
    if not isinstance(name, str) or name not in MODELS:
        raise ConfigError(f"model={name!r} is unknown; allowed: {MODEL_NAMES}")
    return MODELS[name]


def models_for(physics: str | Physics, learned: tuple[str, ...] = LEARNED_NAMES) -> list[str]:
    """The MPPI model rows of a physics, in table order: analytical, the given learned models, oracle."""
    for n in learned:
        if not get_model_spec(n).learned:
            raise ConfigError(f"learned={learned!r}: {n!r} is not a learned model; allowed: {LEARNED_NAMES}")
    return [n for n, s in MODELS.items() if (not s.learned or n in learned) and s.available_for(physics)]


def physical_model(name: str, physics: str | Physics, device: str | torch.device = "cpu") -> AnalyticalModel:
    """A model that needs no training: 'analytical', or the 'oracle' of ``physics``.

    The oracle of a randomised family (``RandomEffects``) is an unbound ``models.history.DroneBatchOracle``:
    ``runner.evaluate`` binds it to the drones it flies (``DynamicsModel.for_drones``).
    """
    spec, ph = get_model_spec(name), get_physics(physics)
    if spec.learned:
        raise ConfigError(f"model={name!r} is learned; load it from its checkpoint")
    if not spec.available_for(ph):
        raise ConfigError(f"model={name!r} has no definition for physics={ph.name!r}; "
                          f"physics with an oracle: {_oracle_physics()}")
    aero = tuple(e for e in ph.oracle_effects or () if e != "damping")
    damping = PYBULLET_DEFAULT_DAMPING if "damping" in (ph.oracle_effects or ()) else None
    if spec.oracle and isinstance(ph.effects, RandomEffects):  # drones that differ: each row carries its own
        from quadmppi.models.history import DroneBatchOracle

        return DroneBatchOracle(None, aero=aero, damping=damping, battery=ph.effects.battery, device=device)
    if spec.oracle and isinstance(ph.effects, Effects):  # a realistic drone: motors, latency, battery, wind
        from quadmppi.models.history import exact_model

        return exact_model(ph.effects, aero=aero, damping=damping, device=device)
    if spec.oracle:
        return AnalyticalModel(ph.params, effects=ph.oracle_effects, device=device, name="oracle")
    return AnalyticalModel(ph.params, device=device)  # the drone as its physics entry gives it (None: the CF2X)


def _oracle_physics() -> list[str]:
    from quadmppi.sim.physics import PHYSICS

    return [n for n, p in PHYSICS.items() if p.has_oracle]
