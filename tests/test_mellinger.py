"""Tests of the firmware's Mellinger controller (quadmppi.control.mellinger) against formulas and hand values."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from test_firmware import LAGGED
from test_firmware import _fly as fly_firmware

from quadmppi.control.mellinger import GRAVITY_FIRMWARE, FirmwareMellinger, MellingerGains
from quadmppi.control.tracker import Controller
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, cf2x
from quadmppi.core.state import DroneState
from quadmppi.sim import make_sim
from quadmppi.tasks.sampled import SetpointStream
from quadmppi.tasks.trajectories import Hover


def _fly(trajs, gains=None, **kw):
    return fly_firmware(trajs, controller=FirmwareMellinger(gains=gains), **kw)


def test_is_a_controller_with_firmware_defaults():
    c = FirmwareMellinger()
    assert isinstance(c, Controller)
    g = c.gains
    assert (g.mass, g.mass_thrust, g.kp_xy, g.kd_xy, g.ki_xy, g.kp_z, g.kd_z, g.ki_z) == (0.029, 132000, 0.4, 0.2, 0.05,
                                                                                       1.25, 0.4, 0.05)
    assert (g.kR_xy, g.kw_xy, g.kR_z, g.kw_z, g.ki_m_z, g.kd_omega_rp) == (70000, 20000, 60000, 12000, 500, 200)


def test_hover_offset_is_the_thrust_deficit_over_kp():
    """Without the z integral the drone settles where k_p,z·e_z makes up what m_assumed·g·132000 PWM lacks of the
    CF2X's hover thrust: e_z = (T_hover − m·g·k_T)/(k_T·k_p,z), T_hover the PWM of the CF2X's hover speed."""
    gains = replace(MellingerGains(), ki_z=0.0)
    pos, att, st = _fly([Hover((0.0, 0.0, 1.0), 6.0)], gains=gains)
    p = cf2x()
    slope, offset = p.pwm_to_rpm
    hover_pwm = (p.hover_rpm - offset) / slope
    deficit_n = (hover_pwm - gains.mass * GRAVITY_FIRMWARE * gains.mass_thrust) / gains.mass_thrust
    # near hover the thrust is linear in PWM only to first order: RPM² ∝ (slope·PWM + offset)², so the offset that
    # makes it up is the deficit over k_p,z to first order
    assert not st.crashed.any()
    assert 1.0 - pos[-1, 0, 2] == pytest.approx(deficit_n / gains.kp_z, rel=0.05)
    assert np.abs(pos[-48:, 0, :2]).max() < 1e-3 and np.abs(att[-48:]).max() < math.radians(0.2)


def test_hover_holds_with_the_integral():
    pos, att, st = _fly([Hover((0.0, 0.0, 1.0), 3.0)])
    assert not st.crashed.any()
    assert np.abs(pos[-48:] - [0, 0, 1.0]).max() < 0.01
    assert np.abs(att[-48:]).max() < math.radians(0.5)


@pytest.mark.parametrize("axis", [0, 1, 2], ids=["x", "y", "z"])
def test_step_in_each_axis_settles_without_coupling(axis):
    goal = np.array([0.0, 0.0, 1.0])
    goal[axis] += 0.3
    pos, att, st = _fly([Hover(tuple(goal), 8.0)])
    assert not st.crashed.any()
    assert abs(pos[-1, 0, axis] - goal[axis]) < 0.01
    off = np.abs(pos[:, 0] - [0.0, 0.0, 1.0])
    for other in (a for a in range(3) if a != axis):
        # the thrust is F·z_B: the tilt is compensated, so a lateral step barely moves the height
        assert off[:, other].max() < (0.02 if other == 2 else 0.005)
        assert off[-1, other] < 0.01


def test_step_signs():
    """+x needs +pitch (nose down), +y needs −roll (right-handed roll about x)."""
    _, att_x, _ = _fly([Hover((0.3, 0.0, 1.0), 1.0)], steps=10)
    _, att_y, _ = _fly([Hover((0.0, 0.3, 1.0), 1.0)], steps=10)
    assert att_x[5:, 0, 1].min() > 0 and abs(att_x[5:, 0, 0]).max() < 1e-3
    assert att_y[5:, 0, 0].max() < 0 and abs(att_y[5:, 0, 1]).max() < 1e-3


def test_ramp_lag_is_kd_over_kp():
    """A PD on position with no velocity set follows a ramp at v with e = k_d·v/k_p: a lag of k_d/k_p = 0.5 s in x."""
    gains = replace(MellingerGains(), ki_xy=0.0)
    v, t = 0.3, np.arange(0.0, 12.0, 0.01)
    sp = np.stack([v * t, np.zeros_like(t), np.ones_like(t)], axis=1)
    pos, _, st = _fly([SetpointStream(t, sp)], gains=gains)
    times = np.arange(len(pos)) * DT_CTRL
    late = (times > 6.0) & (times < 11.0)
    lag = (v * times[late] - pos[late, 0, 0]) / v
    assert not st.crashed.any()
    assert np.mean(lag) == pytest.approx(gains.kd_xy / gains.kp_xy, abs=0.03)


def test_yaw_is_held_and_a_yaw_error_is_turned_back():
    """0.2 rad off the held heading (the held heading is moved, the drone starts at 0): it turns the right way, arrives
    and does not overshoot far."""
    sim = make_sim("explicit", 1, effects=LAGGED)
    st = sim.reset(DroneState.hover([[0.0, 0.0, 1.0]]))
    ctrl = FirmwareMellinger()
    ctrl.reset(st, [Hover((0.0, 0.0, 1.0), 6.0)])
    ctrl._yaw_d = np.array([0.2])  # the heading it must turn to
    yaw = []
    for k in range(ctrl._episode.n_steps):
        st = sim.step(ctrl.command(st, k * DT_CTRL), inner=ctrl.inner_loop)
        yaw.append(float(st.rpy[0, 2]))
    yaw = np.array(yaw)
    assert not st.crashed.any()
    assert yaw[5] > 0.0 and abs(yaw[-1] - 0.2) < 0.01  # turns the right way and arrives
    assert yaw.max() < 0.2 * 1.3  # without a large overshoot


def test_no_thrust_resets_the_integrals():
    st = DroneState.hover([[0.0, 0.0, 1.0]])
    c = FirmwareMellinger()
    c.reset(st, [Hover((0.0, 0.0, 3.0), 1.0)], thrust=40000.0)
    assert c._i_pos[0, 2] > 0
    falling = DroneState.from_array(st.as_array().copy())
    falling.vel[:] = [0.0, 0.0, 50.0]  # rising so fast that F_z < 0: no thrust
    c.command(falling, 0.0)
    assert np.all(c.last_pwm == 0.0) and np.all(c._i_pos == 0.0) and np.all(c._i_att == 0.0)


def test_a_batch_flies_as_single_drones():
    trajs = [Hover((0.3, 0.0, 1.0), 2.0), Hover((0.0, -0.2, 1.2), 2.0)]
    both, _, _ = _fly(trajs)
    for i, tr in enumerate(trajs):
        one, _, _ = _fly([tr], start=DroneState.hover([[0.0, 0.0, 1.0]]))
        np.testing.assert_allclose(both[:, i], one[:, 0], atol=1e-9)


def test_starting_in_flight_presets_the_z_integral():
    st = DroneState.hover([[0.0, 0.0, 1.0]])
    c = FirmwareMellinger()
    g = c.gains
    c.reset(st, [Hover((0.0, 0.0, 1.0), 1.0)], thrust=g.mass * GRAVITY_FIRMWARE * g.mass_thrust + 0.01 * g.mass_thrust)
    assert c._i_pos[0, 2] == pytest.approx(0.01 / g.ki_z)  # 0.2 m·s, inside the ±0.4 range
    c.reset(st, [Hover((0.0, 0.0, 1.0), 1.0)], thrust=60000.0)
    assert c._i_pos[0, 2] == g.i_range_z


def test_bad_settings_are_named():
    with pytest.raises(ConfigError, match="kp_xy=-1"):
        MellingerGains(kp_xy=-1.0)
    with pytest.raises(ConfigError, match="mass=0"):
        MellingerGains(mass=0.0)
    with pytest.raises(ConfigError, match="inner_hz=10"):
        FirmwareMellinger(inner_hz=10.0)
    with pytest.raises(ConfigError, match="before command"):
        FirmwareMellinger().command(DroneState.hover([[0.0, 0.0, 1.0]]), 0.0)
    with pytest.raises(ConfigError, match="thrust="):
        FirmwareMellinger().reset(DroneState.hover([[0.0, 0.0, 1.0]]), [Hover((0.0, 0.0, 1.0), 1.0)], thrust=-5.0)
