"""The real-flight models as MPPI models (quadmppi.real.rpm_model): the PWM map, the substeps, the delay and lag, the
hover, the command response, and the residual's file."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from quadmppi.control.quad import EXTENDED_MPPI
from quadmppi.control.tracker import MPPITracker
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, cf2x
from quadmppi.core.state import DroneState
from quadmppi.real.fit import PWM_TO_RPM, ROLL_MIX, FittedParams, FittedPhysics, lag_filter, pwm_to_rpm
from quadmppi.real.flights import PWM_MAX
from quadmppi.real.learn import RealResidual, load_residual, save_residual
from quadmppi.real.rpm_model import RealFlightModel, command_response, hover_params, rpm_to_command
from quadmppi.tasks.trajectories import Hover

PLAIN = FittedParams(tau=0.0, delay=0.0, kf=0.8, kfv=0.8, k1=2.4, drag_xy=0.4, drag_z=0.02, c_roll=20.0,
                     c_pitch=12.0, c_yaw=0.8, damp_xy=0.0, damp_z=0.0, bias=(0.0, 0.0, 0.0))
"""Fitted physics of the real fit's size, without lag, delay, damping or torque offsets (hand values hold)."""


def _hover_state(n: int = 1) -> torch.Tensor:
    x = torch.zeros(n, 13)
    x[:, 2], x[:, 6] = 1.0, 1.0
    return x


def test_the_command_map_inverts_the_nominal_pwm_map():
    rpm = torch.tensor([4070.3 + 0.2685 * 1000.0, 15000.0, 20000.0, 21665.0])
    back = pwm_to_rpm(rpm_to_command(rpm) * PWM_MAX)
    torch.testing.assert_close(back, rpm, rtol=1e-6, atol=0.01)
    a, b = PWM_TO_RPM
    assert float(rpm_to_command(torch.tensor(1000.0))) == 0.0  # below the map's offset: no command
    assert float(rpm_to_command(torch.tensor(b + a * PWM_MAX + 500.0))) == 1.0  # above its top: clipped


def test_one_control_step_is_two_substeps_of_the_fitted_physics():
    model = RealFlightModel(FittedPhysics(PLAIN, 0.01), volt=3.6)
    assert model.extra_dim == 5 and model.n_past == 0  # lag state (4) and voltage; no delay buffer
    x = _hover_state(3)
    x[:, 7:10] = torch.tensor([[0.3, -0.2, 0.1], [0.0, 0.5, 0.0], [-0.4, 0.0, -0.2]])
    rpm = torch.tensor([[18000.0, 18500.0, 19000.0, 18200.0]] * 3)
    out = model.step(torch.cat([x, model.initial_extra(x)], -1), rpm)
    p = rpm_to_command(rpm)
    base = FittedPhysics(PLAIN, DT_CTRL / 2)
    u = torch.cat([p, torch.full((3, 1), 3.6), p], -1)
    hand = base.step(base.step(x, u), u)
    torch.testing.assert_close(out[:, :13], hand)
    torch.testing.assert_close(out[:, 13:17], p)  # τ = 0: the lag state is the command
    assert torch.all(out[:, -1] == 3.6)


@pytest.mark.parametrize(("tau", "delay"), [(0.0, 0.04), (0.03, 0.03), (0.05, 0.0), (0.02, 0.01)])
def test_the_delay_and_lag_follow_the_lag_filter_at_the_substep(tau, delay):
    """The lag state equals quadmppi.real.fit.lag_filter of the same commands at 1/96 s with the delay rounded to
    whole substeps, from a hover history."""
    model = RealFlightModel(FittedPhysics(replace(PLAIN, tau=tau, delay=delay), 0.01), volt=3.7)
    d = round(delay * 96)
    assert model.delay_substeps == d and model.n_past == math.ceil(d / 2)
    hover = pwm_to_rpm(model.hover_command() * PWM_MAX)
    rng = np.random.default_rng(3)
    steps = 12
    rpm = hover + rng.uniform(-2000, 2000, (steps, 4))
    x = _hover_state()
    x = torch.cat([x, model.initial_extra(x)], -1)
    lagged = []
    for k in range(steps):
        x = model.step(x, torch.tensor(rpm[k:k + 1], dtype=torch.float32))
        lagged.append(x[0, 13:17].numpy())
    # the substep sequence: hover for the history, then each command held over its two substeps
    pwm = np.concatenate([np.full((8, 4), model.hover_command() * PWM_MAX),
                          np.repeat(rpm_to_command(torch.tensor(rpm)).numpy() * PWM_MAX, 2, axis=0)])
    hand = lag_filter(pwm, 1 / 96, tau, d / 96)[8 + 1::2]  # the lag state after each step's second substep
    np.testing.assert_allclose(np.array(lagged), hand, rtol=0, atol=2e-6)


def test_hover_holds_still_and_sets_the_drone_mppi_assumes():
    model = RealFlightModel(FittedPhysics(replace(PLAIN, delay=0.04, tau=0.02), 0.01), volt=3.45)
    hover = float(pwm_to_rpm(model.hover_command() * PWM_MAX))
    x = _hover_state()
    x = torch.cat([x, model.initial_extra(x)], -1)
    for _ in range(48):
        x = model.step(x, torch.full((1, 4), hover))
    assert float(x[0, 7:13].abs().max()) < 2e-3 and abs(float(x[0, 2]) - 1.0) < 2e-3
    p = hover_params(model)
    assert p.hover_rpm == pytest.approx(hover, rel=1e-12)
    assert p.max_rpm == pytest.approx(cf2x().max_rpm, rel=1e-12)  # the same motors: the same top speed
    held = model.held_extra(list(x[0, 13:].unsqueeze(-1)), [torch.tensor([hover])] * 4)
    torch.testing.assert_close(torch.cat(held), x[0, 13:], atol=1e-5, rtol=0)


def test_the_command_response_of_a_linear_roll_model_is_the_hand_value():
    """Roll acceleration c_roll·Σ sign·p² (at V_ref): p_h ± δp on the roll pattern gives 8·p_h·δp·c_roll (the δp²
    terms cancel), held 10 steps; pitch and yaw alike."""
    model = RealFlightModel(FittedPhysics(PLAIN, 0.01), volt=3.7)
    hover = float(pwm_to_rpm(model.hover_command() * PWM_MAX))
    resp = command_response({"fitted": (model, hover)}, delta_rpm=200.0, steps=10).set_index("axis")
    a, _ = PWM_TO_RPM
    p_h, dp = model.hover_command(), 200.0 / (a * PWM_MAX)
    assert np.array_equal(ROLL_MIX, [-1, -1, 1, 1])
    for axis, gain in (("roll", PLAIN.c_roll), ("pitch", PLAIN.c_pitch), ("yaw", PLAIN.c_yaw)):
        assert resp.loc[axis, "response"] == pytest.approx(gain * 8 * p_h * dp * 10 * DT_CTRL, rel=1e-3), axis
    assert resp.loc["thrust", "response"] > 0


def test_bad_models_and_voltages_are_named():
    with pytest.raises(ConfigError, match="FittedPhysics or a RealResidual"):
        RealFlightModel(torch.nn.Linear(2, 2))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="volt=5.5"):
        RealFlightModel(FittedPhysics(PLAIN, 0.01), volt=5.5)
    with pytest.raises(ConfigError, match="history=2"):
        RealFlightModel(RealResidual(FittedPhysics(PLAIN, 0.01), history=2))


def test_the_residual_file_round_trips(tmp_path):
    torch.manual_seed(0)
    model = RealResidual(FittedPhysics(replace(PLAIN, delay=0.04, bias=(0.1, -0.2, 0.01)), 0.01)).eval()
    for t in (*model.net.parameters(), model.in_norm.scale, model.out_norm.scale):
        t.data.uniform_(0.5, 1.5)
    path = save_residual(model, tmp_path / "residual.pt")
    back = load_residual(path)
    x = _hover_state(4)
    u = torch.rand(4, 9)
    u[:, 4] = 3.7
    torch.testing.assert_close(back.step(x, u), model.step(x, u), rtol=0, atol=0)
    assert back.base.params == model.base.params
    with pytest.raises(ConfigError, match="notebook 05"):
        load_residual(tmp_path / "none.pt")


def test_mppi_flies_the_wrapped_model_in_its_own_loop():
    """MPPI (our configuration) over the wrapped fitted physics holds a hover of the same physics for 1 s."""
    phys = FittedPhysics(replace(PLAIN, delay=0.02, tau=0.02), 0.01)
    model = RealFlightModel(phys, volt=3.7)
    world = RealFlightModel(phys, volt=3.7)
    tracker = MPPITracker(model, replace(EXTENDED_MPPI, K=64, seed=0), params=hover_params(model))
    x = _hover_state()
    state = DroneState.from_array(x.numpy().astype(np.float64))
    tracker.reset(state, [Hover((0.0, 0.0, 1.0), duration=1.0)])
    xe = torch.cat([x, world.initial_extra(x)], -1)
    for k in range(48):
        rpm = tracker.command(DroneState.from_array(xe[:, :13].numpy().astype(np.float64)), k * DT_CTRL)
        xe = world.step(xe, torch.as_tensor(rpm, dtype=torch.float32))
    assert float((xe[0, :3] - torch.tensor([0.0, 0.0, 1.0])).norm()) < 0.05


@pytest.mark.parametrize(("tau", "delay"), [(0.0, 0.04), (0.03, 0.01)])
def test_the_component_form_steps_as_the_tensor_form(tau, delay):
    """MPPI's component form (``step_soa``) of the fitted physics equals ``step`` (one 48 Hz step, float32)."""
    params = replace(PLAIN, tau=tau, delay=delay, damp_xy=1.3, damp_z=2.3, bias=(-1.1, 0.8, -0.03), kfv=0.5)
    model = RealFlightModel(FittedPhysics(params, 0.01), volt=3.45)
    gen = torch.Generator().manual_seed(0)
    x = _hover_state(64)
    x[:, :3] += torch.randn(64, 3, generator=gen)
    x[:, 7:13] = torch.randn(64, 6, generator=gen)
    x[:, 3:7] = torch.nn.functional.normalize(torch.randn(64, 4, generator=gen), dim=-1)
    x = torch.cat([x, model.initial_extra(x)], -1)
    x[:, 13:-1] += 0.05 * torch.rand(64, model.extra_dim - 1, generator=gen)
    rpm = 14000.0 + 8000.0 * torch.rand(64, 4, generator=gen)
    for _ in range(3):
        tensor = model.step(x, rpm)
        soa = torch.stack(model.step_soa(list(x.unbind(-1)), list(rpm.unbind(-1))), -1)
        torch.testing.assert_close(soa, tensor, rtol=1e-5, atol=1e-5)
        x = tensor
