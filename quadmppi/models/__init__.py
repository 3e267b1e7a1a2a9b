"""Dynamics models: analytical (explicit physics), aero oracle, and learned MLPs; the registry of names."""

from quadmppi.models.analytical import AnalyticalModel, oracle
from quadmppi.models.base import DynamicsModel
from quadmppi.models.registry import LEARNED_NAMES, MODEL_NAMES, MODELS, NO_MODEL, ModelSpec, get_model_spec, models_for

__all__ = ["LEARNED_NAMES", "MODELS", "MODEL_NAMES", "NO_MODEL", "AnalyticalModel", "DynamicsModel", "ModelSpec",
           "get_model_spec", "models_for", "oracle"]
