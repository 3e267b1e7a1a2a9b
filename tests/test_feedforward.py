"""Feed-forward RPM from flatness, the warm-started MPPI, coloured noise and the control-rate cost."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest
import torch

from quadmppi.control import quad_mppi
from quadmppi.control.feedforward import FlatPlan, feedforward_rpm, mix, within_thrust, wrench_matrix
from quadmppi.control.mppi import MPPIConfig
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, cf2x
from quadmppi.core.state import DroneState
from quadmppi.evaluation.runner import evaluate
from quadmppi.models.analytical import AnalyticalModel
from quadmppi.sim import make_sim
from quadmppi.sim.explicit import motor_wrench
from quadmppi.sim.rollout import fly
from quadmppi.tasks.trajectories import Figure8, Hover, TrajectorySample

P = cf2x()


@dataclass(frozen=True)
class ConstAcc:
    """p = ½·a·t², a constant acceleration from rest (the flatness thrust is m‖a + g e_z‖)."""

    a: tuple[float, float, float]
    duration: float = 2.0

    def sample(self, t):
        t = np.asarray(t, float)[:, None]
        a = np.asarray(self.a)[None]
        m = t.shape[0]
        return TrajectorySample(0.5 * a * t**2, a * t, np.repeat(a, m, 0), np.zeros((m, 3)), np.zeros(m), np.zeros(m))


def test_hover_reference_gives_hover_rpm_exactly():
    rpm = feedforward_rpm([Hover((0.0, 0.0, 1.0), 1.0)], np.arange(5) * DT_CTRL, P)
    assert rpm.shape == (5, 1, 4)
    np.testing.assert_allclose(rpm, P.hover_rpm, rtol=1e-12)


def test_mix_inverts_the_motor_model():
    rng = np.random.default_rng(0)
    thrust = P.weight * rng.uniform(0.8, 1.5, 20)
    torque = rng.normal(0, 1e-5, (20, 3))
    rpm = mix(thrust, torque, P)
    f, tau = motor_wrench(P, rpm)
    np.testing.assert_allclose(f, thrust, rtol=1e-10)
    np.testing.assert_allclose(tau, torque, atol=1e-15)
    np.testing.assert_allclose(wrench_matrix(P) @ rpm[0] ** 2, np.r_[thrust[0], torque[0]], rtol=1e-9, atol=1e-15)


def test_constant_acceleration_gives_the_flatness_thrust_and_no_torque():
    a = (1.5, -0.5, 2.0)
    rpm = feedforward_rpm([ConstAcc(a)], np.array([0.2, 0.5]), P)[:, 0]
    f, tau = motor_wrench(P, rpm)
    want = P.mass * np.linalg.norm(np.asarray(a) + [0, 0, P.gravity])
    np.testing.assert_allclose(f, want, rtol=1e-12)
    np.testing.assert_allclose(tau, 0.0, atol=1e-15)
    assert want > P.weight * 1.2  # the test means something: far from hover thrust


def test_feedforward_torque_follows_eulers_equation():
    tr = Figure8((0.0, 0.0, 1.0), 1.0, 1.2)
    t = np.array([1.0, 2.5])
    rpm = feedforward_rpm([tr], t, P)[:, 0]
    _, tau = motor_wrench(P, rpm)
    from quadmppi.tasks.trajectories import flat_body_rates

    s0, s1 = tr.sample(t), tr.sample(t + DT_CTRL)
    w0 = flat_body_rates(s0.acc, s0.jerk, s0.yaw, s0.yaw_rate)
    w1 = flat_body_rates(s1.acc, s1.jerk, s1.yaw, s1.yaw_rate)
    J, w = np.asarray(P.inertia), 0.5 * (w0 + w1)
    np.testing.assert_allclose(tau, J * (w1 - w0) / DT_CTRL + np.cross(w, J * w), rtol=1e-9, atol=1e-14)
    assert np.abs(tau).max() > 1e-6


def test_noise_free_warm_started_mppi_flies_the_feedforward_exactly():
    """σ = 0: every sample is the nominal, so MPPI commands u_ff and the flight is the open-loop one."""
    tr = Figure8((0.0, 0.0, 1.0), 0.8, 1.0)
    cfg = MPPIConfig(K=8, T=6, sigma=0.0, nominal="feedforward", ess=None)
    res = evaluate("explicit", "mppi", [tr], model=AnalyticalModel(P), mppi_cfg=cfg, progress=False, tail_s=0.0)
    n = res.flight.rpm.shape[0] - 1  # the last step leaves the metrics window: the drone hovers on
    ff = feedforward_rpm([tr], np.arange(n) * DT_CTRL, P).astype(np.float32).astype(float)  # MPPI's float32
    np.testing.assert_array_equal(res.flight.rpm[:n], ff)
    sim = make_sim("explicit", 1)
    s0 = tr.sample(np.zeros(1))
    open_loop = fly(sim, DroneState.hover(s0.pos, s0.yaw), lambda k, s: ff[k], n)
    np.testing.assert_allclose(res.flight.pos[: n + 1], open_loop.pos, rtol=0, atol=1e-12)
    # the feed-forward error alone: a few mm over the first second of the exact model
    err = np.linalg.norm(res.flight.pos[:, 0] - res.ref[:, 0, :3], axis=-1)
    assert err[: int(1 / DT_CTRL)].max() < 5e-3


def test_feedforward_nominal_needs_u_ff_and_the_plain_one_refuses_it():
    ff = quad_mppi(AnalyticalModel(P), MPPIConfig(K=4, T=3, nominal="feedforward", ess=None))
    plain = quad_mppi(AnalyticalModel(P), MPPIConfig(K=4, T=3, ess=None))
    x = DroneState.hover(np.array([[0.0, 0.0, 1.0]])).as_array()
    ref = np.zeros((1, 3, 12))
    with pytest.raises(ConfigError, match="u_ff is required"):
        ff.command(x, ref)
    with pytest.raises(ConfigError, match="u_ff is only used"):
        plain.command(x, ref, np.full((1, 3, 4), P.hover_rpm))
    with pytest.raises(ConfigError, match=r"u_ff \(1, 2, 4\)"):
        ff.command(x, ref, np.full((1, 2, 4), P.hover_rpm))
    with pytest.raises(ConfigError, match="nominal='hover' unknown"):
        MPPIConfig(nominal="hover")


@pytest.mark.parametrize("rho", [0.5, 0.9])
def test_coloured_noise_has_the_ar1_spectrum(rho):
    m = quad_mppi(AnalyticalModel(P), MPPIConfig(K=4000, T=64, sigma=0.1, noise_rho=rho, include_nominal=False))
    eps = m.sample_noise().numpy()[:, 0, 0, :]  # (T, K)
    std = 0.1 * P.hover_rpm
    np.testing.assert_allclose(eps.std(axis=1), std, rtol=0.08)  # stationary: σ at every step
    x = eps / std
    for lag in (1, 2, 4):
        np.testing.assert_allclose(np.mean(x[lag:] * x[:-lag]), rho**lag, atol=0.03)
    # the power spectrum of an AR(1) process: (1 − ρ²) / |1 − ρ e^{−iω}|²
    psd = np.mean(np.abs(np.fft.rfft(x, axis=0)) ** 2, axis=1) / x.shape[0]
    w = 2 * np.pi * np.fft.rfftfreq(x.shape[0])
    want = (1 - rho**2) / np.abs(1 - rho * np.exp(-1j * w)) ** 2
    band = slice(2, 20)  # away from the ends, where the finite window leaks
    np.testing.assert_allclose(psd[band], want[band], rtol=0.25)


def test_white_noise_default_is_unchanged_by_the_colour_option():
    a = quad_mppi(AnalyticalModel(P), MPPIConfig(K=16, T=5, seed=3, ess=None)).sample_noise()
    b = quad_mppi(AnalyticalModel(P), MPPIConfig(K=16, T=5, seed=3, noise_rho=0.0, ess=None)).sample_noise()
    assert torch.equal(a, b)
    x = a.numpy()[:, 0, 0, 1:]
    assert abs(np.corrcoef(x[1:].ravel(), x[:-1].ravel())[0, 1]) < 0.3


def test_rate_cost_by_hand():
    m = quad_mppi(AnalyticalModel(P), MPPIConfig(K=2, T=3, du_weight=2.0, ess=None), q=[1.0] * 3 + [0.0] * 9)
    h = P.hover_rpm
    v = torch.full((3, 4, 1, 2), h)
    v[1, 0, 0, 1] = h * 1.1  # sample 1: motor 0 up by 10 % of hover at step 1, back at step 2
    got = m.rate_cost(v)  # plain: the departures are the controls themselves
    np.testing.assert_allclose(got.numpy(), [[0.0, 2.0 * 2 * 0.1**2]], rtol=1e-5)


def test_rate_cost_makes_the_commands_smoother():
    tr = [Figure8((0.0, 0.0, 1.0), 0.8, 1.0)]
    du = []
    for w in (0.0, 50.0):
        cfg = MPPIConfig(K=64, T=8, sigma=0.05, nominal="feedforward", du_weight=w)
        res = evaluate("explicit", "mppi", tr, model=AnalyticalModel(P), mppi_cfg=cfg, progress=False,
                       max_duration_s=2.0)
        du.append(float(res.episodes.du_mean[0]))
    assert du[1] < 0.5 * du[0], du


@pytest.mark.parametrize("kw, match", [({"noise_rho": 1.0}, "noise_rho"), ({"noise_rho": -0.1}, "noise_rho"),
                                       ({"du_weight": -1.0}, "du_weight")])
def test_new_options_are_checked(kw, match):
    with pytest.raises(ConfigError, match=match):
        MPPIConfig(**kw)


def test_a_reference_beyond_the_thrust_is_planned_altitude_first():
    # 25 m/s² sideways at constant height needs ‖(25, 0, g)‖ = 26.9 m/s² of thrust; the CF2X gives 2.25·g = 22.05:
    # the plan keeps g vertically and √((2.25 g)² − g²) = g·√(2.25² − 1) = 19.75 m/s² sideways (g = 9.8), on full motors
    s = within_thrust(ConstAcc((25.0, 0.0, 0.0)).sample(np.array([0.3])), P)
    want = P.gravity * np.sqrt(P.thrust2weight**2 - 1)
    np.testing.assert_allclose(s.acc[0], [want, 0.0, 0.0], rtol=1e-12)
    assert abs(want - 19.75) < 0.01
    rpm = feedforward_rpm([ConstAcc((25.0, 0.0, 0.0))], np.array([0.3]), P)[0, 0]
    np.testing.assert_allclose(rpm, P.max_rpm, rtol=1e-9)  # the whole thrust, no torque left over
    f, _ = motor_wrench(P, rpm[None])
    tilt = np.degrees(np.arccos(P.weight / f[0]))  # the tilt whose vertical thrust still carries the weight
    np.testing.assert_allclose(tilt, np.degrees(np.arccos(1 / P.thrust2weight)), rtol=1e-9)
    # MPPI's re-solved plan follows the same cut: full motors, the reference attitude at that tilt
    plan = FlatPlan([ConstAcc((25.0, 0.0, 0.0))], np.arange(6) * DT_CTRL, P)
    ref, ff = plan.window(1, 3, np.array([0]), np.zeros((1, 3)), np.zeros((1, 3)))
    np.testing.assert_allclose(ff, P.max_rpm, rtol=1e-9)
    np.testing.assert_allclose(np.abs(ref[0, :, 3:5]).max(), np.arctan2(want, P.gravity), rtol=1e-9)
    # a climb beyond the thrust keeps the vertical demand at the limit and asks nothing sideways
    up = within_thrust(ConstAcc((3.0, 0.0, 15.0)).sample(np.array([0.3])), P)
    np.testing.assert_allclose(up.acc[0], [0.0, 0.0, P.thrust2weight * P.gravity - P.gravity], rtol=1e-12)


def test_a_reference_within_the_thrust_is_planned_as_it_is():
    s = ConstAcc((15.0, -4.0, 1.0)).sample(np.array([0.1, 0.7]))  # ‖(15, −4, 10.8)‖ = 18.9 < 22.1 m/s²
    assert within_thrust(s, P) is s
    near = ConstAcc((19.7, 0.0, 0.0)).sample(np.array([0.1]))  # just inside: untouched, not rounded
    assert within_thrust(near, P) is near


def test_every_reference_the_default_worlds_fly_is_within_their_thrust():
    # so Table 1, the generalisation and the slow family in the default worlds fly the unlimited plan, bit for bit;
    # crazyflow's weaker motors (thrust-to-weight 1.46) make two of the evaluation lines too fast
    from quadmppi.evaluation.runner import eval_tasks
    from quadmppi.sim import get_physics
    from quadmppi.sim.physics import PHYSICS_NAMES
    from quadmppi.tasks.generalisation import gen_tasks, slow_tasks
    from quadmppi.tasks.trajectories import stack_samples

    sets = [[t.trajectory() for t in eval_tasks(100, low_altitude=low)] for low in (False, True)]
    sets += [[g.trajectory() for g in draw(60, split)]
             for draw in (gen_tasks, slow_tasks) for split in ("report", "tune")]
    for trajs in sets:
        t = np.arange(0.0, max(tr.duration for tr in trajs) + 1.5, DT_CTRL / 2)
        s = stack_samples(trajs, t)
        for name in PHYSICS_NAMES:
            assert within_thrust(s, get_physics(name).params or P) is s, name
    crazyflow = replace(P, thrust2weight=1.4594)
    s = stack_samples(sets[0], np.arange(0.0, 3.0, DT_CTRL / 2))
    limited = within_thrust(s, crazyflow)
    over = np.flatnonzero((limited.acc != s.acc).any(axis=(0, 2)))
    assert 90 in over and len(over) == 2, over
