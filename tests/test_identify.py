"""The actuator identification recovers the lag and latency of simulated flights, and finds none where there is none."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from quadmppi.core.errors import ConfigError
from quadmppi.data.dataset import DatasetConfig, fly_episode
from quadmppi.learning.identify import identified_model, identify_actuator
from quadmppi.models.analytical import AnalyticalModel
from quadmppi.models.history import MotorLagModel
from quadmppi.sim import Effects, Latency, MotorLag, Physics, physics
from quadmppi.tasks.families import sample_tasks

TAUS = (0.0, 0.03, 0.06, 0.09)
LATENCIES = (0, 2, 3, 5)


def _flights(monkeypatch: pytest.MonkeyPatch, effects: Effects | None, n: int = 2) -> pd.DataFrame:
    monkeypatch.setitem(physics.STAGED_PHYSICS, "lag-test", Physics("lag-test", "explicit", effects=effects))
    tasks = sample_tasks(n, np.random.default_rng(1))
    cfg = DatasetConfig("lag-test", n_episodes=n, n_drones=4)
    return pd.concat([fly_episode(cfg, t, i) for i, t in enumerate(tasks)], ignore_index=True)


def test_it_recovers_a_known_lag_and_latency(monkeypatch: pytest.MonkeyPatch) -> None:
    df = _flights(monkeypatch, Effects(motor=MotorLag(0.06), latency=Latency(3)))
    fit = identify_actuator(df, taus=TAUS, latencies=LATENCIES, max_steps=150)
    assert (fit.tau_s, fit.latency_substeps) == (0.06, 3) and fit.lagged
    assert fit.error < 1e-3 * fit.error_lag_free  # the exact model: only float32 rounding is left
    assert fit.grid[0][:2] == (0.06, 3) and len(fit.grid) == 16 and fit.n_sequences == 8
    model = identified_model(fit)
    assert isinstance(model, MotorLagModel) and model.tau_s == 0.06 and model.latency == 3
    assert model.name == "analytical"


def test_an_ideal_world_keeps_the_plain_analytical_model(monkeypatch: pytest.MonkeyPatch) -> None:
    fit = identify_actuator(_flights(monkeypatch, None), taus=TAUS, latencies=LATENCIES, max_steps=150)
    assert (fit.tau_s, fit.latency_substeps) == (0.0, 0) and not fit.lagged
    assert fit.error == fit.error_lag_free
    model = identified_model(fit)
    assert type(model) is AnalyticalModel and model.name == "analytical"


def test_identification_names_what_is_wrong() -> None:
    with pytest.raises(ConfigError, match="must contain 0"):
        identify_actuator(pd.DataFrame(), taus=(0.05,))
    with pytest.raises(ConfigError, match="lack column"):
        identify_actuator(pd.DataFrame({"episode": [0]}))


def test_get_model_gives_the_analytical_model_its_worlds_actuator(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    from quadmppi.data.dataset import generate_dataset
    from quadmppi.learning.checkpoints import get_model
    from quadmppi.learning.identify import world_actuator

    monkeypatch.setitem(physics.STAGED_PHYSICS, "lag-test",
                        Physics("lag-test", "explicit", effects=Effects(motor=MotorLag(0.06), latency=Latency(3))))
    generate_dataset(DatasetConfig("lag-test", n_episodes=4, n_drones=4), tmp_path, progress=False, workers=1)
    world_actuator.cache_clear()
    model = get_model("lag-test", "analytical", tmp_path / "models", tmp_path)
    assert isinstance(model, MotorLagModel) and model.name == "analytical"
    assert (model.tau_s, model.latency) == (0.06, 3)
    # without its dataset the analytical model is the nominal one
    assert type(get_model("explicit", "analytical", tmp_path / "models", tmp_path / "none")) is AnalyticalModel
    world_actuator.cache_clear()
