"""The residual ensemble: a one-member ensemble is its member, more members average the residuals."""
# ruff: noqa: D103, ANN001, ANN201, ANN202  (tests, as tests/ in pyproject.toml)

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from experiments.realistic_ensemble.ensemble import ResidualEnsemble
from quadmppi.control import quad_mppi
from quadmppi.control.mppi import MPPIConfig
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import cf2x
from quadmppi.models.learned import MLPConfig, build_learned

P = cf2x()


def _member(seed: int, history: int = 2, motor_taus: tuple[float, ...] = ()):
    torch.manual_seed(seed)
    m = build_learned("mlp-residual", MLPConfig(kind="mlp-residual", batch_norm=False, history=history,
                                                motor_taus=motor_taus), P).eval()
    with torch.no_grad():  # outputs of a size that moves the state: residuals of ~1 m/s², ~10 rad/s²
        m.out_norm.scale.fill_(3.0)
        m.out_norm.shift.normal_(0.0, 1.0)
    return m


def _batch(model, n: int = 6):
    torch.manual_seed(1)
    x = torch.tensor([[0.1, 0, 1, 0, 0, 0.2, 0.98, 0.3, -0.2, 0.1, 0.5, -0.3, 0.1]]).repeat(n, 1)
    x[:, 3:7] = x[:, 3:7] / x[:, 3:7].norm(dim=-1, keepdim=True)
    x = torch.cat([x, model.initial_extra(x)], -1)
    u = torch.full((n, 4), P.hover_rpm) * (1 + 0.05 * torch.randn(n, 4))
    return x, u


def test_one_member_steps_exactly_like_its_member():
    m = _member(0)
    ens = ResidualEnsemble([m])
    x, u = _batch(m)
    with torch.no_grad():
        torch.testing.assert_close(ens.step(x, u), m.step(x, u), rtol=0, atol=0)
        soa = torch.stack(ens.step_soa(list(x.unbind(-1)), list(u.unbind(-1))), -1)
        torch.testing.assert_close(soa, m.step(x, u))
        assert torch.all(ens.spread(x, u) == 0)
    assert ens.extra_dim == m.extra_dim == 8 and ens.name == "mlp-residual×1"


def test_members_residuals_are_averaged():
    a, b, c = _member(0), _member(1), _member(2)
    ens = ResidualEnsemble([a, b, c])
    x, u = _batch(a)
    with torch.no_grad():
        outs = torch.stack([m.predict(x, u) for m in (a, b, c)])
        assert (outs[0] - outs[1]).abs().max() > 0.1  # the members differ
        # the analytical step with the hand-averaged residual
        expect = a.integrate(x, u, (outs[0] + outs[1] + outs[2]) / 3)
        torch.testing.assert_close(ens.step(x, u), expect)
        soa = torch.stack(ens.step_soa(list(x.unbind(-1)), list(u.unbind(-1))), -1)
        torch.testing.assert_close(soa, expect)
        torch.testing.assert_close(ens.spread(x, u), outs.std(0, correction=0))
        # the folded inference copies predict the same to float32 rounding
        fast = ens.for_inference()
        assert fast.frozen and fast.for_inference() is fast
        soa_fast = torch.stack(fast.step_soa(list(x.unbind(-1)), list(u.unbind(-1))), -1)
        torch.testing.assert_close(soa_fast, expect, rtol=1e-4, atol=1e-4)
    # the past commands are carried like a member's
    torch.testing.assert_close(expect[:, 13:17], u)


def test_mppi_rolls_out_an_ensemble():
    ens = ResidualEnsemble([_member(0), _member(1)]).for_inference()
    mppi = quad_mppi(ens, MPPIConfig(K=32, T=4), n_episodes=2)
    x, _ = _batch(ens, 2)
    ref = torch.zeros(2, 4, 12)
    ref[..., 2] = 1.0
    u = mppi.command(x[:, :13], ref)
    assert u.shape == (2, 4) and torch.isfinite(torch.as_tensor(u)).all()


def test_ensemble_members_are_checked():
    with pytest.raises(ConfigError, match="at least one member"):
        ResidualEnsemble([])
    with pytest.raises(ConfigError, match=r"history, state_history, substeps, motor_taus=\(3, 0, 5, \(\)\)"):
        ResidualEnsemble([_member(0), _member(1, history=3)])
    with pytest.raises(ConfigError, match=r"motor_taus=\(2, 0, 5, \(0.07,\)\)"):
        ResidualEnsemble([_member(0), _member(1, motor_taus=(0.07,))])
    paper = build_learned("mlp-paper", MLPConfig.default("mlp-paper"), P)
    with pytest.raises(ConfigError, match="member 1 is a MLPPaper"):
        ResidualEnsemble([_member(0), paper])
    other = build_learned("mlp-residual", MLPConfig(kind="mlp-residual", batch_norm=False, history=2),
                          replace(P, mass=0.03))
    with pytest.raises(ConfigError, match="other QuadParams"):
        ResidualEnsemble([_member(0), other])
    with pytest.raises(ConfigError, match="train its members"):
        ResidualEnsemble([_member(0)]).fit_normalisers(*_batch(_member(0)), None)
