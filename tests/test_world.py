"""A world plug-in runs the whole pipeline: our own explicit physics, written as a World, flies bit for bit."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from quadmppi.control.quad import EXTENDED_MPPI
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import cf2x
from quadmppi.data.dataset import DatasetConfig, fly_episode
from quadmppi.evaluation.runner import eval_tasks, evaluate
from quadmppi.models.analytical import AnalyticalModel
from quadmppi.sim import ExplicitSim, Physics, make_sim, physics
from quadmppi.sim import world as world_mod
from quadmppi.sim.world import World, WorldSim
from quadmppi.tasks.families import sample_tasks


class ExplicitWorld:
    """The explicit physics behind the World protocol, as a user would wrap a simulator of their own."""

    integration_hz = 240.0

    def __init__(self, n_drones: int, seed: int) -> None:
        self._sim = ExplicitSim(n_drones, seed=seed)
        self.params = self._sim.params

    def set_state(self, x: np.ndarray, motor_rpm: np.ndarray | None) -> None:
        self._sim._set_state(x)

    def get_state(self) -> np.ndarray:
        return self._sim._get_state()

    def step(self, rpm: np.ndarray, dt: float) -> None:
        assert dt == self._sim.dt
        self._sim._physics_step(rpm)

    def close(self) -> None:
        pass


@pytest.fixture
def plugged(monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setitem(world_mod.WORLD_BACKENDS, "explicit-world", ExplicitWorld)
    monkeypatch.setitem(physics.STAGED_PHYSICS, "explicit-as-world", Physics("explicit-as-world", "explicit-world"))
    return "explicit-as-world"


def test_a_plugged_world_is_a_simulator(plugged: str) -> None:
    sim = make_sim(plugged, 2)
    assert isinstance(sim, WorldSim) and isinstance(sim.world, World) and sim.params == cf2x()


@pytest.mark.parametrize("controller", ["pid", "mppi"])
def test_evaluate_flies_a_plugged_world_as_its_own_backend(plugged: str, controller: str) -> None:
    trajectories = [t.trajectory() for t in eval_tasks(3)]
    kw = {"model": AnalyticalModel(), "mppi_cfg": replace(EXTENDED_MPPI, K=64)} if controller == "mppi" else {}
    ours = evaluate("explicit", controller, trajectories, progress=False, max_duration_s=2.0, **kw)
    plug = evaluate(plugged, controller, trajectories, progress=False, max_duration_s=2.0, **kw)
    assert np.array_equal(ours.flight.states, plug.flight.states)
    cols = ["pos_err", "rot_err", "du_mean", "crashed"]
    assert ours.episodes[cols].equals(plug.episodes[cols])


def test_the_dataset_flies_a_plugged_world_as_its_own_backend(plugged: str) -> None:
    task = sample_tasks(1, np.random.default_rng(0))[0]
    ours = fly_episode(DatasetConfig("explicit", n_episodes=1, n_drones=3), task, 0)
    plug = fly_episode(DatasetConfig(plugged, n_episodes=1, n_drones=3), task, 0)
    assert ours.equals(plug)


def test_a_crash_in_a_plugged_world_freezes_that_drone(plugged: str) -> None:
    from quadmppi.core.state import DroneState

    sim = make_sim(plugged, 2)
    sim.reset(DroneState.hover(np.array([[0.0, 0.0, 0.2], [0.0, 0.0, 1.0]])))
    for _ in range(48):
        state = sim.step(np.array([[0.0] * 4, [sim.params.hover_rpm] * 4]))  # drone 0 falls
    assert state.crashed.tolist() == [True, False]
    assert np.array_equal(state.as_array()[0], sim.world.get_state()[0])  # frozen where it crashed


def test_a_world_is_checked(plugged: str, monkeypatch: pytest.MonkeyPatch) -> None:
    class Short(ExplicitWorld):
        def get_state(self) -> np.ndarray:
            return super().get_state()[:, :12]

    monkeypatch.setitem(world_mod.WORLD_BACKENDS, "short", Short)
    from quadmppi.core.state import DroneState

    with pytest.raises(ConfigError, match=r"states of shape \(2, 12\)"):
        WorldSim(2, "short").reset(DroneState.hover(np.zeros((2, 3)) + 1.0))
    with pytest.raises(ConfigError, match="differ from the world's own"):
        WorldSim(1, "explicit-world", params=replace(cf2x(), mass=0.03))
    with pytest.raises(ConfigError, match="backend='nope' unknown"):
        Physics("x", "nope")
