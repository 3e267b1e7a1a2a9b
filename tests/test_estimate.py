"""The online drone estimate (``models.estimate``, ``MLPConfig.estimate_drone``): the filter against hand-computed
values, the state it lives in (built from a log = carried by MPPI, held in rollouts), its training and checkpoint."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import torch

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, cf2x
from quadmppi.data.dataset import RPM_COLS, STATE_COLS, DatasetConfig, generate_dataset, load_dataset
from quadmppi.learning.training import TrainConfig, train_model, transitions
from quadmppi.models.estimate import DRAWS, FORGET_S, DroneEstimator
from quadmppi.models.history import augmented_states
from quadmppi.models.learned import MLPConfig, build_learned

P = cf2x()
CFG = MLPConfig(kind="mlp-residual", batch_norm=False, history=2, state_history=2, estimate_drone=True)
C = len(DRAWS)


def _fixed_phi(phi: DroneEstimator, mu: torch.Tensor, var: torch.Tensor) -> None:
    """Make φ output (μ, σ²) whatever it sees."""
    phi.forward = lambda z: (mu.expand(*z.shape[:-1], C), var.expand(*z.shape[:-1], C))


def test_the_filter_step_is_the_information_update():
    # P = 4, ĉ = 1; φ says μ = 3 with σ² = 0.5: P' = 4λ + 2, ĉ' = 1 + (3 − 1)/(0.5 P') (λ = e^(−Δt/2 s))
    phi = DroneEstimator(5)
    _fixed_phi(phi, torch.full((C,), 3.0), torch.full((C,), 0.5))
    lam = math.exp(-DT_CTRL / FORGET_S)
    assert phi.decay == pytest.approx(lam) and lam == pytest.approx(0.98963, abs=1e-5)
    c, logp = phi.update(torch.ones(2, C), torch.full((2, C), math.log(4.0)), torch.zeros(2, 5))
    p = 4 * lam + 2
    torch.testing.assert_close(logp, torch.full((2, C), math.log(p)))
    torch.testing.assert_close(c, torch.full((2, C), 1 + 2 / (0.5 * p)))


def test_the_estimate_converges_to_what_phi_keeps_saying_and_its_precision_saturates():
    phi = DroneEstimator(5)
    _fixed_phi(phi, torch.full((C,), 0.7), torch.full((C,), 0.1))
    c, logp = torch.zeros(1, C), torch.zeros(1, C)
    for _ in range(2000):
        c, logp = phi.update(c, logp, torch.zeros(1, 5))
    torch.testing.assert_close(c, torch.full((1, C), 0.7))
    # the fixed point of P ← λP + 1/σ²: P = (1/σ²)/(1 − λ), about 96 s/Δt·10 here
    torch.testing.assert_close(torch.exp(logp), torch.full((1, C), 10.0 / (1 - phi.decay)), rtol=1e-3, atol=0)


def test_the_prior_is_the_mean_and_variance_of_the_drones():
    phi = DroneEstimator(3)
    d = torch.tensor([[0.03, 0.0, 0.9, 1.0, 1.0, 1.0, 0.0, 2.0], [0.09, 6.0, 1.1, 1.2, 0.8, 0.9, 1.0, 0.0]])
    phi.fit_prior(d)
    torch.testing.assert_close(phi.prior_mean, d.mean(0))
    torch.testing.assert_close(phi.prior_logp, -torch.log(d.var(0)))  # var of two: half their squared difference
    assert phi.prior_logp[1].item() == pytest.approx(-math.log(18.0))


def _model():
    torch.manual_seed(0)
    return build_learned("mlp-residual", CFG, P).eval()


def test_the_estimate_lives_last_in_the_state_is_held_in_rollouts_and_seen_by_the_network():
    m = _model()
    assert m.extra_dim == 8 + 12 + 2 * C and m.n_in == 14 + 8 + 12 + 2 * C and m.observes
    x0 = torch.zeros(3, 13)
    x0[:, 2], x0[:, 6] = 1.0, 1.0
    x = torch.cat([x0, m.initial_extra(x0)], -1)
    torch.testing.assert_close(x[:, -2 * C:-C], m.phi.prior_mean.expand(3, C))
    x[:, -2 * C:] += torch.randn(3, 2 * C)
    u = P.hover_rpm + 300 * torch.randn(3, 4)
    with torch.no_grad():
        nxt = m.step(x, u)
        soa = torch.stack(m.step_soa(list(x.unbind(-1)), list(u.unbind(-1))), -1)
        torch.testing.assert_close(nxt[:, -2 * C:], x[:, -2 * C:])  # a rollout holds the estimate
        torch.testing.assert_close(soa, nxt, rtol=1e-5, atol=1e-4)
        torch.testing.assert_close(torch.stack(m.held_extra(list(x[:, 13:].unbind(-1)), list(u.unbind(-1))),
                                               -1)[:, -2 * C:], x[:, -2 * C:])
        y = x.clone()
        y[:, -1] += 1.0
        assert (m.predict(y, u) - m.predict(x, u)).abs().max() > 1e-4  # the network sees its estimate
        seen = m.observe(x, u, nxt[:, 13:])
    torch.testing.assert_close(seen[:, :-2 * C], nxt[:, 13:-2 * C])  # the rest of the history as stepped
    c, logp = m.phi.update(x[:, -2 * C:-C], x[:, -C:], m.features(x, u)[:, :m.n_in - 2 * C])
    torch.testing.assert_close(seen[:, -2 * C:], torch.cat([c, logp], -1))
    # φ's inputs (the network's first n_in − 16) do not hold the estimate itself
    torch.testing.assert_close(m.features(y, u)[:, :m.n_in - 2 * C], m.features(x, u)[:, :m.n_in - 2 * C])


def test_the_estimate_mppi_carries_is_the_one_built_from_the_log(carried_and_built):
    """MPPI flies a realistic-random drone with an estimating network: the estimate it carries at each step (updated
    by ``observe`` from the measured states) equals augmented_states over the log of what it measured."""
    m = _model()
    carried, built = carried_and_built(m)
    np.testing.assert_allclose(carried, built, rtol=1e-4, atol=1e-4)
    assert np.abs(built[-1, -2 * C:-C] - m.phi.prior_mean.numpy()).max() > 1e-3  # it moved


def test_estimate_drone_is_for_the_residual_network_only():
    with pytest.raises(ConfigError, match="estimate_drone=True is for 'mlp-residual' only"):
        MLPConfig(kind="mlp-paper", estimate_drone=True)
    with pytest.raises(ConfigError, match="estimate_drone=1 must be True or False"):
        MLPConfig(kind="mlp-residual", estimate_drone=1)


@pytest.fixture(scope="module")
def family(tmp_path_factory):
    """A tiny realistic-random dataset and an estimating network trained on it (noise-trained)."""
    path = generate_dataset(DatasetConfig(physics="realistic-random", n_episodes=4, n_drones=3, seed=0),
                            tmp_path_factory.mktemp("family"), progress=False, workers=1)
    ds = load_dataset(path)
    tcfg = TrainConfig(optimizer="adam", lr=3e-3, weight_decay=0.0, batch_size=256, epochs=2, patience=2,
                       rollout_steps=4, rollout_iters=5, estimator_epochs=3, input_noise=True)
    model, hist = train_model("mlp-residual", ds, tcfg, CFG, progress=False)
    return ds, tcfg, model, hist


def test_training_fits_the_estimator_first_with_the_training_drones_prior(family):
    ds, _, model, hist = family
    est = hist[hist.phase == "estimator"]
    assert list(est.epoch) == [0, 1, 2] and np.isfinite(est.val_loss).all()
    assert list(hist.phase.drop_duplicates()) == ["estimator", "one-step", "rollout"]
    draws = ds.drone_draws()
    train = draws[draws.episode.isin(ds.meta["split"]["train"])][list(DRAWS)].to_numpy(np.float64)
    np.testing.assert_allclose(model.phi.prior_mean.numpy(), train.mean(0), rtol=1e-5)
    np.testing.assert_allclose(model.phi.prior_logp.numpy(), -np.log(train.var(0, ddof=1)), rtol=1e-4)
    assert not any(p.requires_grad for p in model.phi.parameters())


def test_the_training_rows_carry_the_estimate_built_from_the_log(family):
    ds, _, model, _ = family
    df = ds.df.sort_values(["episode", "drone", "t"], kind="stable")
    x, _, _ = transitions(df, model)  # no measurement noise: the clean log's estimate
    one = df[(df.episode == df.episode.iloc[0]) & (df.drone == 0)]
    want = augmented_states(model, torch.as_tensor(one[STATE_COLS].to_numpy(), dtype=torch.float32),
                            torch.as_tensor(one[RPM_COLS].to_numpy()[:-1], dtype=torch.float32))
    torch.testing.assert_close(x[:len(one) - 1], want[:-1])
    assert (x[len(one) // 2, -2 * C:-C] - model.phi.prior_mean).abs().max() > 1e-3


def test_the_same_seed_trains_the_same_estimator_and_a_checkpoint_keeps_it(family, tmp_path):
    from quadmppi.learning.checkpoints import load_model, save_model

    ds, tcfg, model, hist = family
    again, hist2 = train_model("mlp-residual", ds, tcfg, CFG, progress=False)
    for (k, a), b in zip(model.state_dict().items(), again.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=k)
    pd.testing.assert_series_equal(hist.val_loss, hist2.val_loss)
    path = tmp_path / "est.pt"
    save_model(path, model, ds, tcfg, hist)
    back = load_model(path, ds.hash)
    x = torch.cat([torch.zeros(2, 13), model.initial_extra(torch.zeros(2, 13))], -1)
    x[:, 6], x[:, 2] = 1.0, 1.0
    u = torch.full((2, 4), P.hover_rpm)
    with torch.no_grad():
        torch.testing.assert_close(back.observe(x, u, x[:, 13:]), model.observe(x, u, x[:, 13:]))
        torch.testing.assert_close(back.initial_extra(x[:, :13]), model.initial_extra(x[:, :13]))


def test_a_dataset_of_identical_drones_cannot_train_an_estimator(tmp_path):
    ds = load_dataset(generate_dataset(DatasetConfig(n_episodes=3, n_drones=2, seed=1), tmp_path, progress=False,
                                       workers=1))
    with pytest.raises(ConfigError, match="physics 'explicit' has no effects"):
        train_model("mlp-residual", ds, TrainConfig(epochs=1, estimator_epochs=1), CFG, progress=False)
