"""The effects the calibrated world added: the voltage exponent, the drag factor, the delayed estimate."""

from __future__ import annotations

import numpy as np
import pytest

from quadmppi.core import aero
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import cf2x
from quadmppi.core.state import DroneState
from quadmppi.sim import make_sim
from quadmppi.sim.effects import Battery, Effects, EstimateNoise, ParamSpread


@pytest.mark.parametrize("beta", [1.0, 0.5, 0.25])
def test_battery_speed_exponent_scales_the_reached_speed(beta):
    """ω = u·(V/V_ref)^β: with no lag the motors reach exactly that in the first substep."""
    pack = Battery(speed_exponent=beta)
    sim = make_sim("explicit", 1, effects=Effects(battery=pack))
    sim.reset(DroneState.hover([[0.0, 0.0, 1.0]]))
    u = np.full((1, 4), 15000.0)
    v_before = float(sim.battery_voltage[0])  # the voltage the first substep uses
    sim.step(u)
    reached = sim.substep_motor_rpm[0, 0]
    np.testing.assert_allclose(reached, 15000.0 * (v_before / pack.v_ref) ** beta, rtol=1e-12)
    assert pack.hover_command(14000.0, 0.0) == pytest.approx(
        14000.0 / (float(pack.voltage(0.0, pack.current(np.full(4, 14000.0)))) / pack.v_ref) ** beta)


def test_speed_exponent_one_is_the_previous_law_bit_for_bit():
    pack = Battery()
    assert pack.speed_scale(np.float64(3.71)) == np.float64(3.71) / pack.v_ref


def test_drag_factor_scales_the_rotor_drag_force():
    vel = np.array([[1.0, -0.5, 0.2]])
    forces = []
    for factor in (1.0, 1.5):
        sim = make_sim("pybullet", 1, aero=("drag",), effects=Effects(spread=ParamSpread(drag=factor)), damping=0.0)
        st = sim.reset(DroneState.create([[0.0, 0.0, 1.0]], [[0.0, 0.0, 0.0, 1.0]], vel=vel))
        rpm = np.full((1, 4), cf2x().hover_rpm)
        after = sim.step(rpm)
        forces.append((after.vel - st.vel) * cf2x().mass / (1 / 48))
        sim.close()
    expected = aero.drag_body(cf2x(), rpm, vel)
    np.testing.assert_allclose(forces[0][0, :2], expected[0, :2], rtol=0.05)  # the velocity changes a little
    np.testing.assert_allclose(forces[1][0, :2] / forces[0][0, :2], 1.5, rtol=0.02)


def test_estimate_delay_shows_the_position_of_d_substeps_ago():
    """Flying at 1 m/s along x, the position seen at time t is the one of t − d/240 (the start before that)."""
    d = 6
    fx = Effects(estimate=EstimateNoise(pos=(0, 0, 0), att=(0, 0, 0), vel=(0, 0, 0), ang_vel=(0, 0, 0),
                                        delay_substeps=d))
    sim = make_sim("explicit", 1, effects=fx)
    sim.reset(DroneState.create([[0.0, 0.0, 1.0]], [[0.0, 0.0, 0.0, 1.0]], vel=[[1.0, 0.0, 0.0]]))
    rpm = np.full((1, 4), cf2x().hover_rpm)
    seen: list[tuple[float, float, float]] = []

    def inner(s: DroneState) -> np.ndarray:
        seen.append((sim.state().pos[0, 0], s.pos[0, 0], s.vel[0, 0]))
        return rpm

    for _ in range(4):
        sim.step(rpm, inner=inner)
    truth, observed, vel = np.array(seen).T
    np.testing.assert_allclose(observed, np.maximum(truth - d * sim.dt, 0.0), atol=1e-9)
    np.testing.assert_allclose(vel, 1.0, atol=1e-9)
    with pytest.raises(ConfigError, match="delay_substeps"):
        EstimateNoise(delay_substeps=-1)
