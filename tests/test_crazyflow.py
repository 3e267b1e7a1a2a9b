"""The crazyflow world: its parameters, state and motor mapping against hand values and our own model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL
from quadmppi.core.state import DroneState
from quadmppi.sim import ExplicitSim, get_physics, make_sim
from quadmppi.sim import crazyflow as cf
from quadmppi.sim.world import World, WorldSim, register_world, world_factory

crazyflow = pytest.importorskip("crazyflow")


def test_our_numbers_are_the_installed_crazyflows():
    from crazyflow.dynamics import load_params

    p = load_params("first_principles", cf.DRONE)
    assert p["mass"] == cf.MASS and np.diag(p["J"]).tolist() == list(cf.INERTIA)
    assert float(p["L"]) == cf.ARM_TO_AXIS and -p["gravity_vec"][2] == cf.GRAVITY
    assert list(p["rpm2thrust"]) == list(cf.THRUST_CURVE) and list(p["rpm2torque"]) == list(cf.TORQUE_CURVE)
    assert (p["thrust_min"], p["thrust_max"]) == cf.THRUST_LIMITS
    assert list(p["rotor_dyn_coef"]) == list(cf.ROTOR_DYNAMICS) and np.diag(p["drag_matrix"]).tolist() == list(cf.DRAG)
    # its motor order and spin signs are ours: roll ∝ +y, pitch ∝ −x, yaw ∝ the spin sign (the mixing matrix's rows)
    ours = get_physics("crazyflow").params
    mix = np.asarray(p["mixing_matrix"])
    assert np.array_equal(mix[0], np.sign(ours.motor_positions[:, 1]))
    assert np.array_equal(mix[1], -np.sign(ours.motor_positions[:, 0]))
    assert np.array_equal(mix[2], np.asarray(ours.yaw_signs))


def test_its_hover_speed_is_ours_and_it_hovers():
    p = get_physics("crazyflow").params
    # hand value: k2·ω² + k1·ω = m·g/4 → ω = (−k1 + √(k1² + k2·m·g)) / (2·k2)
    k1, k2 = cf.THRUST_CURVE[1:]
    hover = (-k1 + math.sqrt(k1**2 + k2 * cf.MASS * cf.GRAVITY)) / (2 * k2)
    assert p.hover_rpm == pytest.approx(hover, rel=1e-9) and hover == pytest.approx(19217.2, abs=0.1)
    assert p.max_rpm == pytest.approx(cf.curve_rpm(0.12), rel=1e-9)
    sim = make_sim("crazyflow", 2)
    assert isinstance(sim, WorldSim) and isinstance(sim.world, World)
    start = DroneState.hover(np.array([[0.0, 0.0, 1.0], [1.0, -1.0, 0.5]]))
    state = sim.reset(start)
    for _ in range(48):
        state = sim.step(np.full((2, 4), p.hover_rpm))
    assert np.abs(state.pos - start.pos).max() < 1e-3 and np.abs(state.ang_vel).max() < 1e-3
    assert sim.time == pytest.approx(1.0)
    sim.close()


def _one_motor_up(sim_factory, motor: int, rpm_up: float = 300.0) -> np.ndarray:
    """Body rates after 0.1 s with one motor ``rpm_up`` above hover, its rotor already spinning there."""
    sim = sim_factory()
    p = sim.params
    rpm = np.full((1, 4), p.hover_rpm)
    rpm[0, motor] += rpm_up
    sim.reset(DroneState.hover(np.array([[0.0, 0.0, 1.0]])), motor_rpm=rpm)
    for _ in range(round(0.1 / DT_CTRL)):
        state = sim.step(rpm)
    sim.close()
    return state.ang_vel[0]


@pytest.mark.parametrize("motor", range(4))
def test_one_motor_turns_it_as_it_turns_our_model(motor):
    """Where the physics coincide (rotor at its command, at rest: no lag, no drag) it agrees with our explicit
    physics told its parameters: the signs of roll, pitch and yaw, and the roll and pitch rates by the ratio of
    the two thrust slopes at hover, dF/dω = k1 + 2·k2·ω (its curve) against 2·kf·ω (ours, kf = F(ω_h)/ω_h²)."""
    p = get_physics("crazyflow").params
    theirs = _one_motor_up(lambda: make_sim("crazyflow", 1), motor)
    ours = _one_motor_up(lambda: ExplicitSim(1, params=p), motor)
    r = p.motor_positions[motor]
    assert np.sign(theirs).tolist() == [np.sign(r[1]), -np.sign(r[0]), p.yaw_signs[motor]]
    k1, k2 = cf.THRUST_CURVE[1:]
    slope_ratio = (k1 + 2 * k2 * (p.hover_rpm + 150)) / (2 * p.kf * (p.hover_rpm + 150))  # ≈ 1.064
    assert theirs[:2] == pytest.approx(ours[:2] * slope_ratio, rel=0.01)


def test_its_rotors_lag_the_command_as_its_parameters_say():
    world = cf.CrazyflowWorld(1)
    p = world.params
    x = DroneState.hover(np.array([[0.0, 0.0, 1.0]])).as_array()
    world.set_state(x, np.full((1, 4), p.hover_rpm))
    up = np.full((1, 4), p.hover_rpm + 1000.0)
    for _ in range(24):  # 0.1 s
        world.step(up, 1 / 240)
    # spin-up dω/dt = a1·(u − ω): after t, ω = u − 1000·exp(−a1·t) (Euler at 960 Hz: (1 − a1/960)^96)
    expected = p.hover_rpm + 1000.0 - 1000.0 * (1 - cf.ROTOR_DYNAMICS[0] / cf.INTEGRATION_HZ) ** 96
    assert world.rotor_rpm == pytest.approx(np.full((1, 4), expected), rel=1e-5)
    with pytest.raises(ConfigError, match="whole number"):
        world.step(up, 0.001)
    world.close()


def test_its_own_controller_tracks_our_reference():
    from quadmppi.evaluation.runner import eval_tasks
    from quadmppi.tasks.trajectories import stack_samples

    ref = stack_samples([t.trajectory() for t in eval_tasks(2)], np.arange(49) * DT_CTRL)
    states, rotors = cf.fly_own_controller(ref.pos, ref.vel, ref.acc, ref.yaw)
    assert states.shape == (49, 2, 13) and rotors.shape == (49, 2, 4)
    assert np.linalg.norm(states[..., :3] - ref.pos, axis=-1).mean() < 0.1
    with pytest.raises(ConfigError, match="must be"):
        cf.fly_own_controller(ref.pos, ref.vel, ref.acc, ref.yaw[:, :1])


def test_a_world_registry_names_what_is_wrong():
    with pytest.raises(ConfigError, match="taken"):
        register_world("crazyflow", "x:y")
    with pytest.raises(ConfigError, match="not registered"):
        world_factory("nope")
    with pytest.raises(ConfigError, match="World protocol"):
        WorldSim(1, object())  # type: ignore[arg-type]
