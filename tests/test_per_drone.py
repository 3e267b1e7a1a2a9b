"""The per-drone oracle of a randomised family (quadmppi/evaluation/per_drone.py)."""

import numpy as np
import pandas as pd
import pytest

from quadmppi.control.quad import OURS
from quadmppi.core.constants import PYBULLET_DEFAULT_DAMPING
from quadmppi.core.errors import ConfigError
from quadmppi.evaluation.per_drone import drone_oracle, evaluate_each_drone, has_drone_oracles
from quadmppi.evaluation.runner import eval_tasks, evaluate
from quadmppi.models.history import MotorLagModel
from quadmppi.sim import make_sim

PH = "realistic-random"


@pytest.fixture(scope="module")
def batch():
    """The drones of a 4-episode evaluation of the family (its first reset) and three of its trajectories."""
    from quadmppi.core.state import DroneState

    sim = make_sim(PH, 4)
    sim.reset(DroneState.hover(np.tile([0.0, 0.0, 1.0], (4, 1))))
    out = sim.drone_effects, sim.drone_params, sim.hover_rpm
    sim.close()
    return (*out, [t.trajectory() for t in eval_tasks(3)])


def test_a_drones_oracle_is_the_exact_model_of_that_drone(batch):
    effects, params, hover, _ = batch
    for i in (0, 3):
        m = drone_oracle(PH, i)
        e = effects[i]
        assert isinstance(m, MotorLagModel) and m.name == "oracle"
        assert m.tau_s == e.motor.tau_s and m.latency == e.latency.substeps and m.battery == e.battery
        assert m.params == params[i] and m.params.hover_rpm == pytest.approx(hover[i], rel=1e-12)
        assert m.wind == e.wind.steady and m.effects == ("ground_effect", "drag", "damping")
        assert m.damping == PYBULLET_DEFAULT_DAMPING
    a, b = drone_oracle(PH, 0), drone_oracle(PH, 1)
    assert a.params != b.params and a.tau_s != b.tau_s  # each drone its own
    assert has_drone_oracles(PH) and not has_drone_oracles("realistic") and not has_drone_oracles("pybullet")


@pytest.mark.parametrize(("physics", "drone", "match"), [
    ("realistic", 0, "does not draw its drones"), ("pybullet-aero", 0, "does not draw its drones"),
    (PH, -1, r"drone=-1 must be an integer ≥ 0"), (PH, True, "drone=True"), (PH, 1.0, "drone=1.0"),
    ("nope", 0, "physics='nope' is unknown")])
def test_drone_oracle_names_bad_input(physics, drone, match):
    with pytest.raises(ConfigError, match=match):
        drone_oracle(physics, drone)


def test_an_episode_flown_alone_is_its_episode_of_the_batch(batch):
    """What makes the per-drone rows pair with the batched ones: episode i alone on ``drone_ids=[i]`` flies as
    episode i of a batched evaluation (the PID, which treats each drone on its own), to rounding."""
    trajs = batch[3]
    together = evaluate(PH, "pid", trajs, progress=False, max_duration_s=1.0).episodes
    for i in range(3):
        alone = evaluate(PH, "pid", [trajs[i]], progress=False, max_duration_s=1.0, drone_ids=[i]).episodes
        for c in ("pos_err", "rot_err", "du_mean", "tilt_max"):
            assert alone[c].iloc[0] == pytest.approx(together[c].iloc[i], rel=1e-9, abs=1e-12)
    other = evaluate(PH, "pid", [trajs[0]], progress=False, max_duration_s=1.0, drone_ids=[2]).episodes
    assert abs(other.pos_err.iloc[0] - together.pos_err.iloc[0]) > 1e-6  # another drone flies otherwise


def test_each_drone_flies_with_its_own_oracle(batch):
    trajs = batch[3][:2]
    df, wall = evaluate_each_drone(PH, trajs, OURS, progress=False, max_duration_s=0.25)
    assert list(df.episode) == [0, 1] and wall > 0 and not df.crashed.any()
    assert np.isfinite(df[["pos_err", "rot_err", "ms_per_step"]].to_numpy()).all()
    # episode 1 is drone 1 with drone 1's model: what one evaluation with both gives
    one = evaluate(PH, "mppi", [trajs[1]], model=drone_oracle(PH, 1), mppi_cfg=OURS, progress=False,
                   max_duration_s=0.25, drone_ids=[1]).episodes
    cols = ["pos_err", "rot_err", "du_mean", "crashed"]
    pd.testing.assert_frame_equal(df[cols].iloc[1:].reset_index(drop=True), one[cols])
    forked, _ = evaluate_each_drone(PH, trajs, OURS, progress=False, max_duration_s=0.25, executor="processes")
    pd.testing.assert_frame_equal(forked[cols], df[cols])  # the same numbers in forked workers
    with pytest.raises(ConfigError, match="trajectories is empty"):
        evaluate_each_drone(PH, [], OURS)


def test_the_oracle_of_another_simulator_seed_is_that_seeds_drone(batch):
    """``sim_seed``: drone i of an evaluation flown with that seed; ``episodes``: a subset flown, in that order."""
    sim = make_sim(PH, 1, drone_ids=[1], seed=1)
    try:
        e = sim.drone_effects[0]
    finally:
        sim.close()
    m = drone_oracle(PH, 1, sim_seed=1)
    assert m.tau_s == e.motor.tau_s and m.latency == e.latency.substeps and m.wind == e.wind.steady
    assert m.tau_s != drone_oracle(PH, 1).tau_s  # another seed, another drone
    trajs = batch[3]
    df, _ = evaluate_each_drone(PH, trajs, OURS, progress=False, max_duration_s=0.25, sim_seed=1, episodes=[2, 1])
    assert list(df.episode) == [2, 1]
    one = evaluate(PH, "mppi", [trajs[1]], model=m, mppi_cfg=OURS, progress=False, max_duration_s=0.25,
                   drone_ids=[1], sim_seed=1).episodes
    cols = ["pos_err", "rot_err", "du_mean", "crashed"]
    pd.testing.assert_frame_equal(df[cols].iloc[1:].reset_index(drop=True), one[cols])
    for bad in ([], [3], [1, 1], [True], [-1]):
        with pytest.raises(ConfigError, match=r"episodes=.* must be distinct indices in \[0, 3\)"):
            evaluate_each_drone(PH, trajs, OURS, episodes=bad)
