"""The model-error estimate ("offset-free" MPPI) and the flat reference re-solved for it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from quadmppi.control import quad_mppi
from quadmppi.control.feedforward import FlatPlan, feedforward_rpm, wrench_matrix
from quadmppi.control.mppi import MPPI, MPPIConfig
from quadmppi.control.quad import OBSERVED, position_weight
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, cf2x
from quadmppi.evaluation.runner import evaluate
from quadmppi.models.analytical import AnalyticalModel
from quadmppi.sim.effects import Effects, Wind
from quadmppi.sim.physics import Physics
from quadmppi.tasks.trajectories import Figure8, Hover, reference

P = cf2x()


class Biased:
    """The analytical model with a known error: every step it adds ``dv`` (m/s) to the velocity."""

    def __init__(self, dv: tuple[float, float, float]) -> None:
        self.m, self.dv = AnalyticalModel(P), dv

    def step_soa(self, s, u):
        out = self.m.step_soa(s, u)
        return [o + self.dv[i - 7] if 7 <= i <= 9 else o for i, o in enumerate(out)]


def test_flat_plan_without_offsets_is_the_reference_and_the_feedforward():
    trajs = [Figure8((0.0, 0.0, 1.0), 0.8, 1.0), Hover((1.0, 2.0, 0.5), 2.0, yaw=0.3)]
    t = np.arange(60) * DT_CTRL
    plan = FlatPlan(trajs, t, P)
    ref, ff = plan.window(10, 16, np.array([1, 0]), np.zeros((2, 3)), np.zeros((2, 3)))
    assert ref.shape == (2, 16, 12) and ff.shape == (2, 16, 4)
    want_ref = np.stack([reference(tr, t[11:27]) for tr in (trajs[1], trajs[0])])
    np.testing.assert_allclose(ref, want_ref, atol=1e-12)
    want_ff = np.swapaxes(feedforward_rpm([trajs[1], trajs[0]], t[10:26], P), 0, 1)
    np.testing.assert_allclose(ff, want_ff, rtol=1e-12)
    with pytest.raises(ConfigError, match="window"):
        plan.window(50, 16, np.array([0]), np.zeros((1, 3)), np.zeros((1, 3)))


def test_flat_plan_tilts_against_a_known_disturbance():
    # the world pushes +1 m/s² along x at hover: the drone must tilt its thrust to −x (pitch −atan(1/g))
    plan = FlatPlan([Hover((0.0, 0.0, 1.0), 2.0)], np.arange(20) * DT_CTRL, P)
    ref, ff = plan.window(0, 4, np.array([0]), np.array([[1.0, 0.0, 0.0]]), np.zeros((1, 3)))
    np.testing.assert_allclose(ref[0, :, 4], -np.arctan(1.0 / P.gravity), atol=1e-12)
    np.testing.assert_allclose(ref[0, :, [3, 5]], 0.0, atol=1e-12)
    wrench = ff[0] ** 2 @ wrench_matrix(P).T  # [f, τ] of each step
    np.testing.assert_allclose(wrench[:, 0], P.mass * np.hypot(1.0, P.gravity), rtol=1e-10)
    # an unmodelled angular acceleration α is cancelled by the torque −J·α
    alpha = np.array([[2.0, -1.0, 0.5]])
    _, ff = plan.window(0, 4, np.array([0]), np.zeros((1, 3)), alpha)
    wrench = ff[0] ** 2 @ wrench_matrix(P).T
    np.testing.assert_allclose(wrench[:, 1:], np.repeat(-np.asarray(P.inertia) * alpha, 4, 0), rtol=1e-9)


def test_the_estimate_converges_to_a_constant_model_error():
    # the truth is the analytical model; the controller's model adds dv per step, so x − f(x, u) = −dv
    dv = (0.003, -0.002, 0.001)
    beta = 0.5
    m = quad_mppi(Biased(dv), MPPIConfig(K=8, T=4, ess=None, error_gain=beta, nominal="plain"), n_episodes=2)
    truth = AnalyticalModel(P)
    x = torch.tensor([[0, 0, 1, 0, 0, 0, 1, 0.5, 0, 0, 0, 0, 0]] * 2, dtype=torch.float32)
    for _ in range(25):
        d = m.update_estimate(x).clone()
        u = torch.as_tensor(m.command(x, torch.zeros(2, 4, 12)), dtype=torch.float32)
        x = torch.stack(truth.step_soa([c[:, None] for c in x.unbind(1)], [c[:, None] for c in u.unbind(1)]),
                        1)[..., 0]
    # after n steps the estimate has (1 − β)^n of its start (zero) left
    np.testing.assert_allclose(d[:3].numpy(), -np.asarray(dv)[:, None].repeat(2, 1), atol=2e-5)
    np.testing.assert_allclose(d[3:].numpy(), 0.0, atol=2e-5)
    m.retain_episodes([1])
    assert m.d.shape == (len(OBSERVED), 1)


def test_error_estimate_options_are_checked():
    with pytest.raises(ConfigError, match="error_gain"):
        MPPIConfig(error_gain=1.0)
    with pytest.raises(ConfigError, match="observe="):
        MPPI(AnalyticalModel(P), quad_mppi(AnalyticalModel(P)).cost, MPPIConfig(error_gain=0.5), 0.0, 1.0,
             [0.5] * 4)
    with pytest.raises(ConfigError, match="error_gain > 0"):
        quad_mppi(AnalyticalModel(P)).update_estimate(np.zeros((1, 13)))


def test_the_estimate_cancels_a_steady_wind_that_the_model_lacks():
    # explicit physics with a steady 1.5 m/s wind along +x through the drag model: a hovering MPPI is
    # pushed ≈ 0.1 m downwind without the estimate; with it the offset goes, as a PID's integral removes it
    windy = Physics("explicit-wind", "explicit", effects=Effects(wind=Wind((1.5, 0.0, 0.0), gust=None)))
    tr = [Hover((0.0, 0.0, 1.0), 4.0)] * 4
    offset = []
    for beta in (0.0, 0.5):
        cfg = MPPIConfig(K=128, T=16, sigma=0.01, nominal="feedforward", noise_rho=0.8, du_weight=2.4,
                         error_gain=beta)
        res = evaluate(windy, "mppi", tr, model=AnalyticalModel(P), mppi_cfg=cfg, progress=False)
        last = res.flight.t > 2.0  # the last 2 s, after the transient
        offset.append(float(res.flight.pos[last, :, 0].mean()))  # mean downwind position (m)
    assert offset[0] > 0.05, offset
    assert abs(offset[1]) < 0.2 * offset[0], offset


def test_rate_weight_is_relative_to_the_position_weights():
    assert position_weight("controlled") == pytest.approx(1250 / 3)
    m = quad_mppi(AnalyticalModel(P), MPPIConfig(du_weight=2.4), q="aggressive")
    assert m.cfg.du_weight == pytest.approx(60.0)
    assert quad_mppi(AnalyticalModel(P), MPPIConfig(du_weight=2.4)).cfg.du_weight == pytest.approx(1000.0)


def test_notebook_03_flies_our_mppi():
    # the notebook's parameter defaults are the library's EXTENDED_MPPI (one definition, no drift)
    import ast
    import json
    from pathlib import Path

    from quadmppi.control.quad import EXTENDED_MPPI

    nb = json.loads((Path(__file__).parents[1] / "notebooks" / "03_evaluate.ipynb").read_text())
    cell = next(c for c in nb["cells"] if "parameters" in c["metadata"].get("tags", []))
    values = {t.id: ast.literal_eval(n.value) for n in ast.parse("".join(cell["source"])).body
              if isinstance(n, ast.Assign) for t in n.targets}
    for name in ("K", "T", "sigma", "ess", "nominal", "noise_rho", "du_weight", "error_gain", "error_slope",
                 "error_gain_min", "sigma_floor", "sigma_full_error"):
        assert values[name] == getattr(EXTENDED_MPPI, name), name


def test_error_estimate_of_another_model_per_drone_index():
    # the feed-forward's estimate (against the analytical physics) follows drones by index as a batch shrinks
    from quadmppi.control.error_estimate import ErrorEstimate

    est = ErrorEstimate(Biased((0.002, 0.0, -0.001)), OBSERVED, 0.5, 3)
    truth = AnalyticalModel(P)
    x = torch.tensor([[0, 0, 1, 0, 0, 0, 1, 0.2, 0, 0, 0, 0, 0]] * 3, dtype=torch.float32)
    u = torch.full((3, 4), P.hover_rpm)
    idx = np.arange(3)
    assert torch.equal(est.update(x, idx), torch.zeros(6, 3))  # nothing applied yet: no estimate
    for k in range(20):
        if k == 10:
            idx = np.array([0, 2])  # drone 1 is done; the others keep their estimates
        est.applied(x[idx], u[idx], idx)
        nxt = torch.stack(truth.step_soa([c[:, None] for c in x.unbind(1)], [c[:, None] for c in u.unbind(1)]),
                          1)[..., 0]
        x = nxt
        d = est.update(x[idx], idx)
    np.testing.assert_allclose(d[:3].numpy(), np.array([[-0.002] * 2, [0.0] * 2, [0.001] * 2]), atol=1e-5)
    with pytest.raises(ConfigError, match="gain"):
        ErrorEstimate(AnalyticalModel(P), OBSERVED, 0.0, 1)


def test_the_slope_regression_recovers_a_linear_error_and_believes_only_damping():
    from quadmppi.control.error_estimate import SLOPE_MIN, SlopeEstimate

    z = 10.0 * np.sin(np.arange(400) / 7.0)  # a component swinging ±10: var(z) ≈ 50 ≫ the ridge
    est = SlopeEstimate(0.02, 3, 2)
    ok = torch.tensor([True, False])  # drone 1 never reports: it keeps its empty state
    for zk in z:
        zz = torch.full((3, 2), zk)
        e = torch.stack([0.01 - 0.05 * zz[0], 0.02 + 0.05 * zz[1], -0.001 - 1.0 * zz[2]])  # damping, gain, too steep
        est.update(zz, e, ok)
    c = est.slope
    assert c[0, 0].item() == pytest.approx(-0.05, abs=1e-4)
    assert c[1, 0].item() == 0.0  # an error growing with the state is not believed
    assert c[2, 0].item() == pytest.approx(SLOPE_MIN)  # clipped (float32)
    assert torch.equal(c[:, 1], torch.zeros(3)) and not est.started[1]
    # a constant component gives no slope, whatever its error; the first update only sets the means
    flat = SlopeEstimate(0.02, 1, 1)
    for _ in range(50):
        flat.update(torch.tensor([[2.0]]), torch.tensor([[-0.3]]), torch.tensor([True]))
    assert flat.slope.item() == 0.0 and flat.stats[0].item() == pytest.approx(2.0)
    flat.select(torch.tensor([0]))
    assert flat.stats.shape == (4, 1, 1)
    with pytest.raises(ConfigError, match="rate"):
        SlopeEstimate(0.0, 1, 1)
    # an inactive component keeps its regression but contributes no slope
    part = SlopeEstimate(0.02, 2, 1, active=[True, False])
    for zk in z:
        part.update(torch.full((2, 1), zk), torch.full((2, 1), -0.05 * zk), torch.tensor([True]))
    assert part.slope[0, 0].item() == pytest.approx(-0.05, abs=1e-4) and part.slope[1, 0].item() == 0.0
    with pytest.raises(ConfigError, match="active"):
        SlopeEstimate(0.02, 2, 1, active=[True])


def test_only_the_velocities_get_a_slope_on_the_quadcopter():
    from quadmppi.control.error_estimate import sloped_mask
    from quadmppi.control.quad import SLOPED

    m = quad_mppi(AnalyticalModel(P), MPPIConfig(error_gain=0.5, error_slope=0.02))
    assert SLOPED == (7, 8, 9) and m.slope.active[:, 0].tolist() == [True] * 3 + [False] * 3
    assert sloped_mask(OBSERVED, None) == [True] * 6
    with pytest.raises(ConfigError, match=r"\[3\] are not in observe"):
        sloped_mask(OBSERVED, (3, 7))


class Damped:
    """The analytical model plus a linear damping of the velocity: v' = f(x, u)_v − k·v (v at the step's start)."""

    def __init__(self, k: float) -> None:
        self.m, self.k = AnalyticalModel(P), k

    def step_soa(self, s, u):
        out = self.m.step_soa(s, u)
        return [o - self.k * s[i] if 7 <= i <= 9 else o for i, o in enumerate(out)]


@pytest.mark.parametrize("compile", [False, True])
def test_a_sloped_estimate_rolls_out_the_damping_the_model_lacks(compile):
    # d + c·(z − z₀) with d = −k·z₀ and c = −k turns the lacking model's rollout into the damped one's
    k = 0.03
    cfg = MPPIConfig(K=16, T=6, ess=None, error_gain=0.5, error_slope=0.05, nominal="plain")
    lacking = quad_mppi(AnalyticalModel(P), cfg, compile=compile)
    exact = quad_mppi(Damped(k), MPPIConfig(K=16, T=6, ess=None, nominal="plain"), compile=compile)
    x0 = torch.tensor([[0.1, -0.2, 1.0, 1, 0, 0, 0, 1.5, -0.8, 0.3, 0.4, -0.2, 0.1]], dtype=torch.float32)
    v = P.hover_rpm * (1 + 0.05 * torch.randn(6, 4, 1, 16, generator=torch.Generator().manual_seed(3)))
    ref = torch.zeros(1, 6, 12)
    ref[..., :3] = x0[:, None, :3]  # hold the start position: the cost measures the dynamics, not a far target
    lacking.d = torch.cat([-k * x0[:, 7:10].T, torch.zeros(3, 1)])  # the error now, per observed component
    lacking.slope.stats[2] = 1e6  # var z, with cov(z, e) = −k·var z: slope −k on the velocities, 0 on the rates
    lacking.slope.stats[3] = torch.tensor([[-k * 1e6]] * 3 + [[0.0]] * 3)
    assert lacking.slope.slope[:3].numpy() == pytest.approx(-k, rel=1e-6)
    want = exact.rollout_costs(x0, v, ref).numpy()
    sloped = lacking.rollout_costs(x0, v, ref).numpy()
    np.testing.assert_allclose(sloped, want, rtol=1e-6)  # within 0.1 of ≈ 7e4 (float32)
    # without its slope the constant estimate rolls out another, wrong, trajectory (≈ 13 cost units off)
    lacking.slope.stats.zero_()
    constant = lacking.rollout_costs(x0, v, ref).numpy()
    assert np.abs(constant - want).min() > 5.0


def test_the_sloped_estimate_learns_a_damping_in_closed_loop():
    # flown against the damped truth, the estimate's velocity slopes converge to −k
    k = 0.02
    m = quad_mppi(AnalyticalModel(P), MPPIConfig(K=8, T=4, ess=None, error_gain=0.5, error_slope=0.05,
                                                 nominal="plain"), n_episodes=1)
    truth = Damped(k)
    x = torch.tensor([[0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0]], dtype=torch.float32)
    for j in range(200):
        m.update_estimate(x)
        m.command(x, torch.zeros(1, 4, 12))
        # the velocity is driven along a known path (the test is about the estimator, not tracking); swinging
        # ±3 m/s, var ≈ 4.5 (m/s)², so the ridge shrinks the slope by only ≈ 1 %
        x[0, 7:10] = torch.tensor([3 * np.sin(j / 6), 3 * np.cos(j / 9), 3 * np.sin(j / 4)])
        nxt = truth.step_soa([c[:, None] for c in x.unbind(1)], [torch.full((1, 1), P.hover_rpm)] * 4)
        m._x_prev, m._u_prev = x.clone(), torch.full((1, 4), P.hover_rpm)
        x = torch.stack(nxt, 1)[..., 0]
    np.testing.assert_allclose(m.slope.slope[:3, 0].numpy(), -k, rtol=0.05)
    np.testing.assert_allclose(m.slope.slope[3:, 0].numpy(), 0.0, atol=1e-6)
    m.retain_episodes([0])
    assert m.slope.stats.shape == (4, len(OBSERVED), 1)


def test_flat_plan_offsets_per_step_equal_constant_offsets_step_by_step():
    plan = FlatPlan([Figure8((0.0, 0.0, 1.0), 0.8, 1.0)], np.arange(40) * DT_CTRL, P)
    da = np.array([[[0.1 * t, -0.05, 0.02 * t] for t in range(5)]])  # (1, T, 3)
    dw = np.array([[[0.0, 0.3 * t, -0.1] for t in range(5)]])
    ref, ff = plan.window(3, 5, np.array([0]), da, dw)
    for t in range(5):
        r1, f1 = plan.window(3, 5, np.array([0]), da[:, t], dw[:, t])
        np.testing.assert_allclose(ref[0, t], r1[0, t], atol=1e-12)
        np.testing.assert_allclose(ff[0, t], f1[0, t], rtol=1e-12)
    with pytest.raises(ConfigError, match="acc_offset has shape"):
        plan.window(3, 5, np.array([0]), np.zeros((1, 4, 3)), dw)


def test_slope_options_are_checked():
    with pytest.raises(ConfigError, match="error_slope"):
        MPPIConfig(error_gain=0.5, error_slope=1.0)
    with pytest.raises(ConfigError, match="needs error_gain"):
        MPPIConfig(error_slope=0.05)


def test_the_slope_takes_out_the_damping_error_on_pybullet_polygons():
    # PyBullet damps a = −0.04·v·(1 + |v|), which the analytical model lacks: on min-snap polygons, whose velocity
    # turns at every corner, a constant estimate lags; the slope rolls the damping out along the horizon
    from quadmppi.tasks.generalisation import gen_tasks

    trs = [t.trajectory() for t in gen_tasks(8, "tune") if t.shape == "polygon"]
    assert len(trs) == 2
    err = {}
    for slope in (0.0, 0.02):
        cfg = MPPIConfig(K=256, T=16, sigma=0.01, nominal="feedforward", noise_rho=0.8, du_weight=2.4,
                         error_gain=0.5, error_slope=slope)
        res = evaluate("pybullet", "mppi", trs, model=AnalyticalModel(P), mppi_cfg=cfg, progress=False)
        err[slope] = res.episodes.pos_err.to_numpy()
    assert (err[0.02] < 0.8 * err[0.0]).all(), err
