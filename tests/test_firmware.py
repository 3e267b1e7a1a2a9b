"""Tests of the firmware-equivalent cascaded PID (quadmppi.control.firmware) against formulas and hand values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadmppi.control.firmware import AxisGains, FirmwareGains, FirmwarePID
from quadmppi.control.tracker import Controller
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, DT_PHYSICS, cf2x
from quadmppi.core.state import DroneState
from quadmppi.sim import make_sim
from quadmppi.sim.effects import Effects, MotorLag
from quadmppi.tasks.sampled import SetpointStream
from quadmppi.tasks.trajectories import Hover

LAGGED = Effects(motor=MotorLag(0.03))
"""A 30 ms motor: the firmware's rate loop needs a motor that lags (see test_ideal_rate_loop_poles)."""


def _fly(trajs, physics="explicit", effects=LAGGED, start=None, steps=None, controller=None):
    """Fly ``trajs`` with a firmware controller (default a FirmwarePID): positions, attitudes, the last state."""
    n = len(trajs)
    sim = make_sim(physics, n, effects=effects)
    st = sim.reset(start or DroneState.hover(np.tile([0.0, 0.0, 1.0], (n, 1))))
    ctrl = controller or FirmwarePID()
    ctrl.reset(st, trajs)
    pos, att = [st.pos.copy()], [st.rpy.copy()]
    for k in range(steps or ctrl._episode.n_steps):
        st = sim.step(ctrl.command(st, k * DT_CTRL), inner=ctrl.inner_loop)
        pos.append(st.pos.copy())
        att.append(st.rpy.copy())
    return np.array(pos), np.array(att), st


def test_is_a_controller_with_firmware_defaults():
    c = FirmwarePID()
    assert isinstance(c, Controller)
    g = c.gains
    assert (g.pos_xy.kp, g.pos_z.ki, g.vel_xy.kp, g.vel_xy.ki, g.vel_z.kp, g.vel_z.ki) == (2, 0.5, 25, 1, 25, 15)
    assert (g.att_rp.kp, g.att_rp.ki, g.att_yaw.kd, g.rate_rp.kp, g.rate_rp.ki, g.rate_rp.kd) == (6, 3, 0.35, 250, 500,
                                                                                                    2.5)
    assert (g.rate_yaw.kp, g.rate_yaw.ki, g.thrust_base, g.tilt_limit_deg) == (120, 16.7, 36000, 20)


def test_hover_holds():
    pos, att, st = _fly([Hover((0.0, 0.0, 1.0), 3.0)])
    assert not st.crashed.any()
    assert np.abs(pos[-48:] - [0, 0, 1.0]).max() < 0.01  # the z integrators take up thrust_base's deficit
    assert np.abs(att[-48:]).max() < math.radians(0.5)


@pytest.mark.parametrize("axis", [0, 1, 2], ids=["x", "y", "z"])
def test_step_in_each_axis_settles_without_coupling(axis):
    goal = np.array([0.0, 0.0, 1.0])
    goal[axis] += 0.3
    pos, att, st = _fly([Hover(tuple(goal), 8.0)])  # z: the slow integrators take up the hover deficit
    assert not st.crashed.any()
    # z: the position integral (k_i/k_p = 0.25 1/s) winds up during the climb and unwinds over seconds
    assert abs(pos[-1, 0, axis] - goal[axis]) < (0.02 if axis == 2 else 0.01)
    off = np.abs(pos[:, 0] - [0.0, 0.0, 1.0])
    for other in (a for a in range(3) if a != axis):
        # the thrust is not divided by cos(tilt): while tilted ≈ 20° the drone sinks a few centimetres
        assert off[:, other].max() < (0.05 if other == 2 else 0.005)
        assert off[-1, other] < 0.01
    # the tilt never exceeds the firmware's 20° limit (plus what the attitude loop overshoots)
    assert np.abs(att[:, 0, :2]).max() < math.radians(22)


def test_step_signs():
    """+x needs +pitch (nose down), +y needs −roll (right-handed roll about x)."""
    _, att_x, _ = _fly([Hover((0.3, 0.0, 1.0), 1.0)], steps=10)
    _, att_y, _ = _fly([Hover((0.0, 0.3, 1.0), 1.0)], steps=10)
    assert att_x[5:, 0, 1].min() > 0 and abs(att_x[5:, 0, 0]).max() < 1e-6
    assert att_y[5:, 0, 0].max() < 0 and abs(att_y[5:, 0, 1]).max() < 1e-6


def test_ramp_lag_is_one_over_kp():
    """Absolute position mode feeds no velocity forward: a ramp at v trails v/k_p = 0.25 m, 1/k_p = 0.5 s, behind."""
    v = 0.5
    t_log = np.arange(0.0, 6.0, 0.01)
    ramp = SetpointStream(t_log, np.stack([v * t_log, 0 * t_log, 1.0 + 0 * t_log], axis=1))
    pos, _, st = _fly([ramp], steps=int(5.0 / DT_CTRL))
    assert not st.crashed.any()
    t = np.arange(len(pos)) * DT_CTRL
    ref = ramp.sample(t).pos[:, 0]
    window = (t > 4.0) & (t < 5.0)
    lag = ref[window] - pos[window, 0, 0]
    expected = v / FirmwareGains().pos_xy.kp
    # the velocity loop's integrator removes its own steady error, so only the position loop's remains
    assert np.abs(lag - expected).max() < 0.02 * expected + 0.005


def test_ideal_rate_loop_poles():
    """The rate loop alone on a motor without lag is linear: e_{k+1} = (1 − A − B)·e_k + B·e_{k−1}.

    A = k_p·α·dt, B = k_d·α, α the roll acceleration per PWM (deg/s² per PWM) at hover; the dominant root
    of z² − (1 − A − B)z − B is outside the unit circle (by hand ≈ −1.8): the firmware's rate gains rely on the
    motor's lag. The measured growth of a tiny rate error matches the root.
    """
    p = cf2x()
    slope = p.pwm_to_rpm[0]
    d_thrust = 2 * p.kf * p.hover_rpm * slope  # N per PWM per motor
    lever = abs(p.motor_positions[0, 1])
    alpha = 4 * 0.5 * d_thrust * lever / p.inertia[0] * 180 / math.pi  # deg/s² per PWM of the roll command
    g = FirmwareGains().rate_rp
    a, b = g.kp * alpha * DT_PHYSICS, g.kd * alpha
    roots = np.roots([1.0, -(1 - a - b), -b])
    dominant = roots[np.argmax(np.abs(roots))]
    assert dominant < -1.5  # unstable, oscillating sign each substep

    sim = make_sim("explicit", 1)
    start = DroneState.create([[0.0, 0.0, 1.0]], [[0.0, 0.0, 0.0, 1.0]], ang_vel=[[1e-4, 0.0, 0.0]])
    st = sim.reset(start)
    ctrl = FirmwarePID()
    ctrl.reset(st, [Hover((0.0, 0.0, 1.0), 1.0)])
    rates = []

    def inner(s: DroneState) -> np.ndarray:
        rates.append(s.ang_vel[0, 0])
        return ctrl.inner_loop(s)

    for k in range(3):  # 15 substeps, each with its own loop
        rates.append(st.ang_vel[0, 0])
        st = sim.step(ctrl.command(st, k * DT_CTRL), inner=inner)
    r = np.array(rates[3:13])
    ratios = r[1:] / r[:-1]
    assert np.all(ratios < 0)
    np.testing.assert_allclose(np.median(ratios), dominant, rtol=0.1)


def test_batch_equals_single_drones():
    trajs = [Hover((0.2, 0.0, 1.0), 1.0), Hover((0.0, -0.2, 1.2), 1.0)]
    both, _, _ = _fly(trajs, steps=30)
    for i, tr in enumerate(trajs):
        alone, _, _ = _fly([tr], steps=30)
        np.testing.assert_allclose(both[:, i], alone[:, 0], atol=1e-12)


def test_bad_settings_name_the_field():
    with pytest.raises(ConfigError, match="kp"):
        AxisGains(-1.0)
    with pytest.raises(ConfigError, match="thrust_min"):
        FirmwareGains(thrust_min=40000.0)
    with pytest.raises(ConfigError, match="position_hz"):
        FirmwarePID(position_hz=500.0)
    with pytest.raises(ConfigError, match="reset"):
        FirmwarePID().command(DroneState.hover([[0, 0, 1.0]]), 0.0)
