"""The per-drone oracle of a randomised family (reference_per_drone.py: the batched oracle's eager reference)."""

import numpy as np
import pandas as pd
import pytest
import torch
from reference_per_drone import drone_oracle, evaluate_each_drone, has_drone_oracles

from quadmppi.control.quad import EXTENDED_MPPI
from quadmppi.core.constants import PYBULLET_DEFAULT_DAMPING
from quadmppi.core.errors import ConfigError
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
    df, wall = evaluate_each_drone(PH, trajs, EXTENDED_MPPI, progress=False, max_duration_s=0.25)
    assert list(df.episode) == [0, 1] and wall > 0 and not df.crashed.any()
    assert np.isfinite(df[["pos_err", "rot_err", "ms_per_step"]].to_numpy()).all()
    # episode 1 is drone 1 with drone 1's model: what one evaluation with both gives
    one = evaluate(PH, "mppi", [trajs[1]], model=drone_oracle(PH, 1), mppi_cfg=EXTENDED_MPPI, progress=False,
                   max_duration_s=0.25, drone_ids=[1]).episodes
    cols = ["pos_err", "rot_err", "du_mean", "crashed"]
    pd.testing.assert_frame_equal(df[cols].iloc[1:].reset_index(drop=True), one[cols])
    forked, _ = evaluate_each_drone(PH, trajs, EXTENDED_MPPI, progress=False, max_duration_s=0.25, executor="processes")
    pd.testing.assert_frame_equal(forked[cols], df[cols])  # the same numbers in forked workers
    with pytest.raises(ConfigError, match="trajectories is empty"):
        evaluate_each_drone(PH, [], EXTENDED_MPPI)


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
    df, _ = evaluate_each_drone(PH, trajs, EXTENDED_MPPI, progress=False, max_duration_s=0.25, sim_seed=1,
                                episodes=[2, 1])
    assert list(df.episode) == [2, 1]
    one = evaluate(PH, "mppi", [trajs[1]], model=m, mppi_cfg=EXTENDED_MPPI, progress=False, max_duration_s=0.25,
                   drone_ids=[1], sim_seed=1).episodes
    cols = ["pos_err", "rot_err", "du_mean", "crashed"]
    pd.testing.assert_frame_equal(df[cols].iloc[1:].reset_index(drop=True), one[cols])
    for bad in ([], [3], [1, 1], [True], [-1]):
        with pytest.raises(ConfigError, match=r"episodes=.* must be distinct indices in \[0, 3\)"):
            evaluate_each_drone(PH, trajs, EXTENDED_MPPI, episodes=bad)


# -- the batched oracle: every drone's exact model in one (models.history.DroneBatchOracle) -------------------

def _edge_drones():
    """Drones at the edges a batch must cover: no lag, latency 0, 6 and 10 substeps, spread, wind, no battery."""
    from quadmppi.sim.effects import Effects, Latency, MotorLag, ParamSpread, Wind

    return [Effects(MotorLag(0.03), Latency(0), None, ParamSpread(0.85, (1.2, 1.2, 0.8), 1.1, 0.9),
                    Wind((1.5, -0.5, 0))),
            Effects(None, Latency(10), None, ParamSpread(1.15, (0.8, 0.8, 1.0), 0.9, 1.0), None),
            Effects(MotorLag(0.12), Latency(6), None, None, Wind((0.0, 2.0, 0.0), None))]


@pytest.mark.parametrize("which", ["family", "edges"])
def test_the_batched_oracle_steps_each_row_as_that_drones_exact_model(batch, which):
    """Row e of a DroneBatchOracle is drone e's MotorLagModel (exact_model): its start, every step and its held state,
    to float32 rounding; the drone's constants ride unchanged in the state."""
    from quadmppi.models.history import DRONE_FIELDS, DroneBatchOracle, exact_model

    effects = list(batch[0]) if which == "family" else _edge_drones()
    sim_kw = {"aero": ("ground_effect", "drag"), "damping": PYBULLET_DEFAULT_DAMPING}
    m = DroneBatchOracle(effects, **sim_kw)
    each = [exact_model(e, **sim_kw) for e in effects]
    E = len(effects)
    x = torch.zeros(E, 13)
    x[:, 2], x[:, 6] = 1.0, 1.0
    xb = torch.cat([x, m.initial_extra(x)], -1)
    assert m.state_dim == xb.shape[1] == 13 + 12 + (effects[0].battery is not None) + len(DRONE_FIELDS)
    xs = [torch.cat([x[i:i + 1], e.initial_extra(x[i:i + 1])], -1) for i, e in enumerate(each)]
    for i in range(E):
        assert torch.allclose(xb[i, 13:17], xs[i][0, 13:17], rtol=1e-6)  # its own hover speed
    g = torch.Generator().manual_seed(0)
    consts = xb[:, -len(DRONE_FIELDS):].clone()
    for _ in range(12):
        u = 14000 + 4000 * torch.rand(E, 4, generator=g)
        xb = m.step(xb, u)
        xs = [e.step(xi, u[i:i + 1]) for i, (e, xi) in enumerate(zip(each, xs, strict=True))]
        for i in range(E):
            torch.testing.assert_close(xb[i, :17], xs[i][0, :17], rtol=1e-5, atol=1e-5)  # kinematics and motors
    assert torch.equal(xb[:, -len(DRONE_FIELDS):], consts)
    if effects[0].battery is not None:  # the charge drawn, as each drone's
        torch.testing.assert_close(xb[:, 25], torch.cat([xi[:, -1] for xi in xs]), rtol=1e-6, atol=0.0)
    held = m.held_extra(list(xb[:, 13:].unbind(-1)), list(u.unbind(-1)))
    for i, e in enumerate(each):
        want = e.held_extra(list(xs[i][0, 13:].unbind(-1)), list(u[i].unbind(-1)))
        torch.testing.assert_close(torch.stack(held[:4], -1)[i], torch.stack(want[:4]), rtol=1e-6, atol=1e-3)


def test_a_batched_oracle_flies_each_episode_as_its_drones_own_oracle(batch):
    """The registry's oracle of the family, bound by ``evaluate`` to the drones it flies: each episode's metrics are
    those of that drone flown alone with its own exact model (``evaluate_each_drone``), to rounding."""
    from quadmppi.models.registry import physical_model

    trajs = batch[3]
    alone, _ = evaluate_each_drone(PH, trajs, EXTENDED_MPPI, progress=False, max_duration_s=0.5)
    together = evaluate(PH, "mppi", trajs, model=physical_model("oracle", PH), mppi_cfg=EXTENDED_MPPI, progress=False,
                        max_duration_s=0.5).episodes
    for c in ("pos_err", "rot_err", "du_mean"):
        np.testing.assert_allclose(together[c], alone[c], rtol=1e-3)
    assert not together.crashed.any()


def test_an_mppi_episode_flown_alone_draws_its_batch_episodes_noise(batch):
    """MPPI's sampling noise follows the drone id, so episode i alone (``drone_ids=[i]``) is episode i of the batch."""
    from quadmppi.models.analytical import AnalyticalModel

    trajs = batch[3]
    together = evaluate("explicit", "mppi", trajs, model=AnalyticalModel(), mppi_cfg=EXTENDED_MPPI, progress=False,
                        max_duration_s=0.5).episodes
    alone = evaluate("explicit", "mppi", [trajs[2]], model=AnalyticalModel(), mppi_cfg=EXTENDED_MPPI, progress=False,
                     max_duration_s=0.5, drone_ids=[2]).episodes
    assert alone.pos_err.iloc[0] == pytest.approx(together.pos_err.iloc[2], rel=1e-4)
    other = evaluate("explicit", "mppi", [trajs[2]], model=AnalyticalModel(), mppi_cfg=EXTENDED_MPPI, progress=False,
                     max_duration_s=0.5).episodes  # drone id 0: another noise draw
    assert abs(other.pos_err.iloc[0] - together.pos_err.iloc[2]) > 1e-3 * together.pos_err.iloc[2]


def test_a_batched_oracle_names_what_it_cannot_hold(batch):
    from dataclasses import replace

    from quadmppi.models.history import DroneBatchOracle
    from quadmppi.sim.effects import Battery, Latency, ParamSpread, Wind

    e = batch[0][0]
    cases = [([], "non-empty sequence"), ([e, "drone"], "non-empty sequence"),
             ([replace(e, latency=Latency(11))], r"drone 0: latency 11 substeps; .* 0–10"),
             ([replace(e, spread=ParamSpread(inertia=(1.0, 1.1, 1.0)))], r"drone 0: inertia factors .* Ixx = Iyy"),
             ([e, replace(e, wind=Wind((1.0, 0.0, 0.5)))], r"drone 1: steady wind \(1.0, 0.0, 0.5\) m/s"),
             ([e, replace(e, battery=Battery(v_full=4.1))], "share one battery")]
    for drones, match in cases:
        with pytest.raises(ConfigError, match=match):
            DroneBatchOracle(drones)
    m = DroneBatchOracle(batch[0][:2])
    assert m.for_drones(batch[0][:2]) is m
    with pytest.raises(ConfigError, match="bound to 2 other drones than the 3 flown"):
        m.for_drones(batch[0][:3])
    with pytest.raises(ConfigError, match=r"states \(3, 13\) must be \(…, 2, 13\)"):
        m.initial_extra(torch.zeros(3, 13))
