"""Dynamics models (docs/decisions.md): interface, exactness against the simulators, normalisation,
training, checkpoints and the prediction-error metrics."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from quadmppi.core.errors import ConfigError
from quadmppi.core.state import DroneState
from quadmppi.data.dataset import DatasetConfig, generate_dataset, load_dataset
from quadmppi.learning.checkpoints import load_model, save_model
from quadmppi.learning.prediction import HORIZONS_S, one_step_mse, prediction_error
from quadmppi.learning.training import TrainConfig, train_model, transitions, windows
from quadmppi.models import AnalyticalModel, oracle
from quadmppi.models.folded import FoldedMLP
from quadmppi.models.learned import Affine, MLPConfig, build_learned
from quadmppi.sim import make_sim

KINDS = ("mlp-paper", "mlp-residual")


@pytest.fixture(autouse=True)
def _threads():
    """One torch thread here (overrides conftest's two): on two cores shared with another process,
    OpenMP's two-thread barriers make a 64×64 training step ~300× slower (0.2 s instead of 0.6 ms)."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def _tiny(kind: str) -> TrainConfig:
    return dataclasses.replace(TrainConfig.default(kind), epochs=6, rollout_iters=10)


@pytest.fixture(scope="session")
def explicit_ds(tmp_path_factory):
    cfg = DatasetConfig(physics="explicit", n_episodes=3, n_drones=2, seed=0)
    return load_dataset(generate_dataset(cfg, tmp_path_factory.mktemp("explicit"), progress=False, workers=1))


@pytest.fixture(scope="session")
def aero_ds(tmp_path_factory):
    """PyBullet with drag + ground effect (+ PyBullet damping): a residual worth learning."""
    cfg = DatasetConfig(physics="pybullet-aero", n_episodes=8, n_drones=4, seed=0)
    return load_dataset(generate_dataset(cfg, tmp_path_factory.mktemp("aero"), progress=False, workers=1))


@pytest.fixture(scope="session")
def trained(aero_ds):
    torch.set_num_threads(1)
    return {kind: (*train_model(kind, aero_ds, _tiny(kind), progress=False), _tiny(kind)) for kind in KINDS}


def _model(name: str):
    if name == "analytical":
        return AnalyticalModel()
    if name == "oracle":
        return oracle()
    torch.manual_seed(0)
    return build_learned(name).eval()


def _random_inputs(lead, params, seed=0):
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(*lead, 3, generator=g) * 2 + torch.tensor([0.0, 0.0, 0.5])
    q = torch.randn(*lead, 4, generator=g)
    q = q / q.norm(dim=-1, keepdim=True)
    vel = torch.randn(*lead, 3, generator=g)
    w = torch.randn(*lead, 3, generator=g)
    rpm = params.hover_rpm * (1 + 0.05 * (2 * torch.rand(*lead, 4, generator=g) - 1))
    return torch.cat([pos, q, vel, w], -1), rpm


# -- interface -------------------------------------------------------------------------------------

MODELS = ("analytical", "oracle", "mlp-paper", "mlp-residual")


@pytest.mark.parametrize("name", MODELS)
@pytest.mark.parametrize("lead", [(5,), (2, 3)])
def test_shapes_and_batching(name, lead, params):
    model = _model(name)
    x, rpm = _random_inputs(lead, params)
    with torch.no_grad():
        out = model(x, rpm)
        assert out.shape == (*lead, 13)
        assert torch.isfinite(out).all()
        looped = torch.empty_like(out)
        for idx in np.ndindex(*lead):
            one = model(x[idx], rpm[idx])  # a single (13,) state
            assert one.shape == (13,)
            looped[idx] = one
        torch.testing.assert_close(out, looped, rtol=1e-6, atol=1e-6)
        seq = rpm.unsqueeze(-2).expand(*lead, 3, 4)
        assert model.rollout(x, seq).shape == (*lead, 4, 13)
        lin, ang = model.accelerations(x, rpm)
        assert lin.shape == ang.shape == (*lead, 3)


@pytest.mark.parametrize("name", MODELS)
def test_nan_and_bad_shapes_rejected(name, params):
    model = _model(name)
    x, rpm = _random_inputs((4,), params)
    bad = x.clone()
    bad[2, 8] = math.nan
    with pytest.raises(ConfigError, match="NaN"):
        model(bad, rpm)
    bad_rpm = rpm.clone()
    bad_rpm[0, 1] = math.inf
    with pytest.raises(ConfigError, match="NaN or inf"):
        model(x, bad_rpm)
    for xs, us in ((x[:, :12], rpm), (x, rpm[:, :3]), (x, rpm[:3]), (x[None], rpm)):
        with pytest.raises(ConfigError, match="must be"):
            model(xs, us)
    with pytest.raises(ConfigError, match="NaN"):
        model.rollout(bad, rpm[:, None].expand(4, 2, 4))


def test_model_config_errors():
    with pytest.raises(ConfigError, match="substeps"):
        AnalyticalModel(substeps=0)
    with pytest.raises(ConfigError, match="effects"):
        AnalyticalModel(effects=("downwash",))
    with pytest.raises(ConfigError, match="kind"):
        MLPConfig(kind="mlp-big")
    with pytest.raises(ConfigError, match="hidden"):
        MLPConfig(hidden=0)
    with pytest.raises(ConfigError, match="does not match"):
        build_learned("mlp-paper", MLPConfig.default("mlp-residual"))


# -- exactness against the simulators -------------------------------------------------------------


def _fly_both(physics, model, start: DroneState, rpm: np.ndarray):
    """Positions (T, N, 3) of the simulator and of the model under the same RPM (T, N, 4)."""
    sim = make_sim(physics, start.n)
    sim.reset(start)
    x = torch.as_tensor(start.as_array())
    sim_pos, mod_pos = [], []
    with torch.no_grad():
        for u in rpm:
            s = sim.step(u)
            x = model(x, torch.as_tensor(u))
            sim_pos.append(s.pos)
            mod_pos.append(x[:, 0:3].numpy())
    assert not s.crashed.any()
    return np.array(sim_pos), np.array(mod_pos)


def _start(pos, yaw, vel):
    return DroneState.create(pos, DroneState.hover(pos, yaw).quat, vel)


def _noisy_rpm(params, steps, n, frac=0.03, seed=0):
    return params.hover_rpm * (1 + frac * np.random.default_rng(seed).uniform(-1, 1, (steps, n, 4)))


def test_analytical_reproduces_explicit_sim(params):
    start = _start([[0.0, 0.0, 1.0], [1.0, 1.0, 1.5], [2.0, 0.0, 2.0]], [0.0, 1.0, -2.0],
                   [[0.0, 0.0, 0.0], [1.0, -0.5, 0.2], [0.0, 1.5, 0.0]])
    rpm = _noisy_rpm(params, 48, 3)
    sim_pos, mod_pos = _fly_both("explicit", AnalyticalModel(), start, rpm)
    assert np.abs(sim_pos - mod_pos).max() < 1e-5
    assert np.abs(sim_pos[-1] - start.pos).max() > 0.05  # the drones did move and tilt


def test_oracle_reproduces_pybullet_aero(params):
    """Including a drone at 8 cm (ground effect) and fast drones (drag), with PyBullet's damping."""
    start = _start([[0.0, 0.0, 0.08], [1.0, 1.0, 1.0], [2.0, 0.0, 1.5]], [0.0, 1.0, -2.0],
                   [[0.3, 0.0, 0.0], [1.5, -0.5, 0.2], [0.0, 2.0, 0.0]])
    rpm = _noisy_rpm(params, 48, 3)
    sim_pos, mod_pos = _fly_both("pybullet-aero", oracle(), start, rpm)
    assert np.abs(sim_pos - mod_pos).max() < 1e-5
    assert sim_pos[:, 0, 2].max() < 0.3  # the low drone stays in ground effect
    # both effects matter here: the oracle without either one is off by millimetres
    _, no_ge = _fly_both("pybullet-aero", AnalyticalModel(effects=("drag", "damping")),
                         start, rpm)
    _, no_drag = _fly_both("pybullet-aero", AnalyticalModel(effects=("ground_effect", "damping")), start, rpm)
    assert np.abs(no_ge[:, 0] - sim_pos[:, 0]).max() > 1e-2
    assert np.abs(no_drag[:, 1:] - sim_pos[:, 1:]).max() > 1e-3


def test_substeps_one_is_a_different_but_close_model(params):
    start = _start([[0.0, 0.0, 1.0], [1.0, 1.0, 1.5], [2.0, 0.0, 2.0]], [0.0, 1.0, -2.0],
                   [[0.0, 0.0, 0.0], [1.0, -0.5, 0.2], [0.0, 1.5, 0.0]])
    x0 = torch.as_tensor(start.as_array())
    rpm = torch.as_tensor(_noisy_rpm(params, 12, 3)).transpose(0, 1)  # 0.25 s
    with torch.no_grad():
        fine = AnalyticalModel(substeps=5).rollout(x0, rpm)
        coarse = AnalyticalModel(substeps=1).rollout(x0, rpm)
    err = (fine[..., 0:3] - coarse[..., 0:3]).norm(dim=-1).max().item()
    assert 1e-6 < err < 0.01  # measured ≈ 1.3 mm


# -- normalisation ---------------------------------------------------------------------------------


@pytest.fixture
def channels():
    g = torch.Generator().manual_seed(1)
    return torch.randn(500, 4, generator=g) * torch.tensor([1.0, 100.0, 1e-3, 5.0]) + torch.tensor(
        [5.0, -200.0, 0.01, 0.0])


def test_affine_minmax(channels):
    norm = Affine(4).fit(channels, "minmax")
    y = norm(channels)
    torch.testing.assert_close(y.min(0).values, -torch.ones(4), rtol=0, atol=1e-5)
    torch.testing.assert_close(y.max(0).values, torch.ones(4), rtol=0, atol=1e-5)
    torch.testing.assert_close(norm.inverse(y), channels, rtol=1e-5, atol=1e-6)


def test_affine_standard(channels):
    norm = Affine(4).fit(channels, "standard")
    y = norm(channels)
    torch.testing.assert_close(y.mean(0), torch.zeros(4), rtol=0, atol=1e-4)
    torch.testing.assert_close(y.std(0), torch.ones(4), rtol=0, atol=1e-4)
    torch.testing.assert_close(norm.inverse(y), channels, rtol=1e-5, atol=1e-6)
    with pytest.raises(ConfigError, match="mode"):
        Affine(4).fit(channels, "robust")


def test_affine_constant_channel_stays_finite():
    x = torch.ones(10, 2)
    y = Affine(2).fit(x, "standard")(x)
    assert torch.isfinite(y).all()


# -- training --------------------------------------------------------------------------------------


def test_transitions_and_windows_stay_within_one_drone(explicit_ds):
    df = explicit_ds.split("train")
    x, u, nx = transitions(df)
    assert x.shape[1:] == nx.shape[1:] == (13,) and u.shape[1:] == (4,)
    assert len(x) == len(df) - df.groupby(["episode", "drone"]).ngroups
    xs, us = windows(df, 10, stride=5)
    assert xs.shape[1:] == (11, 13) and us.shape[1:] == (10, 4) and len(xs) > 0
    steps = (xs[:, 1:, 0:3] - xs[:, :-1, 0:3]).norm(dim=-1)
    assert steps.max() < 0.2  # no jump to another drone inside a window


@pytest.mark.parametrize("kind", KINDS)
def test_tiny_training_lowers_validation_loss(kind, trained):
    model, hist, _ = trained[kind]
    assert not model.training
    one = hist[hist["phase"] == "one-step"]
    assert len(one) >= 2
    assert np.isfinite(hist["val_loss"]).all()
    assert one["val_loss"].iloc[-1] < one["val_loss"].iloc[0]
    if kind == "mlp-residual":
        assert (hist["phase"] == "rollout").sum() >= 2  # fine-tuning ran


def test_residual_beats_analytical_one_step_on_aero_data(trained, aero_ds):
    """Even a tiny training learns part of the drag/damping the analytical model lacks."""
    val = aero_ds.split("val")
    res = one_step_mse(trained["mlp-residual"][0], val)
    ana = one_step_mse(AnalyticalModel(), val)
    assert sum(res[c] for c in ("ax", "ay", "az")) < sum(ana[c] for c in ("ax", "ay", "az"))


def test_train_config_errors():
    with pytest.raises(ConfigError, match="optimizer"):
        TrainConfig(optimizer="sgd")
    with pytest.raises(ConfigError, match="batch_size"):
        TrainConfig(batch_size=0)
    with pytest.raises(ConfigError, match="not learned"):
        TrainConfig.default("analytical")


# -- checkpoints -----------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_save_load_round_trip(kind, trained, aero_ds, tmp_path, params):
    model, hist, cfg = trained[kind]
    path = save_model(tmp_path / f"{kind}.pt", model, aero_ds, cfg, hist)
    loaded = load_model(path, dataset_hash=aero_ds.hash, model_config=model.cfg)
    assert not loaded.training and loaded.cfg == model.cfg
    x, rpm = _random_inputs((64,), params, seed=3)
    with torch.no_grad():
        assert torch.equal(loaded(x, rpm), model(x, rpm))
    assert len(loaded.train_history) == len(hist)
    assert not list(tmp_path.glob(".*tmp*"))  # atomic write left nothing behind


def test_load_refuses_mismatches(trained, aero_ds, tmp_path):
    model, hist, cfg = trained["mlp-paper"]
    path = save_model(tmp_path / "m.pt", model, aero_ds, cfg, hist)
    with pytest.raises(ConfigError, match="dataset"):
        load_model(path, dataset_hash="0" * 64)
    with pytest.raises(ConfigError, match="model config"):
        load_model(path, model_config=dataclasses.replace(model.cfg, hidden=32))
    with pytest.raises(ConfigError, match="model config"):
        load_model(path, model_config=MLPConfig.default("mlp-residual"))
    with pytest.raises(ConfigError, match="does not exist"):
        load_model(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="not a readable checkpoint"):
        load_model(tmp_path / "junk.pt")
    torch.save({"kind": "mlp-paper"}, tmp_path / "partial.pt")
    with pytest.raises(ConfigError, match="lacks"):
        load_model(tmp_path / "partial.pt")


# -- prediction error ------------------------------------------------------------------------------


def test_prediction_error_rows(trained, aero_ds):
    test = aero_ds.split("test")
    for model in (trained["mlp-paper"][0], trained["mlp-residual"][0], AnalyticalModel(), oracle()):
        pe = prediction_error(model, test)
        assert list(pe["horizon_s"]) == list(HORIZONS_S) == [0.1, 0.25, 0.5, 1.0]
        assert np.isfinite(pe[["pos_err_m", "att_err_rad"]].to_numpy()).all()
        assert (pe["n_windows"] > 0).all()
    ora = prediction_error(oracle(), test).set_index("horizon_s")
    ana = prediction_error(AnalyticalModel(), test).set_index("horizon_s")
    assert ora.loc[1.0, "pos_err_m"] < 1e-4 < ana.loc[1.0, "pos_err_m"]


def test_analytical_prediction_error_on_explicit_data(explicit_ds):
    """float32 model against float64 data: measured ≈ 4e-7 m at 0.5 s, 2e-6 m at 1 s."""
    pe = prediction_error(AnalyticalModel(), explicit_ds.split("test")).set_index("horizon_s")
    assert pe.loc[0.5, "pos_err_m"] < 1e-4
    assert pe.loc[1.0, "pos_err_m"] < 1e-4
    assert (pe["att_err_rad"] < 1e-4).all()
    with pytest.raises(ConfigError, match="no window"):
        prediction_error(AnalyticalModel(), explicit_ds.split("test").iloc[:20])


def test_analytical_one_step_mse_on_explicit_data(explicit_ds):
    mse = one_step_mse(AnalyticalModel(), explicit_ds.df)
    assert set(mse) == {"ax", "ay", "az", "dwx", "dwy", "dwz"}
    assert max(mse.values()) < 1e-6  # measured ≤ 3e-10 (float32 rounding)


# -- the MPPI fast path ----------------------------------------------------------------------------


def _scrambled(name: str) -> torch.nn.Module:
    """A learned model whose batch-norm statistics and normalisers are far from identity."""
    model = _model(name)
    g = torch.Generator().manual_seed(1)
    for mod in model.net:
        if isinstance(mod, torch.nn.BatchNorm1d):
            mod.running_mean.copy_(torch.randn(mod.num_features, generator=g))
            mod.running_var.copy_(torch.rand(mod.num_features, generator=g) + 0.5)
            mod.weight.data.copy_(torch.randn(mod.num_features, generator=g))
            mod.bias.data.copy_(torch.randn(mod.num_features, generator=g))
    for norm in (model.in_norm, model.out_norm):
        norm.shift.copy_(torch.randn(norm.shift.shape, generator=g))
        norm.scale.copy_(torch.rand(norm.scale.shape, generator=g) * 3 + 0.1)
    return model.eval()


@pytest.mark.parametrize("name", MODELS)
def test_step_soa_matches_step(name, params):
    model = _scrambled(name) if name.startswith("mlp") else _model(name)
    x, rpm = _random_inputs((64,), params)
    with torch.no_grad():
        soa = torch.stack(model.step_soa(list(x.T), list(rpm.T)), -1)
        torch.testing.assert_close(soa, model.step(x, rpm), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", ["mlp-paper", "mlp-residual"])
def test_for_inference_is_the_same_function_without_batch_norm(name, params, tmp_path):
    model = _scrambled(name)
    fast = model.for_inference()
    assert isinstance(fast.net, FoldedMLP) and not list(fast.net.parameters())
    assert fast.for_inference() is fast
    x, rpm = _random_inputs((256,), params)
    with torch.no_grad():
        ref = model.predict(x, rpm)
        torch.testing.assert_close(fast.predict(x, rpm), ref, rtol=1e-4, atol=1e-4 * ref.abs().max().item())
        torch.testing.assert_close(fast.step(x, rpm), model.step(x, rpm), rtol=1e-4, atol=1e-4)
        # MPPI's layout runs the folded net feature-major (FoldedMLP.forward_fm): still the same function
        soa = torch.stack(fast.step_soa(list(x.T), list(rpm.T)), -1)
        torch.testing.assert_close(soa, model.step(x, rpm), rtol=1e-4, atol=1e-4)
    with pytest.raises(ConfigError, match="frozen"):
        fast.train()
    with pytest.raises(ConfigError, match="frozen"):
        save_model(tmp_path / "m.pt", fast, None, None)
    assert model.net.training is False and any(isinstance(m, torch.nn.BatchNorm1d) for m in model.net) == (
        name == "mlp-paper")  # the original is untouched


def test_fold_flushes_subnormal_weights():
    model = _model("mlp-residual")
    with torch.no_grad():
        model.net[2].weight[0, :5] = 1e-40  # float32 subnormals, as dead units leave them
    fast = model.for_inference()
    assert (fast.net.w1[:5, 0] == 0).all()  # stored transposed (in, out)
    assert not ((fast.net.w1.abs() < 1e-30) & (fast.net.w1 != 0)).any()


def test_folded_mlp_compiled_matches_eager(params):
    fast = _scrambled("mlp-paper").for_inference()
    x = torch.randn(512, 16) * 3
    x[:4] = 40.0  # saturated units
    with torch.no_grad():
        eager = fast.net(x)
        compiled = torch.compile(fast.net, dynamic=False)(x)
        fm = fast.net.forward_fm(x.T.contiguous()).T  # feature-major: W·x, bias and tanh in one pass
        fm_compiled = torch.compile(fast.net.forward_fm, dynamic=False)(x.T.contiguous()).T
    tol = {"rtol": 1e-5, "atol": 1e-5 * eager.abs().max().item()}
    torch.testing.assert_close(compiled, eager, **tol)
    torch.testing.assert_close(fm, eager, **tol)
    torch.testing.assert_close(fm_compiled, eager, **tol)


