"""Tests of the cascaded PID (quadmppi.control.pid): signs, hover hold, figure-8 tracking, input checks."""

from __future__ import annotations

import numpy as np
import pytest

from quadmppi.control.pid import PIDController, PIDGains, mixer_matrix
from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import CTRL_HZ, DT_CTRL, cf2x
from quadmppi.core.state import DroneState
from quadmppi.sim import make_sim

BACKENDS = [
    pytest.param("explicit", {}, id="explicit"),
    pytest.param("pybullet", {"damping": 0.0}, id="pybullet-damping0"),
    pytest.param("pybullet", {}, id="pybullet-default-damping"),
]


def _tilted(rpy, pos=(0.0, 0.0, 1.0), ang_vel=None) -> DroneState:
    return DroneState.create([pos], rotations.rpy_to_quat(np.asarray([rpy], dtype=float)), ang_vel=ang_vel)


# -- mixer and signs -----------------------------------------------------------------------------
def test_mixer_matches_sign_rules():
    mix = mixer_matrix(cf2x())
    # columns: roll raises 2, 3; pitch raises 1, 2; yaw raises 1, 3
    expected = np.array([[-0.5, -0.5, -1.0], [-0.5, 0.5, 1.0], [0.5, 0.5, -1.0], [0.5, -0.5, 1.0]])
    np.testing.assert_allclose(mix, expected)


@pytest.mark.parametrize(
    ("axis", "high", "low"),
    [(0, [2, 3], [0, 1]), (1, [1, 2], [0, 3]), (2, [1, 3], [0, 2])],
    ids=["roll", "pitch", "yaw"],
)
def test_attitude_error_signs(axis, high, low):
    """Drone rotated −0.1 rad about one axis (positive error): the motors that rotate it back go faster."""
    rpy = np.zeros(3)
    rpy[axis] = -0.1
    state = _tilted(rpy)
    rpm = PIDController(1).compute(state, state.pos)[0]
    assert rpm[high].min() > rpm[low].max() + 100.0, rpm
    # ... and those speeds really do rotate the drone positively about that body axis.
    sim = make_sim("explicit", 1)
    sim.reset(state)
    assert sim.step(rpm[None]).ang_vel[0, axis] > 0.0


@pytest.mark.parametrize("axis", [0, 1, 2], ids=["roll", "pitch", "yaw"])
def test_body_rate_damping_sign(axis):
    """A positive body rate is opposed: the commanded speeds decelerate it."""
    w = np.zeros(3)
    w[axis] = 1.0
    state = _tilted(np.zeros(3), ang_vel=[w])
    rpm = PIDController(1).compute(state, state.pos)
    sim = make_sim("explicit", 1)
    sim.reset(state)
    assert sim.step(rpm).ang_vel[0, axis] < 1.0


def test_thrust_hover_and_climb():
    pid = PIDController(1)
    at_target = DroneState.hover([[0.0, 0.0, 1.0]])
    np.testing.assert_allclose(pid.compute(at_target, [0.0, 0.0, 1.0]), cf2x().hover_rpm, rtol=1e-9)
    pid.reset()
    assert np.all(pid.compute(at_target, [0.0, 0.0, 1.5]) > cf2x().hover_rpm)


# -- closed loop ---------------------------------------------------------------------------------
@pytest.mark.parametrize(("physics", "kwargs"), BACKENDS)
def test_hover_hold(physics, kwargs):
    target = np.array([0.0, 0.0, 1.0])
    sim = make_sim(physics, 1, **kwargs)
    state = sim.reset(DroneState.hover([target + [0.05, 0.05, 0.03]]))
    pid = PIDController(1)
    errors = []
    for _ in range(7 * CTRL_HZ):
        state = sim.step(pid.compute(state, target))
        errors.append(np.linalg.norm(state.pos[0] - target))
    sim.close()
    errors = np.array(errors)
    late = errors[5 * CTRL_HZ - 1 :]  # from t = 5 s to t = 7 s
    print(f"\nhover {physics} {kwargs}: error at 5 s {late[0] * 1e3:.2f} mm, max over 5-7 s {late.max() * 1e3:.2f} mm")
    assert not state.crashed[0]
    assert late.max() < 0.01


def test_yaw_tracking():
    sim = make_sim("explicit", 1)
    state = sim.reset(DroneState.hover([[0.0, 0.0, 1.0]]))
    pid = PIDController(1)
    for _ in range(4 * CTRL_HZ):
        state = sim.step(pid.compute(state, [0.0, 0.0, 1.0], yaw_d=0.5))
    assert abs(state.rpy[0, 2] - 0.5) < 0.01
    assert np.linalg.norm(state.pos[0] - [0.0, 0.0, 1.0]) < 0.01


def test_batched_equals_single():
    """N drones in one controller fly exactly as each would alone."""
    starts = np.array([[0.05, 0.0, 1.0], [0.0, -0.1, 0.9], [0.2, 0.1, 1.2]])
    targets = np.array([[0.0, 0.0, 1.0], [0.3, 0.0, 1.0], [0.0, 0.0, 1.5]])
    yaws = np.array([0.0, 0.3, -0.4])

    def fly(n, idx):
        sim = make_sim("explicit", n)
        state = sim.reset(DroneState.hover(starts[idx]))
        pid = PIDController(n)
        for _ in range(CTRL_HZ):
            state = sim.step(pid.compute(state, targets[idx], yaw_d=yaws[idx]))
        return state.as_array()

    batched = fly(3, slice(None))
    for i in range(3):
        np.testing.assert_allclose(batched[i], fly(1, slice(i, i + 1))[0], atol=1e-10)


def figure8(t: np.ndarray, a: float = 1.0, omega: float = 1.1013, t_ramp: float = 1.5, height: float = 1.0):
    """Lemniscate of Gerono x = a·sin φ, y = (a/2)·sin 2φ at height z, with φ̇ ramped smoothly from 0 to ω.

    φ̇(t) = ω·s(t/t_ramp), s the quintic smoothstep, so velocity and acceleration start at zero and
    stay continuous. ω = 1.1013 rad/s gives a mean speed of 1.0 m/s over 10 s (peak 1.56 m/s).
    Returns pos, vel, acc, each (len(t), 3), world frame (m, m/s, m/s²).
    """
    u = np.clip(t / t_ramp, 0.0, 1.0)
    s = 10 * u**3 - 15 * u**4 + 6 * u**5
    s_int = 2.5 * u**4 - 3 * u**5 + u**6  # ∫₀ᵘ s, = ½ at u = 1
    s_dot = np.where(t < t_ramp, (30 * u**2 - 60 * u**3 + 30 * u**4) / t_ramp, 0.0)
    phi = np.where(t < t_ramp, omega * t_ramp * s_int, omega * (0.5 * t_ramp + t - t_ramp))
    dphi, ddphi = omega * s, omega * s_dot
    zero = np.zeros_like(t)
    pos = np.stack([a * np.sin(phi), 0.5 * a * np.sin(2 * phi), zero + height], axis=-1)
    vel = np.stack([a * np.cos(phi) * dphi, a * np.cos(2 * phi) * dphi, zero], axis=-1)
    acc = np.stack(
        [
            -a * np.sin(phi) * dphi**2 + a * np.cos(phi) * ddphi,
            -2 * a * np.sin(2 * phi) * dphi**2 + a * np.cos(2 * phi) * ddphi,
            zero,
        ],
        axis=-1,
    )
    return pos, vel, acc


def test_figure8_reference_is_consistent():
    t = np.arange(0, 10 + 1e-9, 1e-3)
    pos, vel, acc = figure8(t)
    np.testing.assert_allclose(np.gradient(pos, t, axis=0)[1:-1], vel[1:-1], atol=1e-5)
    np.testing.assert_allclose(np.gradient(vel, t, axis=0)[1:-1], acc[1:-1], atol=1e-4)
    assert abs(np.linalg.norm(vel, axis=1).mean() - 1.0) < 0.01
    np.testing.assert_allclose(vel[0], 0.0)
    np.testing.assert_allclose(acc[0], 0.0)


@pytest.mark.parametrize(
    ("physics", "kwargs"),
    [*BACKENDS, pytest.param("pybullet-aero", {}, id="pybullet-aero")],
)
def test_figure8_tracking(physics, kwargs):
    n = round(10.0 / DT_CTRL)
    t = np.arange(n + 1) * DT_CTRL
    pos, vel, acc = figure8(t)
    sim = make_sim(physics, 1, **kwargs)
    state = sim.reset(DroneState.hover(pos[:1]))
    pid = PIDController(1)
    errors = np.empty(n)
    for k in range(n):
        state = sim.step(pid.compute(state, pos[k], vel[k], acc[k]))
        errors[k] = np.linalg.norm(state.pos[0] - pos[k + 1])
    sim.close()
    mean_mm, max_mm = errors.mean() * 1e3, errors.max() * 1e3
    print(f"\nfigure-8 {physics} {kwargs}: mean position error {mean_mm:.2f} mm, max {max_mm:.2f} mm")
    assert not state.crashed[0]
    assert errors.mean() < 0.03
    assert errors.max() < 0.06


# -- input validation ----------------------------------------------------------------------------
def test_bad_inputs_raise():
    pid = PIDController(2)
    state = DroneState.hover([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    good = np.zeros((2, 3))
    with pytest.raises(ConfigError, match=r"pos_d.*\(2, 3\)"):
        pid.compute(state, np.zeros((2, 2)))
    with pytest.raises(ConfigError, match=r"pos_d.*\(2, 3\)"):
        pid.compute(state, np.zeros((3, 3)))
    with pytest.raises(ConfigError, match=r"pos_d.*NaN"):
        pid.compute(state, [[0.0, np.nan, 1.0], [0.0, 0.0, 1.0]])
    with pytest.raises(ConfigError, match=r"vel_d.*NaN"):
        pid.compute(state, good, vel_d=[np.inf, 0.0, 0.0])
    with pytest.raises(ConfigError, match=r"acc_d.*\(2, 3\)"):
        pid.compute(state, good, acc_d=np.zeros(2))
    with pytest.raises(ConfigError, match=r"yaw_d.*\(2,\)"):
        pid.compute(state, good, yaw_d=np.zeros(3))
    with pytest.raises(ConfigError, match=r"yaw_d.*NaN"):
        pid.compute(state, good, yaw_d=[0.0, np.nan])
    with pytest.raises(ConfigError, match=r"state holds 1 drones"):
        pid.compute(DroneState.hover([[0.0, 0.0, 1.0]]), good)
    with pytest.raises(ConfigError, match=r"state must be a DroneState"):
        pid.compute(np.zeros((2, 13)), good)
    bad_state = DroneState(state.pos, state.quat, np.full((2, 3), np.nan), state.ang_vel, state.crashed)
    with pytest.raises(ConfigError, match=r"state.vel"):
        pid.compute(bad_state, good)


def test_bad_config_raises():
    with pytest.raises(ConfigError, match=r"n_drones"):
        PIDController(0)
    with pytest.raises(ConfigError, match=r"dt"):
        PIDController(1, dt=0.0)
    with pytest.raises(ConfigError, match=r"PIDGains.p_pos"):
        PIDGains(p_pos=(1.0, 2.0))
    with pytest.raises(ConfigError, match=r"PIDGains.d_att"):
        PIDGains(d_att=(1.0, np.nan, 1.0))
    with pytest.raises(ConfigError, match=r"PIDGains.torque_clip"):
        PIDGains(torque_clip=-1.0)


def test_reset_clears_integrals_and_rpm_in_range():
    pid = PIDController(1)
    state = DroneState.hover([[0.0, 0.0, 1.0]])
    first = pid.compute(state, [1.0, 1.0, 1.2])
    for _ in range(50):
        pid.compute(state, [1.0, 1.0, 1.2])
    pid.reset()
    np.testing.assert_array_equal(pid.compute(state, [1.0, 1.0, 1.2]), first)
    far = pid.compute(_tilted([1.0, -1.0, 2.0]), [50.0, -50.0, 30.0], acc_d=[0.0, 0.0, -30.0])
    assert np.all((far >= 0.0) & (far <= cf2x().max_rpm))


def test_simulator_demo_step_reaches_its_target_in_every_backend():
    """Notebook 00's PID move (0.58 m in 3 s) ends within 5 mm of the target without a crash."""
    from quadmppi.evaluation.demo import hover_and_step

    for name, f in hover_and_step(3.0).items():
        step = f["step"]
        assert not step.crashed.any(), name
        assert np.linalg.norm(step.pos[-1, 0] - f["step_target"]) < 5e-3, name
