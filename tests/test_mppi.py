"""Tests of MPPI (quadmppi.control.mppi): convergence, seeding, bounds, crash term, batching, a plain
reference implementation, the ESS temperature, config validation and non-finite costs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from quadmppi.control import quad_mppi
from quadmppi.control.cost import (
    CRASH_COST,
    Q_PRESETS,
    RolloutCost,
    TrackingCost,
    TrackingCostConfig,
    crashed,
    quadratic_cost,
    soa_cost,
    state_error,
)
from quadmppi.control.mppi import MPPI, MPPIConfig, ess_temperature
from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import cf2x
from quadmppi.models.analytical import AnalyticalModel
from quadmppi.models.base import DynamicsModel

P = cf2x()
HOVER, MAX_RPM = P.hover_rpm, P.max_rpm
HALF_H = 0.5 * P.collision_height  # 0.0125 m
_TUNED = (400, 400, 800, 20, 20, 20, 20, 20, 20, 0.5, 0.5, 0.5)  # Q_PRESETS["hand-tuned"], written out
POINT_Q = (10.0, 10.0, 10.0, 0, 0, 0, 1.0, 1.0, 1.0, 0, 0, 0)


@pytest.fixture(scope="module")
def model():
    return AnalyticalModel(P)


def _state(pos=(0.0, 0.0, 1.0), rpy=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), ang_vel=(0.0, 0.0, 0.0)) -> torch.Tensor:
    q = rotations.rpy_to_quat(np.asarray(rpy, dtype=float))
    return torch.as_tensor(np.concatenate([pos, q, vel, ang_vel]), dtype=torch.float32)


def _ref(T: int, pos=(0.0, 0.0, 1.0), yaw: float = 0.0) -> torch.Tensor:
    r = torch.zeros(T, 12)
    r[:, 0:3] = torch.as_tensor(pos, dtype=torch.float32)
    r[:, 5] = yaw
    return r


class PointMass(DynamicsModel):
    """A double integrator in the flat 13-vector: a = (rpm[0:3] − hover)/hover · gain per axis."""

    name = "point-mass"
    dt = 1.0 / 48

    def __init__(self, gain: float = 20.0):
        super().__init__()
        self.gain = gain

    def step(self, x, rpm):
        a = (rpm[..., 0:3] - HOVER) / HOVER * self.gain
        v = x[..., 7:10] + a * self.dt
        p = x[..., 0:3] + v * self.dt
        q = torch.zeros_like(x[..., 3:7])
        q[..., 3] = 1.0
        return torch.cat([p, q, v, torch.zeros_like(v)], -1)


# -- 1. convergence on a double integrator ------------------------------------------------------
def test_point_mass_reaches_goal_and_cost_falls():
    m = PointMass()
    T = 20
    ctrl = quad_mppi(m, MPPIConfig(K=128, T=T, sigma=0.05, seed=1), q=POINT_Q)
    x = _state()[None]
    ref = _ref(T, pos=(1.0, 0.0, 1.0))[None]
    q = torch.as_tensor(POINT_Q, dtype=torch.float32)
    costs = []
    for _ in range(150):
        u = ctrl.command(x, ref)
        x = m.step(x, torch.as_tensor(u, dtype=torch.float32))
        costs.append(float(quadratic_cost(state_error(x, ref[:, 0]), q)[0]))
    assert torch.linalg.norm(x[0, 0:3] - ref[0, 0, 0:3]) < 0.03, x[0, 0:3]
    assert torch.linalg.norm(x[0, 7:10]) < 0.1
    assert costs[-1] < 0.01 * costs[0], (costs[0], costs[-1])
    assert np.mean(costs[-10:]) < np.mean(costs[:10])


# -- 2. seeding -----------------------------------------------------------------------------------
def _run_commands(model, seed, n=4, x=None):
    cfg = MPPIConfig(K=64, T=6, sigma=0.05, seed=seed)
    ctrl = quad_mppi(model, cfg, q="hand-tuned")
    x = _state(pos=(0.1, -0.1, 0.9), vel=(0.2, 0.0, 0.0))[None] if x is None else x
    ref = _ref(6)[None]
    out = []
    for _ in range(n):
        u = ctrl.command(x, ref)
        out.append(u)
        x = model.step(x, torch.as_tensor(u, dtype=torch.float32))
    return np.stack(out)


def test_same_seed_same_controls_different_seed_different(model):
    a, b, c = _run_commands(model, 3), _run_commands(model, 3), _run_commands(model, 4)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1.0
    # reset(seeds) restarts the noise stream: the same controller repeats itself
    ctrl = quad_mppi(model, MPPIConfig(K=64, T=6, seed=3), q="hand-tuned")
    x, ref = _state(pos=(0.1, -0.1, 0.9), vel=(0.2, 0.0, 0.0))[None], _ref(6)[None]
    first = ctrl.command(x, ref)
    ctrl.reset([3])
    np.testing.assert_array_equal(ctrl.command(x, ref), first)
    np.testing.assert_array_equal(first, a[0])


# -- 3. bounds ------------------------------------------------------------------------------------
F32_ULP = float(np.spacing(np.float32(MAX_RPM)))  # ≈ 0.002 RPM: float32 resolution at MAX_RPM


def _huge_sigma_commands(model, ess):
    T = 6
    # ess=None with a tiny λ: the action is (nearly) the single best sample, whose RPM sit on the bounds
    cfg = MPPIConfig(K=128, T=T, sigma=2.0, seed=0, ess=ess, lam=1e-3)
    ctrl = quad_mppi(model, cfg, q="hand-tuned")
    x = _state()[None]
    refs = [_ref(T, pos=(0.0, 0.0, 3.0))[None], _ref(T, pos=(0.0, 0.0, 0.2))[None], _ref(T, pos=(2.0, 0, 1))[None]]
    out = []
    for k in range(12):
        out.append(ctrl.command(x, refs[k % 3]))
        nom = ctrl.nominal
        assert (nom >= 0.0).all() and (nom <= MAX_RPM + F32_ULP).all()
    return np.concatenate(out)


@pytest.mark.parametrize("ess", [20.0, None], ids=["ess20", "lam-tiny"])
def test_rpm_within_bounds_with_huge_sigma(model, ess):
    u = _huge_sigma_commands(model, ess)
    assert np.isfinite(u).all()
    assert (u >= 0.0).all() and (u <= MAX_RPM + F32_ULP).all(), (u.min(), u.max())
    if ess is None:  # the bounds were really reached, so the clamp is what kept the RPM inside
        assert u.max() > MAX_RPM - 1.0 and u.min() < 1.0, (u.min(), u.max())


def test_rpm_never_exceeds_max_rpm_exactly(model):
    u = _huge_sigma_commands(model, None)
    assert (u >= 0.0).all() and (u <= MAX_RPM).all(), u.max() - MAX_RPM


# -- 4. the crash term --------------------------------------------------------------------------
def test_crash_cost_changes_the_cheaper_sample_per_sample(model):
    T = 10
    q = (0, 0, 100.0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    x0 = _state(pos=(0.0, 0.0, 0.05))[None]
    ref = _ref(T, pos=(0.0, 0.0, -1.0))[None]  # rewards going down
    v = torch.empty(T, 4, 1, 2)
    v[..., 0] = 0.0  # motors off: falls through the ground within ~4 steps
    v[..., 1] = HOVER  # holds 5 cm
    free = quad_mppi(model, MPPIConfig(K=2, T=T, ess=None), q=q, crash_cost=0.0)
    paid = quad_mppi(model, MPPIConfig(K=2, T=T, ess=None), q=q)
    s_free = free.rollout_costs(x0, v, ref)[0]
    s_paid = paid.rollout_costs(x0, v, ref)[0]
    assert s_free[0] < s_free[1]  # without the crash term the dive looks cheaper
    assert s_paid[0] > s_paid[1]  # with it the dive is the expensive one
    assert s_paid[1] == s_free[1]  # the non-crashing sample pays nothing
    # the dive pays CRASH_COST at every step from its first contact on, plus once more as terminal cost
    xs = model.rollout(x0[0], v[:, :, 0, 0])[1:]
    n_dead = int(torch.cumsum((xs[:, 2] < HALF_H).int(), 0).clamp(max=1).sum())
    assert 0 < n_dead < T
    torch.testing.assert_close(s_paid[0] - s_free[0], torch.tensor(CRASH_COST * (n_dead + 1)), rtol=1e-5, atol=0.5)
    # and the chosen control follows: the weights pick the hover sample only when crashes cost
    assert free.weights(s_free[None])[0, 0] > 0.5
    assert paid.weights(s_paid[None])[0, 1] > 0.5


# -- 5. batching ----------------------------------------------------------------------------------
def test_batched_equals_separate_runs(model):
    T, seeds = 6, [5, 6, 7]
    cfg = MPPIConfig(K=64, T=T)
    x = torch.stack([_state(), _state(pos=(0.3, 0.1, 0.7), rpy=(0.1, -0.05, 0.5), vel=(0.3, 0, -0.1)),
                     _state(pos=(-0.2, 0.4, 1.3), rpy=(0.0, 0.1, 3.1), ang_vel=(0.5, 0.0, 0.2))])
    ref = torch.stack([_ref(T, pos=(0.2, 0.0, 1.0)), _ref(T, pos=(0.3, 0.3, 0.8), yaw=0.3),
                       _ref(T, pos=(-0.2, 0.4, 1.0), yaw=-3.1)])
    batched = quad_mppi(model, cfg, q="hand-tuned", n_episodes=3, seeds=seeds)
    singles = [quad_mppi(model, cfg, q="hand-tuned", n_episodes=1, seeds=[s]) for s in seeds]
    for _ in range(3):
        ub = batched.command(x, ref)
        us = np.concatenate([c.command(x[e:e + 1], ref[e:e + 1]) for e, c in enumerate(singles)])
        np.testing.assert_allclose(ub, us, rtol=1e-5, atol=1e-2)
        assert np.abs(ub[0] - ub[1]).max() > 1.0  # the episodes really differ
        x = model.step(x, torch.as_tensor(ub, dtype=torch.float32))
    for e, c in enumerate(singles):
        np.testing.assert_allclose(batched.nominal[e].numpy(), c.nominal[0].numpy(), rtol=1e-5, atol=1e-2)


def test_retain_episodes_drops_episodes_and_the_rest_go_on_as_if_alone(model):
    T, seeds = 5, [3, 4, 5]
    cfg = MPPIConfig(K=48, T=T)
    x = torch.stack([_state(), _state(pos=(0.3, 0.1, 0.7), vel=(0.3, 0, -0.1)), _state(pos=(-0.2, 0.4, 1.3))])
    ref = torch.stack([_ref(T, pos=(0.2, 0.0, 1.0)), _ref(T, pos=(0.3, 0.3, 0.8)), _ref(T, pos=(-0.2, 0.4, 1.0))])
    batched = quad_mppi(model, cfg, q="hand-tuned", n_episodes=3, seeds=seeds)
    singles = [quad_mppi(model, cfg, q="hand-tuned", n_episodes=1, seeds=[s]) for s in seeds]
    for step in range(4):
        if step == 2:
            batched.retain_episodes([0, 2])
            x, ref, singles = x[[0, 2]], ref[[0, 2]], [singles[0], singles[2]]
        ub = batched.command(x, ref)
        us = np.concatenate([c.command(x[e:e + 1], ref[e:e + 1]) for e, c in enumerate(singles)])
        np.testing.assert_allclose(ub, us, rtol=1e-5, atol=1e-2)
        x = model.step(x, torch.as_tensor(ub, dtype=torch.float32))
    assert batched.E == 2 and batched.nominal.shape == (2, T, 4)
    for bad in ([], [0, 0], [2], [-1]):
        with pytest.raises(ConfigError, match="retain_episodes"):
            batched.retain_episodes(bad)


@pytest.mark.slow
def test_compiled_keep_reuses_one_graph_for_every_batch_size(model):
    """Compiled, the batch size is symbolic from the first call: retain_episodes() from 3 episodes to 2 compiles
    nothing new,
    and the commands are those of the episodes flown eagerly batch by batch (rtol 1e-5, the fused tanh's rounding)."""
    from torch._dynamo.utils import counters

    T, seeds = 4, [3, 4, 5]
    cfg = MPPIConfig(K=32, T=T)
    x = torch.stack([_state(), _state(pos=(0.3, 0.1, 0.7), vel=(0.3, 0, -0.1)), _state(pos=(-0.2, 0.4, 1.3))])
    ref = torch.stack([_ref(T, pos=(0.2, 0.0, 1.0)), _ref(T, pos=(0.3, 0.3, 0.8)), _ref(T, pos=(-0.2, 0.4, 1.0))])
    fast = quad_mppi(model, cfg, q="hand-tuned", n_episodes=3, seeds=seeds, compile=True)
    eager = quad_mppi(model, cfg, q="hand-tuned", n_episodes=3, seeds=seeds)
    graphs = []
    for step in range(4):
        if step == 2:
            fast.retain_episodes([0, 2])
            eager.retain_episodes([0, 2])
            x, ref = x[[0, 2]], ref[[0, 2]]
        uf = fast.command(x, ref)
        graphs.append(counters["stats"]["unique_graphs"])
        np.testing.assert_allclose(uf, eager.command(x, ref), rtol=1e-5, atol=1e-2)
        x = model.step(x, torch.as_tensor(uf, dtype=torch.float32))
    assert graphs[-1] == graphs[0], f"graphs compiled per step: {graphs}"  # none after the first call


# -- 6. fast path vs a plain loop-based MPPI ----------------------------------------------------
class PlainMPPI:
    """The textbook algorithm, one sample and one time step at a time (no batching tricks)."""

    def __init__(self, model, q, lam, T, E, crash_cost=CRASH_COST, terminal_weight=1.0):
        self.model, self.q, self.lam, self.T = model, torch.as_tensor(q, dtype=torch.float32), lam, T
        self.crash_cost, self.terminal_weight = crash_cost, terminal_weight
        self.U = torch.full((E, T, 4), HOVER)

    def command(self, x, ref, noise):
        """x (E, 13), ref (E, T, 12), noise (T, 4, E, K) → RPM (E, 4)."""
        E, K = x.shape[0], noise.shape[-1]
        actions = []
        for e in range(E):
            S = torch.zeros(K)
            eps = torch.zeros(K, self.T, 4)
            for k in range(K):
                u = torch.clamp(self.U[e] + noise[:, :, e, k], 0.0, MAX_RPM)
                eps[k] = u - self.U[e]
                xk, dead, total = x[e], False, 0.0
                for t in range(self.T):
                    xk = self.model.step(xk, u[t])
                    c = quadratic_cost(state_error(xk, ref[e, t]), self.q)
                    dead = dead or bool(crashed(xk, HALF_H))
                    total = total + c + self.crash_cost * dead
                total = total + self.terminal_weight * (c + self.crash_cost * dead)
                S[k] = total
            w = torch.softmax(-(S - S.min()) / self.lam, 0)
            du = (w[:, None, None] * eps).sum(0)
            new = torch.clamp(self.U[e] + du, 0.0, MAX_RPM)
            actions.append(new[0].clone())
            self.U[e] = torch.cat([new[1:], torch.full((1, 4), HOVER)])
        return torch.stack(actions).numpy()


def _coupled_q() -> tuple:
    q = np.diag(np.asarray(_TUNED, dtype=float))
    for i in range(3):  # couple position and velocity errors of each axis (stays PSD)
        q[i, 6 + i] = q[6 + i, i] = 50.0
    assert np.linalg.eigvalsh(q).min() > 0
    return tuple(map(tuple, q))


def _compare_with_plain(model, monkeypatch, E, q, compile=False, n_cmd=3, sigma=0.05, lam=20.0):
    T, K = 6, 24
    cfg = MPPIConfig(K=K, T=T, ess=None, lam=lam, include_nominal=False, sigma=sigma)
    fast = quad_mppi(model, cfg, q=q, n_episodes=E, seeds=list(range(E)), compile=compile)
    gen = torch.Generator().manual_seed(11)
    noises = [torch.randn(T, 4, E, K, generator=gen) * sigma * HOVER for _ in range(n_cmd)]
    it = iter(noises)
    monkeypatch.setattr(fast, "sample_noise", lambda: next(it))
    plain = PlainMPPI(model, np.diag(_TUNED) if q == "hand-tuned" else np.asarray(q), lam, T, E)
    x = torch.stack([_state(pos=(0.05, -0.02, 0.95), rpy=(0.02, -0.01, 3.1), vel=(0.1, 0.0, 0.0)),
                     _state(pos=(0.2, -0.1, 0.8), rpy=(0.0, 0.05, 0.2), ang_vel=(0.3, -0.2, 0.1))])[:E]
    ref = torch.stack([_ref(T, pos=(0.1, 0.0, 1.0), yaw=-3.1), _ref(T, pos=(0.3, 0.0, 0.9), yaw=0.1)])[:E]
    for noise in noises:
        uf = fast.command(x, ref)
        assert (fast.last_ess > 1.5).all() and (fast.last_ess < K - 1).all(), fast.last_ess  # not degenerate
        up = plain.command(x, ref, noise)
        np.testing.assert_allclose(uf, up, rtol=1e-5, atol=1e-2)
        np.testing.assert_allclose(fast.nominal.numpy(), plain.U.numpy(), rtol=1e-5, atol=1e-2)
        x = model.step(x, torch.as_tensor(uf, dtype=torch.float32))
    assert np.abs(fast.nominal.numpy()[:, :-1] - HOVER).max() > 10.0  # the nominal really moved


@pytest.mark.parametrize("E", [1, 2])
@pytest.mark.parametrize("q", ["hand-tuned", _coupled_q()], ids=["diagonal-Q", "full-Q"])
def test_fast_path_matches_plain_reference(model, monkeypatch, E, q):
    _compare_with_plain(model, monkeypatch, E, q)


def test_fast_path_matches_plain_reference_clamped(model, monkeypatch):
    """σ = 60 % of hover: many samples hit 0 or MAX_RPM, so ε must be the *clamped* perturbation."""
    _compare_with_plain(model, monkeypatch, 2, "hand-tuned", sigma=0.6, lam=200.0)


@pytest.mark.slow
def test_compiled_fast_path_matches_plain_reference(model, monkeypatch):
    """torch.compile of the horizon step (measured here: ~16–20 s cold, < 5 s with PyTorch's disk cache)."""
    _compare_with_plain(model, monkeypatch, 2, "hand-tuned", compile=True)


# -- 7. ESS temperature -------------------------------------------------------------------------
def _cost_rows(seed: int) -> torch.Tensor:
    """Random cost rows (4, 256), each shifted to min 0: uniform, exponential and two quadratic (χ²) costs."""
    gen = torch.Generator().manual_seed(seed)
    S = torch.cat([torch.rand(1, 256, generator=gen) * 1000.0,
                   -torch.log(torch.rand(1, 256, generator=gen)) * 3.0,
                   (torch.randn(2, 256, 24, generator=gen) ** 2).sum(-1) * torch.tensor([[0.01], [500.0]])])
    return S - S.amin(-1, keepdim=True)


@pytest.mark.parametrize("target", [5.0, 20.0, 50.0])
def test_ess_temperature_hits_target(target):
    S = _cost_rows(int(target))
    lam = ess_temperature(S, target)
    assert lam.shape == (4,) and (lam > 0).all()
    w = torch.softmax(-S / lam[:, None], -1)
    torch.testing.assert_close(w.sum(-1), torch.ones(4))
    ess = 1.0 / (w * w).sum(-1)
    assert ((ess - target).abs() <= 0.1 * target).all(), ess
    # MPPI.weights uses it (on unshifted costs: it must shift them itself) and records the ESS
    ctrl = quad_mppi(AnalyticalModel(P), MPPIConfig(K=256, T=2, ess=target), n_episodes=4)
    w2 = ctrl.weights(S + 1e3)
    torch.testing.assert_close(w2.sum(-1), torch.ones(4))
    assert ((ctrl.last_ess - target).abs() <= 0.1 * target).all(), ctrl.last_ess
    # a large common offset (e.g. every sample crashed) must not move the temperature's search range
    ctrl = quad_mppi(AnalyticalModel(P), MPPIConfig(K=256, T=2, ess=target), n_episodes=1)
    ctrl.weights(torch.rand(1, 256, generator=torch.Generator().manual_seed(1)) * 5.0 + 1e6)
    assert ((ctrl.last_ess - target).abs() <= 0.1 * target).all(), ctrl.last_ess


def test_ess_temperature_costs_clustered_at_min():
    S = (torch.arange(256.0)[None] / 256) ** 6 * 100.0  # many near-ties at the minimum (5th cost ≈ 6e-9)
    w = torch.softmax(-S / ess_temperature(S, 5.0)[:, None], -1)
    assert abs(float(1.0 / (w * w).sum()) - 5.0) <= 0.5


# -- 8. config validation -----------------------------------------------------------------------
@pytest.mark.parametrize(
    ("cls", "kw", "match"),
    [
        (MPPIConfig, {"K": 0}, "K="),
        (MPPIConfig, {"T": 0}, "T="),
        (MPPIConfig, {"lam": 0.0}, "lam="),
        (MPPIConfig, {"lam": -1.0}, "lam="),
        (TrackingCostConfig, {"q": "nope"}, "q_preset='nope' unknown"),
        (TrackingCostConfig, {"q": ((1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0))}, r"Q has shape \(3, 3\)"),
        (TrackingCostConfig, {"q": (1.0,) * 11}, r"Q has shape \(11,\)"),
        (TrackingCostConfig, {"q": (1.0,) * 5 + (-1.0,) + (1.0,) * 6}, "positive semi-definite"),
        (TrackingCostConfig, {"crash_cost": -1.0}, "crash_cost="),
        (TrackingCostConfig, {"terminal_weight": -0.5}, "terminal_weight="),
        (MPPIConfig, {"K": 32, "ess": 64.0}, "ess="),
        (MPPIConfig, {"sigma": ((0.1, 0.1),)}, "sigma="),
    ],
    ids=["K0", "T0", "lam0", "lam-1", "q-unknown", "Q3x3", "Q11", "Q-not-psd", "crash<0", "terminal<0",
         "ess>K", "sigma-2d"],
)
def test_config_validation(cls, kw, match):
    with pytest.raises(ConfigError, match=match):
        cls(**kw)


def test_q_moved_to_the_cost():
    """MPPIConfig holds the sampler's knobs only; Q, the crash cost and the terminal weight are the cost's."""
    for name in ("q", "crash_cost", "terminal_weight"):
        with pytest.raises(TypeError):
            MPPIConfig(**{name: 1.0})
    cfg = TrackingCostConfig(q=np.asarray(_TUNED))  # an array is kept as a (hashable) tuple
    assert cfg.q == tuple(float(v) for v in _TUNED) and hash(cfg)
    assert TrackingCostConfig(q=_coupled_q()).q == _coupled_q()


def test_command_input_validation(model):
    ctrl = quad_mppi(model, MPPIConfig(K=32, T=4))
    with pytest.raises(ConfigError, match="must be"):
        ctrl.command(torch.zeros(1, 13), torch.zeros(1, 5, 12))
    x = _state()[None].clone()
    x[0, 0] = float("nan")
    with pytest.raises(ConfigError, match="NaN"):
        ctrl.command(x, torch.zeros(1, 4, 12))
    with pytest.raises(ConfigError, match="seeds"):
        ctrl.reset([1, 2])


# -- 9. non-finite costs ------------------------------------------------------------------------
class NaNModel(DynamicsModel):
    """The analytical model, but NaN wherever motor 0 runs above hover + 2σ."""

    def __init__(self, sigma_rpm: float):
        super().__init__()
        self.inner, self.limit = AnalyticalModel(P), HOVER + 2 * sigma_rpm

    def step(self, x, rpm):
        nxt = self.inner.step(x, rpm)
        return torch.where((rpm[..., 0:1] > self.limit), torch.full_like(nxt, float("nan")), nxt)


def test_nan_samples_do_not_poison_the_command():
    sigma = 0.05
    m = NaNModel(sigma * HOVER)
    K, T = 128, 6
    ctrl = quad_mppi(m, MPPIConfig(K=K, T=T, sigma=sigma, seed=2), q="hand-tuned")
    x, ref = _state(pos=(0, 0, 0.9))[None], _ref(T, pos=(0.0, 0.0, 1.2))[None]
    # the noise really produces NaN rollouts
    v = torch.clamp(ctrl.U[..., None] + ctrl.sample_noise(), 0.0, MAX_RPM)
    assert (v[:, 0] > m.limit).any(0).sum() >= 5
    ctrl.reset()
    assert ctrl.nonfinite.tolist() == [0]
    for _ in range(5):
        u = ctrl.command(x, ref)
        assert np.isfinite(u).all() and (u >= 0).all() and (u <= MAX_RPM).all(), u
        assert torch.isfinite(ctrl.nominal).all()
        assert np.isfinite(ctrl.last_ess.numpy()).all()
    # ... and they are counted, not hidden (every sample above the limit on its first step is NaN)
    assert ctrl.nonfinite.item() >= 5
    ctrl.reset()
    assert ctrl.nonfinite.item() == 0


def test_evaluation_reports_nan_rollout_samples_per_episode():
    from quadmppi.evaluation.runner import evaluate, summarize
    from quadmppi.tasks.trajectories import Hover

    m = NaNModel(0.02 * HOVER)
    trajs = [Hover((0.0, 0.0, 1.0), 0.3), Hover((1.0, 0.0, 1.0), 0.5)]
    res = evaluate("explicit", "mppi", trajs, model=m, mppi_cfg=MPPIConfig(K=64, T=4, seed=1), progress=False,
                   tail_s=0.0)
    counts = res.episodes.nonfinite_samples.to_numpy()
    assert (counts > 0).all()  # both episodes, including the one that left the batch early
    assert summarize(res.episodes.assign(physics="explicit", model="nan", controller="mppi",
                                         q_preset="controlled")).nonfinite_samples[0] == counts.sum()


def test_soa_cost_agrees_with_the_matrix_form():
    g = torch.Generator().manual_seed(3)
    x = torch.randn(50, 13, generator=g)
    x[:, 3:7] = x[:, 3:7] / x[:, 3:7].norm(dim=-1, keepdim=True)
    ref = torch.randn(50, 12, generator=g)
    for name in ("controlled", "aggressive", "hand-tuned"):
        q = [float(v) for v in Q_PRESETS[name]]
        s, r = list(x.T), list(ref.T)
        want = quadratic_cost(state_error(x, ref), torch.tensor(q))
        torch.testing.assert_close(soa_cost(s, r, torch.tensor(q)), want, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("chunk", [0, -2, 1.5, True])
def test_bad_chunk_is_rejected(model, chunk):
    with pytest.raises(ConfigError, match="chunk"):
        quad_mppi(model, MPPIConfig(K=32, T=4), chunk=chunk)


def test_chunked_rollout_gives_the_same_costs(model):
    cfg = MPPIConfig(K=32, T=7, include_nominal=False)
    x = _state()[None]
    ref = _ref(7, pos=(0.1, 0.0, 1.0))[None]
    a, b = quad_mppi(model, cfg, chunk=1), quad_mppi(model, cfg, chunk=3)
    v = a.U[..., None] + a.sample_noise()
    torch.testing.assert_close(a.rollout_costs(x, v, ref), b.rollout_costs(x, v, ref))


@pytest.mark.parametrize(("E", "block", "sizes"), [(1, 3, [1]), (5, 0, [5]), (5, 2, [2, 3]), (7, 3, [2, 2, 3]),
                                                    (9, 4, [3, 3, 3]), (3, 1, [3]), (4, 1, [2, 2])])
def test_rollout_blocks_cover_the_batch_without_a_lone_episode(model, E, block, sizes):
    mppi = quad_mppi(model, MPPIConfig(K=32, T=2))
    mppi.block = block
    blocks = mppi.blocks(E)
    assert [b.stop - b.start for b in blocks] == sizes
    assert blocks[0].start == 0 and blocks[-1].stop == E
    assert all(a.stop == b.start for a, b in zip(blocks[:-1], blocks[1:], strict=True))


def _blocked_pair(compile: bool = False) -> tuple:
    """Controllers of a random residual network over E = 7 episodes, one batch and in blocks of 2, 2, 3 episodes,
    with the model-error estimate and its slope on; and their rollout inputs (x, v, ref)."""
    from quadmppi.models.learned import MLPConfig, build_learned

    torch.manual_seed(3)
    net = build_learned("mlp-residual", MLPConfig(kind="mlp-residual", batch_norm=False, history=2))
    for p in net.parameters():
        p.data.normal_(0.0, 0.3)
    K, T, E = 24, 5, 7
    cfg = MPPIConfig(K=K, T=T, error_gain=0.5, error_slope=0.02, include_nominal=False)
    whole, blocked = (quad_mppi(net, cfg, n_episodes=E, compile=compile) for _ in range(2))
    assert whole.block == net.rollout_block // K > 0  # a network is blocked on CPU by default
    whole.block, blocked.block = 0, 3
    assert [b.stop - b.start for b in blocked.blocks(E)] == [2, 2, 3]
    x = torch.cat([_state(pos=(0.1 * e, 0.0, 1.0), vel=(0.2, 0.0, -0.1 * e))[None] for e in range(E)])
    x = torch.cat([x, net.initial_extra(x)], -1)
    ref = torch.stack([_ref(T, pos=(0.1 * e + 0.2, 0.1, 1.0)) for e in range(E)])
    for m in (whole, blocked):
        m.d = torch.randn(m.d.shape, generator=torch.Generator().manual_seed(2)) * 0.01
        m.slope.stats[2:] = 1.0
        m.slope.stats[3] = -0.5
    v = whole.U[..., None] + 200.0 * torch.randn(T, 4, E, K, generator=torch.Generator().manual_seed(1))
    return whole, blocked, (x, v, ref)


def test_blocked_rollout_gives_the_same_costs_bit_for_bit():
    """A learned model's rollouts in blocks of episodes cost each sample exactly what one batch does (a matrix
    product's column does not depend on the other columns)."""
    whole, blocked, args = _blocked_pair()
    a, b = whole.rollout_costs(*args), blocked.rollout_costs(*args)
    assert torch.isfinite(a).all() and a.std() > 0
    assert torch.equal(a, b)


@pytest.mark.slow
def test_compiled_blocked_rollout_gives_the_same_costs_in_one_graph():
    """Compiled, blocks of 2 and 3 episodes share the one symbolic graph, and cost what the whole batch does.

    From a fresh Dynamo cache, as a notebook-03 worker starts: graphs other tests compiled in this process (another
    model, other guards) are not what this property is about.
    """
    from torch._dynamo.utils import counters

    torch._dynamo.reset()
    whole, blocked, args = _blocked_pair(compile=True)
    a = whole.rollout_costs(*args)
    before = counters["stats"]["unique_graphs"]
    b = blocked.rollout_costs(*args)
    assert counters["stats"]["unique_graphs"] == before  # the whole batch's symbolic graph serves both block sizes
    assert torch.equal(a, b)


# -- 10. the sampler knows no quadcopter ---------------------------------------------------------
class DoubleIntegrator:
    """A 1-D double integrator [p, v] under an acceleration u (no quadcopter, no DynamicsModel)."""

    dt = 0.05

    def step_soa(self, s, u):
        v = s[1] + u[0] * self.dt
        return [s[0] + v * self.dt, v]


class PositionCost:
    """(p − p_ref)² + 0.1·v² per step, the same once more at the end; no crash flags."""

    def step(self, s, ref, dead):
        c = (s[0] - ref[0]) ** 2 + 0.1 * s[1] ** 2
        return c, dead, c

    def terminal(self, last, dead):
        return last


def test_mppi_controls_a_system_it_knows_nothing_about():
    cost = PositionCost()
    assert isinstance(cost, RolloutCost)
    T = 15
    ctrl = MPPI(DoubleIntegrator(), cost, MPPIConfig(K=256, T=T, sigma=0.5, ess=10.0), u_min=-2.0, u_max=2.0,
                u_init=[0.0], noise_scale=1.0)
    assert ctrl.nu == 1 and ctrl.nominal.shape == (1, T, 1)
    x, ref = torch.zeros(1, 2), torch.ones(1, T, 1)
    for _ in range(120):
        u = ctrl.command(x, ref)
        assert u.shape == (1, 1) and -2.0 <= u[0, 0] <= 2.0
        x = torch.stack(DoubleIntegrator().step_soa(list(x.T), list(torch.as_tensor(u, dtype=torch.float32).T)), -1)
    assert abs(float(x[0, 0]) - 1.0) < 0.05 and abs(float(x[0, 1])) < 0.2, x
    # u_init = 0 and no noise_scale: no noise at all (σ is a fraction of |u_init|)
    quiet = MPPI(DoubleIntegrator(), cost, MPPIConfig(K=8, T=T, ess=None), -2.0, 2.0, [0.0])
    assert (quiet.sample_noise() == 0).all()


def test_quad_mppi_supplies_the_quadcopter_facts(model):
    ctrl = quad_mppi(model, MPPIConfig(K=16, T=4, sigma=0.05, ess=None), q="hand-tuned", crash_cost=7.0,
                     terminal_weight=0.5)
    assert ctrl.nu == 4
    torch.testing.assert_close(ctrl.u_min, torch.zeros(4))
    torch.testing.assert_close(ctrl.u_max, torch.full((4,), MAX_RPM))
    torch.testing.assert_close(ctrl.u_init, torch.full((4,), HOVER))
    torch.testing.assert_close(ctrl.sigma, torch.full((4,), 0.05 * HOVER))  # σ = 5 % of hover
    torch.testing.assert_close(ctrl.nominal, torch.full((1, 4, 4), HOVER))
    cost = ctrl.cost
    assert isinstance(cost, TrackingCost) and isinstance(cost, RolloutCost)
    assert (cost.crash_cost, cost.terminal_weight, cost.collision_half_height) == (7.0, 0.5, HALF_H)
    # a diagonal Q is a (12,) tensor (an input of the compiled step, one graph for every preset)
    assert cost.q_diag is not None and cost.q_diag.shape == (12,)
    torch.testing.assert_close(cost.q_diag, torch.tensor(_TUNED, dtype=torch.float32))
    full = TrackingCost(_coupled_q())
    assert full.q_diag is None and full.q_full.shape == (12, 12)
    assert TrackingCost(terminal_weight=0.0).terminal(torch.ones(1, 2), torch.zeros(1, 2, dtype=torch.bool)) is None


def test_terminal_weight_scales_the_terminal_cost(model):
    T = 5
    x0 = _state(pos=(0.1, 0.0, 0.9))[None]
    ref = _ref(T)[None]
    v = torch.full((T, 4, 1, 3), HOVER)
    v[:, 0, 0, 1] += 300.0
    v[:, 2, 0, 2] -= 200.0
    S = [quad_mppi(model, MPPIConfig(K=3, T=T, ess=None), q="hand-tuned", terminal_weight=w).rollout_costs(x0, v, ref)
         for w in (0.0, 1.0, 2.5)]
    torch.testing.assert_close(S[2] - S[0], 2.5 * (S[1] - S[0]), rtol=1e-5, atol=1e-3)
    assert (S[1] > S[0]).all()


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"u_min": 5.0, "u_max": 1.0}, "u_min"),
        ({"u_init": [3.0]}, "u_init"),
        ({"u_init": [float("nan")]}, "u_init"),
        ({"u_min": float("nan")}, "u_min"),
        ({"u_init": 0.0}, "control dimension"),
        ({"u_min": [0.0, 0.0]}, "control dimension"),
        ({"noise_scale": [-1.0]}, "noise_scale"),
        ({"cost": object()}, "RolloutCost"),
        ({"cfg": "K=5"}, "MPPIConfig"),
    ],
    ids=["min>max", "init-outside", "init-nan", "min-nan", "no-dimension", "dimensions-differ", "scale<0",
         "not-a-cost", "not-a-config"],
)
def test_bad_sampler_arguments_are_rejected(kw, match):
    args = {"model": DoubleIntegrator(), "cost": PositionCost(), "cfg": MPPIConfig(K=8, T=3, ess=None), "u_min": -1.0,
            "u_max": 1.0, "u_init": [0.0], **kw}
    with pytest.raises(ConfigError, match=match):
        MPPI(**args)


# -- 11. callers ------------------------------------------------------------------------------------
def test_run_table_gives_each_setup_its_q_preset(monkeypatch):
    """The evaluation passes a setup's Q preset to the quadcopter MPPI (the sampler config stays one)."""
    from quadmppi.control import tracker
    from quadmppi.evaluation import runner

    seen = []

    def spy(model, cfg, q="controlled", **kw):
        seen.append((q, cfg))
        return quad_mppi(model, cfg, q=q, **kw)

    monkeypatch.setattr(tracker, "quad_mppi", spy)
    cfg = MPPIConfig(K=8, T=2, ess=None)
    setups = [runner.Setup("explicit", "analytical", "mppi", q) for q in ("aggressive", "hand-tuned")]
    eps, _ = runner.run_table(setups, lambda ph, name: AnalyticalModel(), n_episodes=1, mppi_cfg=cfg,
                              progress=False, max_duration_s=2 / 48)
    assert seen == [("aggressive", cfg), ("hand-tuned", cfg)] and list(eps.q_preset) == ["aggressive", "hand-tuned"]


def test_command_flushes_subnormals_and_restores_the_setting(model):
    from quadmppi.control.mppi import flush_denormal

    def flushing():
        return torch.tensor([1e-37]).mul_(0.01).item() == 0.0

    torch.set_flush_denormal(False)
    assert not flushing()
    with flush_denormal():
        assert flushing()
    assert not flushing()
    seen = []
    ctrl = quad_mppi(model, MPPIConfig(K=32, T=3))
    orig = ctrl.rollout_costs
    ctrl.rollout_costs = lambda *a: (seen.append(flushing()), orig(*a))[1]
    ctrl.command(_state()[None], _ref(3)[None])
    assert seen == [True] and not flushing()
