"""Real-flight models: the motor filter, the least-squares fit on synthetic flights, the models, open loop."""

import numpy as np
import pytest
import torch

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import cf2x
from quadmppi.real import fit, learn, openloop
from quadmppi.real.flights import PWM_MAX, Flight
from quadmppi.real.study import StudyConfig, targets

TRUE = fit.FittedParams(tau=0.03, delay=0.02, kf=1.6, kfv=1.2, k1=1.2, drag_xy=0.4, drag_z=0.3, c_roll=18.0,
                        c_pitch=14.0, c_yaw=1.0, damp_xy=0.5, damp_z=0.2, bias=(0.3, -0.2, 0.02))


def synthetic_flight(params, seed, n=400, dt=0.01, vbat=3.7):
    """A flight simulated by FittedPhysics(params) under smooth PWM excitation around hover."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    v = vbat - 0.2 * t / t[-1]
    hover = np.array([params.hover_pwm(x) for x in v])
    exc = sum(0.012 * np.sin(2 * np.pi * rng.uniform(0.3, 3.0, 4) * t[:, None] + rng.uniform(0, 6.3, 4))
              for _ in range(3))
    pwm = np.clip(hover[:, None] * (1 + exc), 0, PWM_MAX)
    model = fit.FittedPhysics(params, dt).double()
    f0 = Flight(name=f"syn{seed}", family="circle", dt=dt, t=t, states=np.zeros((n, 13)), pwm=pwm, vbat=v,
                setpoint=np.zeros((n, 3)), gyro=np.zeros((n, 3)), airborne=np.ones(n, bool))
    u = torch.from_numpy(model.controls(f0))
    x = torch.tensor([0.0, 0.0, 1.0, 0, 0, 0, 1, *rng.normal(0, 0.3, 3), 0, 0, 0], dtype=torch.float64)
    xs = [x]
    with torch.no_grad():
        for k in range(n - 1):
            xs.append(model.step(xs[-1], u[k]))
    return Flight(name=f0.name, family="circle", dt=dt, t=t, states=torch.stack(xs).numpy(), pwm=pwm, vbat=v,
                  setpoint=np.zeros((n, 3)), gyro=np.zeros((n, 3)), airborne=np.ones(n, bool))


@pytest.fixture(scope="module")
def syn():
    return [synthetic_flight(TRUE, s, vbat=3.5 + 0.1 * s) for s in range(6)]


def test_lag_filter_delay_and_time_constant():
    pwm = np.zeros((100, 4))
    pwm[10:] = PWM_MAX
    p = fit.lag_filter(pwm, 0.01, 0.0, 0.03)
    assert p[12, 0] == 0 and p[13, 0] == 1  # a pure 3-step delay
    p = fit.lag_filter(pwm, 0.01, 0.05, 0.0)
    assert p[9, 0] == 0 and abs(p[10 + 5, 0] - (1 - np.exp(-6 * 0.01 / 0.05))) < 1e-9  # 63 % after ~τ


def test_fit_recovers_known_parameters_from_synthetic_flights(syn):
    got, table, grid = fit.fit_physics(syn, fit.FitConfig(n_boot=20))
    assert got.tau == TRUE.tau and got.delay == TRUE.delay
    for name, tol in (("drag_xy", 0.05), ("drag_z", 0.15), ("c_roll", 0.05), ("c_pitch", 0.05), ("c_yaw", 0.1),
                      ("damp_xy", 0.15), ("damp_z", 0.25)):
        assert getattr(got, name) == pytest.approx(getattr(TRUE, name), rel=tol), name
    assert np.allclose(got.bias, TRUE.bias, atol=0.03)
    for v in (3.4, 3.7, 4.0):  # the thrust law (kf, kfv, k1 together) at any voltage
        assert got.hover_pwm(v) == pytest.approx(TRUE.hover_pwm(v), rel=0.005)
    assert got.kv == pytest.approx(TRUE.kv, rel=0.15)
    row = table.set_index("parameter")
    assert row.loc["c_roll", "ci_lo"] <= row.loc["c_roll", "value"] <= row.loc["c_roll", "ci_hi"]
    assert set(table.columns) >= {"parameter", "value", "ci_lo", "ci_hi", "unit"}
    assert len(grid) == len(fit.FitConfig().taus) * len(fit.FitConfig().delays)


def test_fit_refuses_bad_configs():
    with pytest.raises(ConfigError, match="at least one training flight"):
        fit.fit_physics([])
    with pytest.raises(ConfigError, match="taus=.*must be non-empty and ≥ 0"):
        fit.FitConfig(taus=())
    with pytest.raises(ConfigError, match="tau=-0.1.*must be ≥ 0"):
        fit.FittedParams(**{**TRUE.__dict__, "tau": -0.1})
    with pytest.raises(ConfigError, match="StudyConfig.paper_epochs=0 must be an integer ≥ 1"):
        StudyConfig(paper_epochs=0)
    with pytest.raises(ConfigError, match="nan"):
        StudyConfig(stride_s=float("nan"))


def test_hover_of_the_nominal_and_fitted_models():
    p = cf2x()
    pwm = (p.hover_rpm - fit.PWM_TO_RPM[1]) / fit.PWM_TO_RPM[0]
    x = torch.tensor([[0.0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0]], dtype=torch.float64)
    nom = fit.NominalModel(0.01).double()
    nxt = nom.step(x, torch.as_tensor(fit.pwm_to_rpm(np.full((1, 4), pwm))))
    assert abs(nxt[0, 9].item()) < 1e-9  # no vertical speed gained at hover
    phys = fit.FittedPhysics(fit.FittedParams(**{**TRUE.__dict__, "bias": (0.0, 0.0, 0.0)}), 0.01).double()
    h = TRUE.hover_pwm(3.9)
    u = torch.tensor([[h / PWM_MAX] * 4 + [3.9] + [h / PWM_MAX] * 4], dtype=torch.float64)
    nxt = phys.step(x, u)
    assert abs(nxt[0, 9].item()) < 1e-12 and torch.allclose(nxt[0, 10:13], torch.zeros(3, dtype=torch.float64))


def test_open_loop_errors_and_constant_velocity_on_a_straight_line():
    n, dt = 300, 0.01
    t = np.arange(n) * dt
    st = np.zeros((n, 13))
    st[:, 0], st[:, 2], st[:, 6], st[:, 7] = 0.5 * t, 1.0, 1.0, 0.5
    f = Flight(name="line", family="star", dt=dt, t=t, states=st, pwm=np.full((n, 4), 50000.0), vbat=np.full(n, 3.7),
               setpoint=st[:, :3], gyro=np.zeros((n, 3)), airborne=np.ones(n, bool))
    cv = fit.ConstantVelocity(dt)
    e = openloop.horizon_errors([cv], [f], horizons=(0.01, 0.5, 1.0), stride_s=0.25)
    assert e["pos_err_m"].max() < 1e-6 and e["att_err_rad"].max() < 1e-6
    s = openloop.summarize(e)
    assert set(s["family"]) == {"star", "all"} and (s["n_windows"] == 8).all()
    v = openloop.vertical_acc_rmse([cv], [f])
    assert v.set_index("vbat_bin").loc["all", "rmse_m_s2"] == pytest.approx(0.0, abs=1e-6)
    r = openloop.replay([cv], f, segment_s=1.0)
    assert set(r["source"]) == {"measured", "setpoint", "constant-velocity"}


def test_residual_training_is_deterministic_and_bounded_by_counts(syn):
    phys = fit.FittedPhysics(TRUE, 0.01)
    cfg = learn.residual_config(epochs=2, rollout_iters=3, rollout_steps=5)
    a, ha = learn.train_residual(phys, syn[:3], syn[3:4], cfg, seed=0)
    b, hb = learn.train_residual(phys, syn[:3], syn[3:4], cfg, seed=0)
    for k, v in a.state_dict().items():
        assert torch.equal(v, b.state_dict()[k]), k
    assert (ha["phase"] == "one-step").sum() <= 2 and (ha["phase"] == "rollout").iloc[-1]
    paper, hp = learn.train_paper(syn[:3], syn[3:4], learn.paper_config(epochs=1), seed=0)
    assert len(hp) == 1 and paper.net_model.dt == 0.01
    x = torch.from_numpy(syn[4].states[:5].astype(np.float32))
    assert torch.isfinite(paper.step(x, torch.from_numpy(paper.controls(syn[4])[:5].astype(np.float32)))).all()


def test_targets_table():
    import pandas as pd

    rows = [{"model": m, "family": "all", "horizon_s": h, "pos_err_m_mean": v * h}
            for m, v in (("residual", 1.0), ("fitted-physics", 3.0), ("mlp-paper", 2.0)) for h in (0.1, 0.5)]
    t = targets(pd.DataFrame(rows)).iloc[0]
    assert t["reduction_vs_fitted"] == pytest.approx(2 / 3) and t["target_50pct_met"] and t["beats_paper_every_horizon"]


def test_the_true_model_explains_its_own_flights(syn):
    true = fit.FittedPhysics(TRUE, 0.01)
    r2 = openloop.one_step_r2([true], syn[:2]).set_index("channel")["r2"]
    assert (r2 > 0.999).all(), r2
    e = openloop.horizon_errors([true], syn[:2], horizons=(0.1, 1.0), stride_s=0.5)
    assert e["pos_err_m"].max() < 1e-3 and e["att_err_rad"].max() < 1e-3
    forced = openloop.horizon_errors([fit.ConstantVelocity(0.01)], syn[:2], horizons=(1.0,), force_attitude=True)
    free = openloop.horizon_errors([fit.ConstantVelocity(0.01)], syn[:2], horizons=(1.0,))
    assert np.allclose(forced["pos_err_m"], free["pos_err_m"])  # its position never depends on the attitude
    assert forced["att_err_rad"].max() < 1e-6
