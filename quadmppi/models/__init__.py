"""Dynamics models: analytical (explicit physics), aero oracle, and learned MLPs."""

from quadmppi.models.analytical import AnalyticalModel, oracle
from quadmppi.models.base import MODEL_NAMES, DynamicsModel

__all__ = ["MODEL_NAMES", "AnalyticalModel", "DynamicsModel", "oracle"]
