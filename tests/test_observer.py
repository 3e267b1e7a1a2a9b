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
    m = quad_mppi(Biased(dv), MPPIConfig(K=8, T=4, ess=None, observer_gain=beta, nominal="plain"), n_episodes=2)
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
    m.keep([1])
    assert m.d.shape == (len(OBSERVED), 1)


def test_observer_options_are_checked():
    with pytest.raises(ConfigError, match="observer_gain"):
        MPPIConfig(observer_gain=1.0)
    with pytest.raises(ConfigError, match="observe="):
        MPPI(AnalyticalModel(P), quad_mppi(AnalyticalModel(P)).cost, MPPIConfig(observer_gain=0.5), 0.0, 1.0,
             [0.5] * 4)
    with pytest.raises(ConfigError, match="observer_gain > 0"):
        quad_mppi(AnalyticalModel(P)).update_estimate(np.zeros((1, 13)))


def test_the_estimate_cancels_a_steady_wind_that_the_model_lacks():
    # explicit physics with a steady 1.5 m/s wind along +x through the drag model: a hovering MPPI is
    # pushed ≈ 0.1 m downwind without the estimate; with it the offset goes, as a PID's integral removes it
    windy = Physics("explicit-wind", "explicit", effects=Effects(wind=Wind((1.5, 0.0, 0.0), gust=None)))
    tr = [Hover((0.0, 0.0, 1.0), 4.0)] * 4
    offset = []
    for beta in (0.0, 0.5):
        cfg = MPPIConfig(K=128, T=16, sigma=0.01, nominal="feedforward", noise_rho=0.8, du_weight=2.4,
                         observer_gain=beta)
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
    # the notebook's parameter defaults are the library's OURS (one definition, no drift)
    import ast
    import json
    from pathlib import Path

    from quadmppi.control.quad import OURS

    nb = json.loads((Path(__file__).parents[1] / "notebooks" / "03_evaluate.ipynb").read_text())
    cell = next(c for c in nb["cells"] if "parameters" in c["metadata"].get("tags", []))
    values = {t.id: ast.literal_eval(n.value) for n in ast.parse("".join(cell["source"])).body
              if isinstance(n, ast.Assign) for t in n.targets}
    for name in ("K", "T", "sigma", "ess", "nominal", "noise_rho", "du_weight", "observer_gain"):
        assert values[name] == getattr(OURS, name), name


def test_error_estimate_of_another_model_per_drone_index():
    # the feed-forward's estimate (against the analytical physics) follows drones by index as a batch shrinks
    from quadmppi.control.mppi import ErrorEstimate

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
