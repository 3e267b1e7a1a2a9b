"""The estimated base (``MLPConfig.estimated_base``): the analytical model of the drone the estimate ĉ describes,
against
the exact lagged, late model of that drone (``models.history.MotorLagModel``), its fractional latency, its state
(built from a log = carried by MPPI) and its residual targets."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import cf2x
from quadmppi.models.estimate import DRAWS
from quadmppi.models.history import MotorLagModel
from quadmppi.models.learned import IDENTIFIED_EFFECTS, MLPConfig, build_learned
from quadmppi.sim.effects import ParamSpread

P = cf2x()
C = len(DRAWS)
CFG = MLPConfig(kind="mlp-residual", batch_norm=False, history=2, estimate_drone=True, estimated_base=True)
DRONE = {"tau": 0.06, "mass": 1.1, "ixx": 0.9, "izz": 1.05, "kf": 0.95, "wind": (0.5, -0.3)}


def _model(zero_net: bool = True):
    """The estimated-base network; with ``zero_net`` its residual is 0 (the base alone)."""
    torch.manual_seed(0)
    m = build_learned("mlp-residual", CFG, P).eval()
    if zero_net:
        with torch.no_grad():
            m.net[-1].weight.zero_()
            m.net[-1].bias.zero_()
    return m


def _state(m, latency: float, n: int = 3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """n states of m near hover, moving, with ĉ = DRONE at this latency; and n commands."""
    g = torch.Generator().manual_seed(seed)
    kin = torch.zeros(n, 13)
    kin[:, 2], kin[:, 6] = 1.0, 1.0
    kin[:, 3:6] = 0.1 * torch.randn(n, 3, generator=g)
    kin[:, 3:7] /= kin[:, 3:7].norm(dim=-1, keepdim=True)
    kin[:, 7:13] = 0.5 * torch.randn(n, 6, generator=g)
    extra = m.initial_extra(kin)
    extra[:, :12] += 1500 * torch.randn(n, 12, generator=g)  # u_{t−1}, u_{t−2}, ω̂ off hover
    d = DRONE
    extra[:, 12:12 + C] = torch.tensor([d["tau"], latency, d["mass"], d["ixx"], d["izz"], d["kf"], *d["wind"]])
    u = P.hover_rpm + 2000 * torch.randn(n, 4, generator=g)
    return torch.cat([kin, extra], -1), u


@pytest.mark.parametrize("latency", [0, 3, 7])
def test_the_estimated_base_base_is_the_exact_model_of_the_drone_its_estimate_describes(latency):
    d = DRONE
    exact = MotorLagModel(ParamSpread(mass=d["mass"], inertia=(d["ixx"], d["ixx"], d["izz"]), kf=d["kf"]).apply(P),
                          tau_s=d["tau"], latency_substeps=latency, effects=IDENTIFIED_EFFECTS,
                          wind=(*d["wind"], 0.0))
    m = _model()
    x, u = _state(m, float(latency))
    # the exact model's state: kinematics, motor speeds, the buffered commands it needs (most recent first)
    y = torch.cat([x[:, :13], x[:, 21:25], x[:, 13:13 + 4 * exact.n_past]], -1)
    with torch.no_grad():
        for k in range(3):
            uk = u + 500 * k
            x, y = m.step(x, uk), exact.step(y, uk)
            torch.testing.assert_close(x[:, :13], y[:, :13], rtol=1e-5, atol=1e-5)
            torch.testing.assert_close(x[:, 21:25], y[:, 13:17], rtol=1e-5, atol=1e-2)  # ω̂ = its motors (RPM)
    assert (x[:, 21:25] - u - 1000).abs().max() > 50  # the motors lag: a test of something


def test_a_fractional_latency_interpolates_the_commands_the_motors_get():
    m = _model()
    with torch.no_grad():
        motors = [m.step(*_state(m, d))[:, 21:25] for d in (2.0, 2.5, 3.0)]
    # ω̂ is linear in the commands it is fed, so at d = 2.5 it is the mean of the whole latencies around it
    torch.testing.assert_close(motors[1], (motors[0] + motors[2]) / 2, rtol=1e-6, atol=1e-2)
    assert (motors[0] - motors[2]).abs().max() > 10


def test_the_estimated_base_state_step_soa_held_extra_and_what_phi_sees():
    m = _model(zero_net=False)
    assert m.extra_dim == 8 + 4 + 2 * C and m.n_in == 14 + 8 + 4 + 2 * C and m.n_phi_in == 14 + 8
    x, u = _state(m, 4.2)
    with torch.no_grad():
        nxt = m.step(x, u)
        soa = torch.stack(m.step_soa(list(x.unbind(-1)), list(u.unbind(-1))), -1)
        torch.testing.assert_close(soa, nxt, rtol=1e-5, atol=1e-3)
        torch.testing.assert_close(nxt[:, 13:21], torch.cat([u, x[:, 13:17]], -1))  # commands shifted
        torch.testing.assert_close(nxt[:, -2 * C:], x[:, -2 * C:])  # the estimate held in a rollout
        held = torch.stack(m.held_extra(list(x[:, 13:].unbind(-1)), list(u.unbind(-1))), -1)
        torch.testing.assert_close(held[:, 8:12], u)  # motors settled at u
        y = x.clone()
        y[:, 21:25] += 3000.0
        assert (m.predict(y, u) - m.predict(x, u)).abs().max() > 1e-4  # the network sees ω̂ ...
        torch.testing.assert_close(m.features(y, u)[:, :m.n_phi_in], m.features(x, u)[:, :m.n_phi_in])  # φ not


def test_the_residual_targets_are_what_the_identified_base_misses():
    m = _model()
    x, u = _state(m, 5.0)
    with torch.no_grad():
        nxt = m.step(x, u)  # the base alone (residual 0)
        torch.testing.assert_close(m.targets(x, u, nxt), torch.zeros(3, 6), rtol=0, atol=2e-3)
        nxt[:, 7] += 0.01  # 0.01 m/s more in world x in one step: 0.48 m/s² in the targets (body x ≈ world x)
        assert m.targets(x, u, nxt)[:, 0].abs().min() > 0.4


def test_the_estimated_base_state_mppi_carries_is_the_one_built_from_the_log(carried_and_built):
    m = _model(zero_net=False)
    carried, built = carried_and_built(m)
    np.testing.assert_allclose(carried, built, rtol=1e-4, atol=1e-2)
    assert np.abs(built[-1, 8:12] - P.hover_rpm).max() > 1.0  # the motor speeds moved


def test_estimated_base_needs_the_estimate_two_past_commands_and_240_hz_substeps():
    for kw in ({"estimate_drone": False}, {"history": 1}, {"substeps": 2}):
        with pytest.raises(ConfigError, match="estimated_base=True needs estimate_drone=True, history ≥ 2"):
            MLPConfig(**{**CFG.as_dict(), **kw})
    with pytest.raises(ConfigError, match="estimated_base=1 must be True or False"):
        MLPConfig(kind="mlp-residual", estimated_base=1)
    with pytest.raises(ConfigError, match="is for 'mlp-residual' only"):
        MLPConfig(kind="mlp-paper", estimated_base=True, batch_norm=False)
