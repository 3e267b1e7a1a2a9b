"""Physics claims about both simulator backends, each checked against a hand formula."""

import dataclasses
import math

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from quadmppi.core import aero, rotations
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL
from quadmppi.core.state import DroneState
from quadmppi.sim import make_sim
from quadmppi.sim.env import HoverEnv
from quadmppi.sim.pybullet import PyBulletSim

BACKENDS = ["explicit", "pybullet"]


def sim_for(backend, n=1, **kw):
    if backend == "pybullet":
        kw.setdefault("damping", 0.0)
    return make_sim(backend, n, **kw)


@pytest.mark.parametrize("backend", BACKENDS)
def test_hover_holds_position_for_5s(backend, params):
    sim = sim_for(backend, 2)
    start = np.array([[0.0, 0.0, 1.0], [2.0, -1.0, 0.5]])
    sim.reset(DroneState.hover(start, yaw=[0.0, 0.7]))
    rpm = np.full((2, 4), params.hover_rpm)
    worst = 0.0
    for _ in range(5 * 48):
        s = sim.step(rpm)
        worst = max(worst, np.abs(s.pos - start).max())
    assert worst < 1e-3
    assert not s.crashed.any()


@pytest.mark.parametrize("backend", BACKENDS)
def test_free_fall(backend, params):
    sim = sim_for(backend)
    sim.reset(DroneState.hover([[0.0, 0.0, 10.0]]))
    for _ in range(48):
        s = sim.step(np.zeros((1, 4)))
    drop = 10.0 - s.pos[0, 2]
    assert drop == pytest.approx(0.5 * params.gravity * 1.0**2, rel=0.01)
    assert s.vel[0, 2] == pytest.approx(-params.gravity, rel=0.01)


def test_pybullet_default_damping_slows_free_fall(params):
    """PyBullet's damping d acts as a = −d·v·(1+|v|) on the base (docs/design.md)."""
    sim = make_sim("pybullet", 1)  # default damping 0.04
    sim.reset(DroneState.hover([[0.0, 0.0, 10.0]]))
    for _ in range(48):
        s = sim.step(np.zeros((1, 4)))
    v, z = 0.0, 10.0
    for _ in range(240):  # the same law, integrated by hand
        v += (-params.gravity - 0.04 * v * (1 + abs(v))) / 240
        z += v / 240
    assert s.pos[0, 2] == pytest.approx(z, abs=0.02)
    assert 10.0 - s.pos[0, 2] < 0.95 * 0.5 * params.gravity  # slowed by several per cent


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(
    ("motors", "axis", "sign"),
    [((2, 3), 0, +1), ((1, 2), 1, +1), ((0, 3), 1, -1), ((1, 3), 2, +1), ((0, 2), 2, -1)],
)
def test_torque_signs_from_geometry(backend, motors, axis, sign, params):
    sim = sim_for(backend)
    sim.reset(DroneState.hover([[0.0, 0.0, 1.0]]))
    rpm = np.full((1, 4), params.hover_rpm)
    rpm[0, list(motors)] *= 1.02
    w = sim.step(rpm).ang_vel[0]
    assert np.sign(w[axis]) == sign
    others = [i for i in range(3) if i != axis]
    assert np.abs(w[others]).max() < 1e-6 * abs(w[axis]) + 1e-12


def test_roll_torque_magnitude(params):
    """τx = L/√2·(F2 + F3 − F0 − F1): hand-computed angular acceleration after one step."""
    sim = sim_for("explicit")
    sim.reset(DroneState.hover([[0.0, 0.0, 1.0]]))
    rpm = np.full((1, 4), params.hover_rpm)
    rpm[0, [2, 3]] *= 1.01
    dF = params.kf * params.hover_rpm**2 * (1.01**2 - 1)
    alpha = 2 * dF * params.arm / math.sqrt(2) / params.inertia[0]
    w = sim.step(rpm).ang_vel[0, 0]
    assert w == pytest.approx(alpha * DT_CTRL, rel=1e-3)


@pytest.fixture
def heavy(params):
    """A drone with twice the CF2X's mass and 1.5 times its inertia."""
    return dataclasses.replace(params, mass=2 * params.mass, inertia=tuple(1.5 * i for i in params.inertia))


@pytest.mark.parametrize("backend", BACKENDS)
def test_backend_uses_the_given_mass(backend, heavy):
    """At its own hover RPM a 2x-mass drone hovers in both backends (PyBullet once read the URDF's mass
    and climbed 4.9 m in 1 s)."""
    sim = sim_for(backend, params=heavy)
    sim.reset(DroneState.hover([[0.0, 0.0, 1.0]]))
    for _ in range(48):
        s = sim.step(np.full((1, 4), heavy.hover_rpm))
    assert abs(s.pos[0, 2] - 1.0) < 0.01
    sim.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_backend_uses_the_given_inertia(backend, heavy):
    """A roll-torque step gives τx / Ixx with the changed Ixx (and τz / Izz for a yaw step)."""
    sim = sim_for(backend, params=heavy)
    for motors, axis in (((2, 3), 0), ((1, 3), 2)):
        sim.reset(DroneState.hover([[0.0, 0.0, 1.0]]))
        rpm = np.full((1, 4), heavy.hover_rpm)
        rpm[0, list(motors)] *= 1.01
        w2 = rpm[0] ** 2
        if axis == 0:
            tau = heavy.kf * (w2 @ heavy.motor_positions[:, 1])
        else:
            tau = heavy.km * (w2 @ np.asarray(heavy.yaw_signs))
        w = sim.step(rpm).ang_vel[0, axis]
        assert w == pytest.approx(tau / heavy.inertia[axis] * DT_CTRL, rel=1e-3)
    sim.close()


def test_pybullet_collision_cylinder_comes_from_params(params):
    """The PyBullet body's collision cylinder (so its ground contact) has the params' radius and height."""
    import pybullet as p

    prm = dataclasses.replace(params, collision_radius=0.1, collision_height=0.05)
    sim = PyBulletSim(1, params=prm, damping=0.0)
    sim.reset(DroneState.hover([[0.0, 0.0, 1.0]]))
    lo, hi = np.array(p.getAABB(sim._ids[0], -1, physicsClientId=sim._client))
    margin = 0.002  # Bullet's collision margin around a convex shape
    np.testing.assert_allclose(hi - lo, [0.2 + 2 * margin, 0.2 + 2 * margin, 0.05 + 2 * margin], atol=1e-6)
    mass, _, inertia = p.getDynamicsInfo(sim._ids[0], -1, physicsClientId=sim._client)[:3]
    assert mass == prm.mass and tuple(inertia) == pytest.approx(prm.inertia, rel=1e-12)
    sim.close()


def _random_rpm(params, n_steps, n=1, seed=0):
    rng = np.random.default_rng(seed)
    return params.hover_rpm * (1 + 0.05 * rng.uniform(-1, 1, size=(n_steps, n, 4)))


def test_explicit_and_pybullet_agree_without_extras(params):
    start = DroneState.hover([[0.0, 0.0, 2.0], [1.0, 1.0, 2.0]], yaw=[0.0, 1.0])
    runs = []
    for backend in BACKENDS:
        sim = sim_for(backend, 2)
        sim.reset(start)
        for rpm in _random_rpm(params, 48, n=2):
            s = sim.step(rpm)
        runs.append(s)
    a, b = runs
    assert np.abs(a.pos - b.pos).max() < 0.01
    angle = rotations.rotation_angle(a.rotation, b.rotation)
    assert angle.max() < 0.01
    assert np.abs(a.pos - start.pos).max() > 0.05  # the test actually moved the drones


@pytest.mark.parametrize("backend", BACKENDS)
def test_determinism(backend, params):
    runs = []
    for _ in range(2):
        sim = sim_for(backend, 3)
        sim.reset(DroneState.hover([[0, 0, 1.0], [1, 0, 1.0], [0, 1, 1.0]]))
        runs.append(np.stack([sim.step(r).as_array() for r in _random_rpm(params, 24, n=3, seed=5)]))
    assert np.array_equal(runs[0], runs[1])


def test_pybullet_reset_replays_bit_identically(params):
    sim = sim_for("pybullet", 2)
    seqs = []
    for _ in range(2):
        sim.reset(DroneState.hover([[0, 0, 1.0], [1, 0, 1.0]]))
        seqs.append(np.stack([sim.step(r).as_array() for r in _random_rpm(params, 24, n=2, seed=2)]))
    assert np.array_equal(seqs[0], seqs[1])


@pytest.mark.parametrize("backend", BACKENDS)
def test_crashed_drone_is_frozen_and_batch_flies_on(backend, params):
    sim = sim_for(backend, 2)
    sim.reset(DroneState.hover([[0.0, 0.0, 0.3], [1.0, 0.0, 1.0]]))
    rpm = np.array([[0.0] * 4, [params.hover_rpm] * 4])
    for _ in range(30):
        s = sim.step(rpm)
    assert s.crashed.tolist() == [True, False]
    frozen = s.as_array()[0].copy()
    for _ in range(10):
        s = sim.step(rpm)
    np.testing.assert_array_equal(s.as_array()[0], frozen)
    assert abs(s.pos[1, 2] - 1.0) < 1e-3


@pytest.mark.parametrize("backend", BACKENDS)
def test_flip_is_a_crash(backend, params):
    sim = sim_for(backend)
    sim.reset(DroneState.create([[0.0, 0.0, 2.0]], ang_vel=[[40.0, 0.0, 0.0]]))
    crashed = [sim.step(np.full((1, 4), params.hover_rpm)).crashed[0] for _ in range(10)]
    assert crashed[-1]


# -- aerodynamic extras ------------------------------------------------------------------------


def _vertical_accel(sim, z, rpm):
    s0 = sim.reset(DroneState.hover([[0.0, 0.0, z]]))
    s1 = sim.step(np.full((1, 4), rpm))
    return (s1.vel[0, 2] - s0.vel[0, 2]) / DT_CTRL


@pytest.mark.parametrize(("height", "expected"), [(0.05, 1.152), (0.10, 1.038)])
def test_ground_effect_thrust_ratio(height, expected, params):
    gain = params.k_ge * (params.prop_radius / (4 * height)) ** 2
    assert 1 + gain == pytest.approx(expected, abs=1e-3)  # docs/design.md: ~+15 % at 5 cm, +3.8 % at 10 cm
    on = sim_for("pybullet", aero=("ground_effect",))
    a = _vertical_accel(on, height, params.hover_rpm)
    ratio = (a + params.gravity) / params.gravity
    assert ratio == pytest.approx(1 + gain, rel=0.005)
    off = sim_for("pybullet")
    assert _vertical_accel(off, height, params.hover_rpm) == pytest.approx(0.0, abs=1e-6)


def test_ground_effect_clipped_and_off_when_flipped(params):
    rpm = np.full((1, 4), params.hover_rpm)
    low = aero.ground_effect(params, rpm, np.full((1, 4), 0.001), np.ones(1))
    clip = aero.ground_effect(params, rpm, np.full((1, 4), params.gnd_eff_h_clip), np.ones(1))
    np.testing.assert_allclose(low, clip)
    assert not aero.ground_effect(params, rpm, np.full((1, 4), 0.05), np.zeros(1)).any()


def test_drag_deceleration_and_direction_in_a_tilted_yawed_body(params):
    rpy = np.array([[0.2, -0.3, 0.8]])
    q = rotations.rpy_to_quat(rpy)
    vel = np.array([[1.0, 0.0, 0.0]])
    start = DroneState.create([[0.0, 0.0, 2.0]], quat=q, vel=vel)
    dv = {}
    for name, extras in [("on", ("drag",)), ("off", ())]:
        sim = sim_for("pybullet", aero=extras)
        sim.reset(start)
        dv[name] = sim.step(np.full((1, 4), params.hover_rpm)).vel[0]
    drag_acc = (dv["on"] - dv["off"]) / DT_CTRL
    rot = rotations.quat_to_matrix(q)[0]
    omega_sum = 4 * params.hover_rpm * 2 * math.pi / 60
    # The tilted thrust changes v during the step; the 5 physics steps see v0 + k/5·Δv, k = 0..4.
    v_mid = vel[0] + 0.4 * (dv["off"] - vel[0])
    expected = -rot @ (np.array([params.drag_xy, params.drag_xy, params.drag_z]) * omega_sum * (rot.T @ v_mid))
    expected /= params.mass
    np.testing.assert_allclose(drag_acc, expected, rtol=0.02, atol=5e-4)
    assert np.linalg.norm(drag_acc) == pytest.approx(0.206, abs=0.01)  # ≈ 0.2 m/s² per m/s at hover
    assert drag_acc @ vel[0] < 0


def test_downwash_acts_only_on_the_lower_drone(params):
    sim = sim_for("pybullet", 2, aero=("downwash",))
    s0 = sim.reset(DroneState.hover([[0.0, 0.0, 1.0], [0.0, 0.0, 1.5]]))
    s1 = sim.step(np.full((2, 4), params.hover_rpm))
    acc = (s1.vel[:, 2] - s0.vel[:, 2]) / DT_CTRL
    alpha = params.dw_c1 * (params.prop_radius / (4 * 0.5)) ** 2
    assert acc[0] == pytest.approx(-alpha / params.mass, rel=0.02)
    assert acc[1] == pytest.approx(0.0, abs=1e-9)
    far = aero.downwash_z(params, np.array([[0.0, 0, 1.0], [11.0, 0, 1.5]]))
    assert not far.any()


# -- interface and errors -------------------------------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
def test_rpm_is_clipped(backend, params):
    sim = sim_for(backend)
    sim.reset(DroneState.hover([[0.0, 0.0, 2.0]]))
    a = sim.step(np.full((1, 4), 1e9)).vel[0, 2]
    sim.reset(DroneState.hover([[0.0, 0.0, 2.0]]))
    b = sim.step(np.full((1, 4), params.max_rpm)).vel[0, 2]
    assert a == pytest.approx(b)


@pytest.mark.parametrize("backend", BACKENDS)
def test_bad_input_is_named(backend, params):
    sim = sim_for(backend, 2)
    with pytest.raises(ConfigError, match="n_drones"):
        sim.reset(DroneState.hover([[0.0, 0.0, 1.0]]))
    sim.reset(DroneState.hover([[0.0, 0.0, 1.0], [1, 0, 1]]))
    with pytest.raises(ConfigError, match="shape"):
        sim.step(np.zeros((3, 4)))
    bad = np.full((2, 4), params.hover_rpm)
    bad[1, 2] = np.nan
    with pytest.raises(ConfigError, match=r"rpm\[1, 2\]"):
        sim.step(bad)
    bad[1, 2] = np.inf
    with pytest.raises(ConfigError, match="not finite"):
        sim.step(bad)


def test_constructor_errors():
    with pytest.raises(ConfigError, match="physics='bullet'"):
        make_sim("bullet", 1)
    with pytest.raises(ConfigError, match="n_drones"):
        make_sim("explicit", 0)
    with pytest.raises(ConfigError, match="wind"):
        PyBulletSim(1, aero=("wind",))
    with pytest.raises(ConfigError, match="damping"):
        PyBulletSim(1, damping=-1.0)
    with pytest.raises(ConfigError, match="quat"):
        DroneState.create([[0, 0, 1.0]], quat=[[0, 0, 0, 2.0]])
    with pytest.raises(ConfigError, match="pos"):
        DroneState.create([[0, np.nan, 1.0]])


def test_state_views(params):
    s = DroneState.create([[0, 0, 1.0]], quat=rotations.rpy_to_quat(np.array([[0.1, 0.2, 0.3]])),
                          ang_vel=[[1.0, 0.0, 0.0]])
    np.testing.assert_allclose(s.rpy, [[0.1, 0.2, 0.3]])
    np.testing.assert_allclose(s.ang_vel_world, s.rotation @ np.array([1.0, 0, 0]))
    assert s.vector12().shape == (1, 12)
    np.testing.assert_allclose(DroneState.from_array(s.as_array()).as_array(), s.as_array())


@pytest.mark.parametrize("backend", BACKENDS)
def test_gymnasium_env_passes_checker(backend):
    env = HoverEnv(backend)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (13,)
    env.close()
