"""Models with a history in their state: the contract (built from a log = carried by MPPI) and the motor-lag model."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from quadmppi.control import quad_mppi
from quadmppi.control.mppi import MPPIConfig
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, cf2x
from quadmppi.core.state import DroneState
from quadmppi.evaluation.runner import evaluate
from quadmppi.models.analytical import AnalyticalModel
from quadmppi.models.history import MotorLagModel, augmented_states, backend_effects, exact_model
from quadmppi.sim import make_sim
from quadmppi.sim.effects import Battery, Effects, Latency, MotorLag, ParamSpread, Wind
from quadmppi.sim.rollout import fly
from quadmppi.tasks.trajectories import Figure8

P = cf2x()


def _logged_flight(effects: Effects, n_steps: int = 40, seed: int = 0, physics: str = "explicit"):
    """A 2-drone flight under random commands around hover: states (S+1, 2, 13), rpm (S, 2, 4)."""
    sim = make_sim(physics, 2, effects=effects)
    rng = np.random.default_rng(seed)
    cmds = P.hover_rpm * (1 + 0.02 * rng.standard_normal((n_steps, 2, 4)))
    f = fly(sim, DroneState.hover(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.5]])), lambda k, s: cmds[k], n_steps)
    assert not f.crashed.any()  # a crash freezes the state, which no model predicts
    return f


@pytest.mark.parametrize("tau, lat", [(0.072, 4), (0.03, 6), (0.12, 0), (0.0, 3)])
def test_motor_lag_model_is_exact_for_the_drone_it_describes(tau, lat):
    f = _logged_flight(Effects(motor=MotorLag(tau), latency=Latency(lat)))
    model = MotorLagModel(P, tau_s=tau, latency_substeps=lat)
    assert model.extra_dim == 4 + 4 * (-(-lat // 5))
    xs = augmented_states(model, torch.as_tensor(f.states), torch.as_tensor(f.rpm))
    nxt = model.step(xs[:-1], torch.as_tensor(f.rpm))
    # float64 through the same arithmetic as the simulator: one-step kinematics and the carried motor speeds
    np.testing.assert_allclose(nxt[..., :13].numpy(), f.states[1:], atol=1e-9)
    np.testing.assert_allclose(xs[1:, :, 13:17].numpy(), f.motor_rpm[1:], rtol=1e-9)
    # the Markov analytical model misses the lag: its one-step velocity error is much larger
    if tau > 0:
        markov = AnalyticalModel(P).step(torch.as_tensor(f.states[:-1]), torch.as_tensor(f.rpm))
        err_m = np.abs(markov[..., 7:10].numpy() - f.states[1:, :, 7:10]).max()
        err_h = np.abs(nxt[..., 7:10].numpy() - f.states[1:, :, 7:10]).max()
        assert err_h < 1e-6 * err_m + 1e-12


def test_markov_models_keep_their_states():
    f = _logged_flight(Effects())
    x = torch.as_tensor(f.states)
    assert augmented_states(AnalyticalModel(P), x, torch.as_tensor(f.rpm)) is x
    assert AnalyticalModel(P).extra_dim == 0 and AnalyticalModel(P).state_dim == 13
    with pytest.raises(ConfigError, match="must be"):
        augmented_states(AnalyticalModel(P), x, torch.as_tensor(f.rpm[:-2]))


def _carried_and_built(model, sim, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """MPPI with ``model`` flies one drone of ``sim`` to hover at 1 m: the extra state it carried at each step, and
    the one augmented_states builds over the logged flight, both (n_steps, extra_dim)."""
    m = quad_mppi(model, MPPIConfig(K=32, T=6, ess=None, sigma=0.02))
    ref = torch.zeros(1, 6, 12)
    ref[..., 2] = 1.0
    carried = []

    def policy(k, state):
        u = m.command(state.as_array(), ref)
        carried.append(m._x_prev[0, 13:].clone())
        return u

    f = fly(sim, DroneState.hover(np.array([[0.0, 0.0, 1.0]])), policy, n_steps)
    xs = augmented_states(model, torch.as_tensor(f.states, dtype=torch.float32),
                          torch.as_tensor(f.rpm, dtype=torch.float32))
    return torch.stack(carried).numpy(), xs[:-1, 0, 13:].numpy()


def test_the_history_mppi_carries_is_the_one_built_from_the_log():
    # MPPI flies a motor-lag drone with the motor-lag model; the extra state it carries at every step
    # equals augmented_states over the logged flight
    fx = Effects(motor=MotorLag(0.05), latency=Latency(6))
    model = MotorLagModel(P, tau_s=0.05, latency_substeps=6)
    carried, built = _carried_and_built(model, make_sim("explicit", 1, effects=fx), 12)
    np.testing.assert_allclose(carried, built, rtol=1e-5)


def test_motor_lag_mppi_tracks_a_lagged_drone_better_than_the_markov_model():
    # explicit physics with slow motors and latency: the model that knows them flies the figure-8 better
    from quadmppi.sim.physics import Physics

    lagged = Physics("explicit-lag", "explicit", effects=Effects(motor=MotorLag(0.1), latency=Latency(6)))
    tr = [Figure8((0.0, 0.0, 1.0), 0.8, 1.2)]
    cfg = MPPIConfig(K=128, T=16, sigma=0.01, nominal="feedforward", noise_rho=0.8, du_weight=2.4)
    eps = [evaluate(lagged, "mppi", tr, model=m, mppi_cfg=cfg, progress=False, max_duration_s=4.0).episodes
           for m in (AnalyticalModel(P), MotorLagModel(P, tau_s=0.1, latency_substeps=6))]
    # measured: the Markov model crashes (0.72 m), the one with the motors in its state flies 0.054 m
    assert not eps[1].crashed[0] and eps[1].pos_err[0] < 0.1, eps[1]
    assert eps[1].pos_err[0] < 0.3 * eps[0].pos_err[0], (eps[0].pos_err[0], eps[1].pos_err[0])


def test_motor_lag_options_are_checked():
    with pytest.raises(ConfigError, match="tau_s"):
        MotorLagModel(P, tau_s=-1.0)
    with pytest.raises(ConfigError, match="latency_substeps"):
        MotorLagModel(P, latency_substeps=1.5)
    with pytest.raises(ConfigError, match="substeps"):
        MotorLagModel(P, substeps=3)
    assert DT_CTRL == pytest.approx(5 / 240)


SPREAD = ParamSpread(mass=1.12, inertia=(1.15, 0.9, 1.05), kf=0.93, km=1.08)
ALL = Effects(MotorLag(0.06), Latency(6), Battery(initial_drawn=40.0), SPREAD, Wind((1.0, -0.5, 0.2), gust=None))


@pytest.mark.parametrize("physics, aero, damping", [("explicit", (), None),
                                                    ("pybullet-aero", ("ground_effect", "drag"), 0.04)])
def test_exact_model_of_a_realistic_drone(physics, aero, damping):
    # every deterministic effect at once (gusts and estimate noise are random: no model has them)
    f = _logged_flight(ALL, physics=physics)
    model = exact_model(ALL, aero=aero, damping=damping)
    assert model.extra_dim == 4 + 8 + 1 and model.params.mass == pytest.approx(1.12 * P.mass)
    xs = augmented_states(model, torch.as_tensor(f.states), torch.as_tensor(f.rpm))
    nxt = model.step(xs[:-1], torch.as_tensor(f.rpm))
    tol = 1e-9 if physics == "explicit" else 1e-6
    np.testing.assert_allclose(nxt[..., :13].numpy(), f.states[1:], atol=tol)
    np.testing.assert_allclose(xs[1:, :, 13:17].numpy(), f.motor_rpm[1:], rtol=1e-9)
    # the nominal analytical model is far off (lag, sag, spread and wind are all missing)
    nominal = AnalyticalModel(P).step(torch.as_tensor(f.states[:-1]), torch.as_tensor(f.rpm))
    assert np.abs(nominal[..., 7:10].numpy() - f.states[1:, :, 7:10]).max() > 1e3 * tol


def test_steady_wind_in_the_analytical_model_is_the_drag_of_the_airspeed():
    # a drone at rest in a 2 m/s wind feels drag_xy·Σω·(w) along the wind, per unit mass
    w = (2.0, 0.0, 0.0)
    x = torch.tensor([[0.0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0]], dtype=torch.float64)
    u = torch.full((1, 4), P.hover_rpm, dtype=torch.float64)
    dv = (AnalyticalModel(P, wind=w).step(x, u) - AnalyticalModel(P).step(x, u))[0, 7]
    want = P.drag_xy * 4 * P.hover_rpm * 2 * np.pi / 60 * 2.0 / P.mass * DT_CTRL
    assert float(dv) == pytest.approx(want, rel=1e-3)
    with pytest.raises(ConfigError, match="wind"):
        AnalyticalModel(P, wind=(1.0, 2.0))


def test_realistic_has_an_oracle_with_its_true_effects():
    from quadmppi.models.registry import models_for, physical_model

    m = physical_model("oracle", "realistic")
    assert isinstance(m, MotorLagModel) and m.name == "oracle"
    assert m.tau_s == pytest.approx(0.072) and m.latency == 4 and m.battery is not None and m.wind == (1.0, 0.0, 0.0)
    assert set(m.effects) == {"ground_effect", "drag", "damping"}
    assert "oracle" in models_for("realistic") and "oracle" in models_for("realistic-random")
    with pytest.raises(ConfigError, match="unbound DroneBatchOracle has no drones"):
        physical_model("oracle", "realistic-random").initial_extra(torch.zeros(2, 13))  # bound by evaluate


def test_residual_with_history_carries_and_shifts_its_commands():
    from quadmppi.models.learned import MLPConfig, build_learned

    m = build_learned("mlp-residual", MLPConfig(kind="mlp-residual", batch_norm=False, history=3), P).eval()
    assert m.extra_dim == 12 and m.n_in == 26 and m.state_dim == 25
    x = torch.tensor([[0.1, 0, 1, 0, 0, 0, 1, 0.3, 0, 0, 0, 0, 0.1]]).repeat(5, 1)
    x = torch.cat([x, m.initial_extra(x)], -1)
    assert torch.all(x[:, 13:] == P.hover_rpm)
    u = torch.full((5, 4), P.hover_rpm) * torch.linspace(0.9, 1.1, 5)[:, None]
    with torch.no_grad():
        nxt = m.step(x, u)
        soa = torch.stack(m.step_soa(list(x.unbind(-1)), list(u.unbind(-1))), -1)
    torch.testing.assert_close(soa, nxt)
    torch.testing.assert_close(nxt[:, 13:17], u)  # the newest past command is the one just applied
    torch.testing.assert_close(nxt[:, 17:], x[:, 13:21])  # the others move back one place
    with pytest.raises(ConfigError, match="history"):
        MLPConfig(kind="mlp-paper", history=2)
    with pytest.raises(ConfigError, match="history"):
        MLPConfig(kind="mlp-residual", history=-1)


def test_training_rows_carry_the_history_the_rollout_builds(tmp_path):
    # the rows a history model trains on are augmented_states of each drone's logged flight
    from quadmppi.data.dataset import RPM_COLS, STATE_COLS, DatasetConfig, generate_dataset, load_dataset
    from quadmppi.learning.training import TrainConfig, train_model, transitions
    from quadmppi.models.learned import MLPConfig

    ds = load_dataset(generate_dataset(DatasetConfig(n_episodes=3, n_drones=2, seed=1), tmp_path, progress=False,
                                       workers=1))
    mcfg = MLPConfig(kind="mlp-residual", batch_norm=False, history=2)
    tcfg = TrainConfig(optimizer="adam", lr=3e-3, weight_decay=0.0, batch_size=256, epochs=2, patience=2,
                       rollout_steps=4, rollout_iters=5)
    model, hist = train_model("mlp-residual", ds, tcfg, mcfg, progress=False)
    assert model.extra_dim == 8 and len(hist)
    df = ds.df.sort_values(["episode", "drone", "t"], kind="stable")
    x, u, nx = transitions(df, model)
    one = df[(df.episode == df.episode.iloc[0]) & (df.drone == 0)]
    states = torch.as_tensor(one[STATE_COLS].to_numpy(), dtype=torch.float32)
    rpm = torch.as_tensor(one[RPM_COLS].to_numpy(), dtype=torch.float32)
    want = augmented_states(model, states, rpm[:-1])
    n = len(one) - 1
    torch.testing.assert_close(x[:n], want[:-1])
    torch.testing.assert_close(x[0, 13:], torch.full((8,), P.hover_rpm))
    torch.testing.assert_close(x[1:n, 13:17], rpm[:n - 1])


# -- the feed-forward's error estimate of a history model (ReferencePlusTransient) ---
def _estimates(model_for_estimate, f, states: torch.Tensor) -> torch.Tensor:
    """The feed-forward's error estimate (6, 2) on the velocities and rates after a logged flight, β = 0.5."""
    from quadmppi.control.error_estimate import ErrorEstimate
    from quadmppi.control.quad import OBSERVED

    est = ErrorEstimate(model_for_estimate, OBSERVED, 0.5, 2)
    idx = np.arange(2)
    worst = torch.zeros(6, 2)
    for k in range(f.rpm.shape[0]):
        d = est.update(torch.as_tensor(f.states[k], dtype=torch.float32), idx)
        worst = torch.maximum(worst, d.abs())
        est.applied(states[k].float(), f.rpm[k], idx)
    return worst


def test_the_feedforward_estimate_of_a_history_model_leaves_out_the_transient_it_predicts():
    """On an exactly modelled lagged, late drone, the lag-free analytical model's one-step error is the motors'
    transient (here > 1e-3 m/s or rad/s per step); with ``ReferencePlusTransient`` it is nothing: the exact model's own
    error (0) plus its held-command difference from the analytical model (0 without aero or battery)."""
    from quadmppi.control.error_estimate import ReferencePlusTransient

    fx = Effects(motor=MotorLag(0.072), latency=Latency(4))
    f = _logged_flight(fx)
    lag = MotorLagModel(P, tau_s=0.072, latency_substeps=4)
    xs = augmented_states(lag, torch.as_tensor(f.states), torch.as_tensor(f.rpm))
    plain = _estimates(AnalyticalModel(P), f, torch.as_tensor(f.states))
    held = _estimates(ReferencePlusTransient(AnalyticalModel(P), lag), f, xs)
    assert plain.max() > 1e-3
    assert held.max() < 1e-5 * plain.max() + 1e-6


def test_held_extra_of_the_history_models():
    u = [torch.full((3,), 15000.0 + 100 * i) for i in range(4)]
    lag = MotorLagModel(P, tau_s=0.05, latency_substeps=6)  # 4 motors + 2 past commands
    held = lag.held_extra([torch.zeros(3)] * lag.extra_dim, u)
    assert len(held) == lag.extra_dim == 12
    for i in range(12):
        torch.testing.assert_close(held[i], u[i % 4])
    b = Battery()
    sag = MotorLagModel(P, tau_s=0.05, latency_substeps=0, battery=b)
    q = torch.full((3,), 100.0)
    out = sag.held_extra([torch.zeros(3)] * 4 + [q], u)
    current = b.current_coeff * sum(c**2 for c in u)
    volt = b.v_full - b.dvoc_dq * q - b.r_internal * current
    for i in range(4):
        torch.testing.assert_close(out[i], u[i] * volt / b.v_ref)
    torch.testing.assert_close(out[4], q)
    from quadmppi.control.error_estimate import ReferencePlusTransient
    from quadmppi.models.learned import MLPConfig, build_learned

    res = build_learned("mlp-residual", MLPConfig(kind="mlp-residual", history=3))
    assert [t.tolist() for t in res.held_extra([torch.zeros(3)] * 12, u)] == [t.tolist() for t in u * 3]
    with pytest.raises(ConfigError, match="history"):
        ReferencePlusTransient(AnalyticalModel(P), AnalyticalModel(P))


def test_residual_with_motion_history_carries_the_measured_motions():
    """With ``state_history`` = j the state carries [v, ω] of the j last steps: built from a log they are the
    logged values (hand-checked here), the step shifts them (today's v, ω first), the SoA step equals the
    array step, and the network sees the changes v_{t−i} − v_{t−i−1} in today's body frame."""
    from quadmppi.models.learned import MLPConfig, build_learned

    m = build_learned("mlp-residual", MLPConfig(kind="mlp-residual", batch_norm=False, history=2, state_history=3),
                      P).eval()
    assert m.extra_dim == 8 + 18 and m.n_in == 14 + 8 + 18
    f = _logged_flight(Effects(motor=MotorLag(0.05)), n_steps=12)
    states, rpm = torch.as_tensor(f.states, dtype=torch.float32), torch.as_tensor(f.rpm, dtype=torch.float32)
    xs = augmented_states(m, states, rpm)
    k = 7
    for i in range(3):  # past motion i is the logged [v, ω] of step k − 1 − i
        torch.testing.assert_close(xs[k, :, 21 + 6 * i:27 + 6 * i], states[k - 1 - i, :, 7:13])
    torch.testing.assert_close(xs[k, :, 13:17], rpm[k - 1])
    torch.testing.assert_close(xs[0, :, 21:], states[0, :, 7:13].repeat(1, 3))  # a hover start: no change
    with torch.no_grad():
        nxt = m.step(xs[k], rpm[k])
        soa = torch.stack(m.step_soa(list(xs[k].unbind(-1)), list(rpm[k].unbind(-1))), -1)
        feats = m.features(xs[k], rpm[k])
    torch.testing.assert_close(soa, nxt, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(nxt[:, 21:27], xs[k, :, 7:13])  # today's motion is the newest past one
    torch.testing.assert_close(nxt[:, 27:], xs[k, :, 21:33])  # the others move back one place
    from quadmppi.core import rotations

    rot = rotations.quat_to_matrix(states[k, :, 3:7])
    for i in range(3):
        dv = states[k - i, :, 7:10] - states[k - 1 - i, :, 7:10]
        torch.testing.assert_close(feats[:, 22 + 6 * i:25 + 6 * i], (rot.transpose(-1, -2) @ dv[..., None])[..., 0])
        dw = states[k - i, :, 10:13] - states[k - 1 - i, :, 10:13]
        torch.testing.assert_close(feats[:, 25 + 6 * i:28 + 6 * i], dw)
    held = m.held_extra(list(xs[k, :, 13:].unbind(-1)), list(rpm[k].unbind(-1)))
    torch.testing.assert_close(torch.stack(held[8:], -1), xs[k, :, 21:])  # held commands leave the motions
    with pytest.raises(ConfigError, match="state_history"):
        MLPConfig(kind="mlp-paper", state_history=1)
    with pytest.raises(ConfigError, match="state_history"):
        MLPConfig(kind="mlp-residual", state_history=-2)


@pytest.mark.parametrize("history, state_history", [(0, 0), (2, 1)])
def test_motor_estimates_are_the_simulated_motor_speeds_of_a_lag_without_latency(history, state_history):
    """With ``motor_taus`` the state carries each τ's commands filtered as first-order motors follow them. Built
    from a log of a drone whose motors lag with that τ (and no latency) the estimate is the simulator's own motor
    speed at every step; the other τ is its hand-computed filter. The step and the SoA step shift it the same way,
    the network sees it /MAX_RPM, a held command settles it at u, and it gets no estimate noise."""
    from quadmppi.models.learned import MLPConfig, build_learned
    from quadmppi.sim.effects import EstimateNoise

    cfg = MLPConfig(kind="mlp-residual", batch_norm=False, history=history, state_history=state_history,
                    motor_taus=(0.05, 0.12))
    m = build_learned("mlp-residual", cfg, P).eval()
    first = 13 + 4 * history + 6 * state_history
    assert m.extra_dim == first - 13 + 8 and m.n_in == 14 + 4 * history + 6 * state_history + 8
    f = _logged_flight(Effects(motor=MotorLag(0.05)), n_steps=12)
    states, rpm = torch.as_tensor(f.states), torch.as_tensor(f.rpm)
    xs = augmented_states(m.double(), states, rpm)
    np.testing.assert_allclose(xs[:, :, first:first + 4].numpy(), f.motor_rpm, rtol=1e-12)  # the drone's motors
    a = math.exp(-(1 / 48) / 0.12)
    hand = np.empty_like(f.motor_rpm)
    hand[0] = P.hover_rpm
    for k in range(len(f.rpm)):
        hand[k + 1] = f.rpm[k] + (hand[k] - f.rpm[k]) * a
    np.testing.assert_allclose(xs[:, :, first + 4:].numpy(), hand, rtol=1e-12)
    k = 7
    with torch.no_grad():
        nxt = m.step(xs[k], rpm[k])
        soa = torch.stack(m.step_soa(list(xs[k].unbind(-1)), list(rpm[k].unbind(-1))), -1)
        feats = m.features(xs[k], rpm[k])
    torch.testing.assert_close(soa, nxt, rtol=1e-9, atol=1e-6)
    torch.testing.assert_close(nxt[:, first:], xs[k + 1, :, first:])
    torch.testing.assert_close(feats[:, -8:], xs[k, :, first:] / P.max_rpm)
    held = m.held_extra(list(xs[k, :, 13:].unbind(-1)), list(rpm[k].unbind(-1)))
    torch.testing.assert_close(torch.stack(held[first - 13:], -1), rpm[k].repeat(1, 2))
    if state_history:  # a held command keeps the motions
        torch.testing.assert_close(torch.stack(held[4 * history:first - 13], -1), xs[k, :, 13 + 4 * history:first])
    y = m.observed(xs[k], EstimateNoise(), torch.Generator().manual_seed(0))
    assert torch.equal(y[:, first:], xs[k, :, first:])  # commanded, not measured
    for bad in ((0.0,), (-0.1,), (float("nan"),), (True,), (0.1,) * 9, 0.1):
        with pytest.raises(ConfigError, match="motor_taus"):
            MLPConfig(kind="mlp-residual", motor_taus=bad)
    with pytest.raises(ConfigError, match="motor_taus"):
        MLPConfig(kind="mlp-paper", motor_taus=(0.05,))
    assert MLPConfig.from_dict(cfg.as_dict() | {"motor_taus": [0.05, 0.12]}) == cfg  # as a checkpoint stores it


def test_observed_states_carry_the_estimate_noise_on_what_was_measured():
    """``LearnedModel.observed`` adds EstimateNoise of the set sizes to the kinematics and to the measured history
    (past velocities and body rates), never to the commanded history; ``kinematics=False`` leaves the 13 alone."""
    from quadmppi.core import rotations
    from quadmppi.models.learned import MLPConfig, build_learned
    from quadmppi.sim.effects import EstimateNoise

    m = build_learned("mlp-residual", MLPConfig(kind="mlp-residual", batch_norm=False, history=1, state_history=2), P)
    noise = EstimateNoise(pos=(0.01, 0.02, 0.03), att=(0.01, 0.01, 0.02), vel=(0.03, 0.04, 0.05),
                          ang_vel=(0.1, 0.2, 0.25))
    x = torch.tensor([[0.1, 0, 1, 0, 0, 0, 1, 0.3, 0, 0, 0, 0, 0.1]], dtype=torch.float64).repeat(40000, 1)
    x = torch.cat([x, m.initial_extra(x)], -1)
    gen = torch.Generator().manual_seed(0)
    y = m.observed(x, noise, gen)
    d = (y - x).std(0)
    torch.testing.assert_close(d[0:3], torch.tensor(noise.pos, dtype=d.dtype), rtol=0.02, atol=0)
    torch.testing.assert_close(d[7:10], torch.tensor(noise.vel, dtype=d.dtype), rtol=0.02, atol=0)
    torch.testing.assert_close(d[10:13], torch.tensor(noise.ang_vel, dtype=d.dtype), rtol=0.02, atol=0)
    conj = x[:, 3:7] * torch.tensor([-1.0, -1.0, -1.0, 1.0], dtype=x.dtype)
    dq = rotations.quat_multiply(conj, y[:, 3:7])  # q⁻¹ ⊗ q ⊗ exp(δθ/2): body-frame δθ ≈ 2·its vector part
    torch.testing.assert_close((2 * dq[:, :3]).std(0), torch.tensor(noise.att, dtype=d.dtype), rtol=0.02, atol=0)
    assert torch.all(y[:, 13:17] == x[:, 13:17])  # the past command is known exactly
    for i in range(2):
        torch.testing.assert_close(d[17 + 6 * i:20 + 6 * i], torch.tensor(noise.vel, dtype=d.dtype), rtol=0.02, atol=0)
        torch.testing.assert_close(d[20 + 6 * i:23 + 6 * i], torch.tensor(noise.ang_vel, dtype=d.dtype), rtol=0.02,
                                   atol=0)
    z = m.observed(x, noise, gen, kinematics=False)
    assert torch.all(z[:, :17] == x[:, :17]) and (z[:, 17:] != x[:, 17:]).all()
    y2 = m.observed(x, noise, torch.Generator().manual_seed(0))
    assert torch.equal(y, y2)  # the seed decides the draw


def test_input_noise_needs_a_physics_with_an_estimate_noise():
    from quadmppi.data.dataset import Dataset
    from quadmppi.learning.training import estimate_noise
    from quadmppi.sim.effects import EstimateNoise

    assert estimate_noise(Dataset(df=None, meta={"config": {"physics": "realistic"}})) == EstimateNoise()
    assert estimate_noise(Dataset(df=None, meta={"config": {"physics": "realistic-random"}})) == EstimateNoise()
    with pytest.raises(ConfigError, match="'explicit' has no estimate noise"):
        estimate_noise(Dataset(df=None, meta={"config": {"physics": "explicit"}}))


def test_the_motions_mppi_carries_are_the_ones_built_from_the_log():
    """A residual network with past commands and motions, flown by MPPI: the history it carries at every step
    equals augmented_states over the logged flight (the measured v, ω of the steps before, the commands applied, the
    motor estimates filtered from them)."""
    from quadmppi.models.learned import MLPConfig, build_learned

    torch.manual_seed(0)
    model = build_learned("mlp-residual", MLPConfig(kind="mlp-residual", batch_norm=False, history=2,
                                                    state_history=2, motor_taus=(0.07,)), P).eval()
    carried, built = _carried_and_built(model, make_sim("explicit", 1), 10)
    np.testing.assert_allclose(carried, built, rtol=1e-5, atol=1e-5)
    assert np.abs(carried[3:, 8:]).max() > 0  # the drone moved: the motions are not all zero


def test_the_residual_networks_soa_step_hands_its_inputs_to_the_extra_states_update():
    """``MLPResidual.step_soa`` passes the step's network inputs (the components ``features`` gives) to
    ``_next_extra``, so a subclass can update its carried state from them; ``integrate`` passes None."""
    from quadmppi.models.learned import MLPConfig, MLPResidual

    seen = []

    class Recording(MLPResidual):
        def _next_extra(self, now, extra, u, feats=None):
            seen.append(feats)
            return super()._next_extra(now, extra, u, feats)

    m = Recording(MLPConfig(kind="mlp-residual", batch_norm=False, history=2, state_history=3)).eval()
    torch.manual_seed(0)
    x0 = torch.zeros(4, 13)
    x0[:, 2], x0[:, 6] = 1.0, 1.0
    x = torch.cat([x0, m.initial_extra(x0)], -1)
    x[:, 7:13] += 0.2 * torch.randn(4, 6)
    u = m.params.hover_rpm + 500 * torch.randn(4, 4)
    with torch.no_grad():
        m.step_soa(list(x.unbind(-1)), list(u.unbind(-1)))
        m.step(x, u)
    assert len(seen) == 2 and seen[1] is None
    assert len(seen[0]) == m.n_in
    torch.testing.assert_close(torch.stack(seen[0], -1), m.features(x, u), rtol=1e-5, atol=1e-6)


def test_a_subclass_state_after_the_motor_estimates_is_seen_alike_by_both_steps():
    """A subclass that carries more after the motor estimates (e.g. a drone's constants) is seen /MAX_RPM by
    ``features`` and ``step_soa`` alike, before the drone estimate of ``estimate_drone``."""
    from quadmppi.models.learned import MLPConfig, MLPResidual

    class Carrying(MLPResidual):
        def __init__(self, cfg):
            super().__init__(cfg)
            self.extra_dim += 2

        @property
        def n_in(self):
            return super().n_in + 2

        def held_extra(self, extra, u):
            return super().held_extra(extra, u)[:-16] + list(extra[-18:-16]) + super().held_extra(extra, u)[-16:]

        def _next_extra(self, now, extra, u, feats=None):
            base = super()._next_extra(now, extra, u, feats)
            return base[:-16] + list(extra[-18:-16]) + base[-16:]

    torch.manual_seed(0)
    m = Carrying(MLPConfig(kind="mlp-residual", batch_norm=False, history=1, motor_taus=(0.05,),
                           estimate_drone=True)).eval()
    x0 = torch.zeros(3, 13)
    x0[:, 2], x0[:, 6] = 1.0, 1.0
    x = torch.cat([x0, m.initial_extra(x0)], -1)
    x[:, -18:-16] = torch.tensor([500.0, -800.0])
    u = P.hover_rpm + 300 * torch.randn(3, 4)
    f = m.features(x, u)
    assert f.shape[-1] == m.n_in
    torch.testing.assert_close(f[:, -18:-16], x[:, -18:-16] / P.max_rpm)
    torch.testing.assert_close(f[:, -16:], x[:, -16:])
    with torch.no_grad():
        soa = torch.stack(m.for_inference().step_soa(list(x.unbind(-1)), list(u.unbind(-1))), -1)
        torch.testing.assert_close(soa, m.step(x, u), rtol=1e-5, atol=1e-3)
    torch.testing.assert_close(soa[:, -18:-16], x[:, -18:-16])


def test_backend_effects_add_damping_only_for_pybullet():
    assert backend_effects(("drag", "ground_effect"), None) == (("drag", "ground_effect"), {})
    assert backend_effects((), 0.3) == (("damping",), {"damping": 0.3})
    assert backend_effects(("drag",), 0.0) == (("drag", "damping"), {"damping": 0.0})  # 0 is a damping, not none
