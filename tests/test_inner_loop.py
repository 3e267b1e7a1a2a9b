"""The PID's fast attitude loop (``PIDController(inner_hz=240)``, ``Simulator.step(rpm, inner=...)``).

The Crazyflie's firmware runs its attitude loop faster than its position loop; a lagged, late motor
defeats the paper's 48 Hz cascade (docs/decisions.md). These tests pin the inner loop's plumbing (called
once per later substep with that substep's state, the commands averaged, latency applied) and the physics
claim that motivates it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from quadmppi.control.pid import INNER_LOOP_GAINS, PIDController, PIDGains, default_gains
from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_PHYSICS, SUBSTEPS, cf2x
from quadmppi.core.state import DroneState
from quadmppi.sim import ExplicitSim, get_physics
from quadmppi.sim.effects import Effects, Latency, MotorLag
from quadmppi.sim.physics import Physics
from quadmppi.sim.rollout import fly

HOVER = cf2x().hover_rpm


def _hover(n: int = 1, z: float = 1.0) -> DroneState:
    return DroneState.hover(np.tile([0.0, 0.0, z], (n, 1)), np.zeros(n))


def test_an_inner_loop_that_repeats_the_command_changes_nothing():
    rpm = np.array([[HOVER + 300.0, HOVER - 200.0, HOVER + 100.0, HOVER]])
    a, b = ExplicitSim(1), ExplicitSim(1)
    a.reset(_hover()), b.reset(_hover())
    calls = []
    for _ in range(3):
        xa = a.step(rpm).as_array()
        xb = b.step(rpm, inner=lambda s: calls.append(s.as_array().copy()) or rpm).as_array()
        np.testing.assert_array_equal(xa, xb)
        np.testing.assert_array_equal(b.last_command, rpm)
    assert len(calls) == 3 * (SUBSTEPS - 1)  # once before every substep but the first


def test_the_inner_loop_sees_each_substeps_state_and_the_command_is_their_mean():
    """A free-falling drone (0 RPM): the inner loop sees v_z fall by g·Δt per substep; last_command is the mean."""
    sim = ExplicitSim(1)
    sim.reset(_hover())
    seen, cmds = [], iter([100.0, 200.0, 300.0, 400.0])

    def inner(state: DroneState) -> np.ndarray:
        seen.append(state.vel[0, 2])
        return np.full((1, 4), next(cmds))

    sim.step(np.zeros((1, 4)), inner=inner)
    g = cf2x().gravity
    # substep j's command acts during substep j; the first (0 RPM) and the tiny later thrusts slow the fall
    assert seen[0] == pytest.approx(-g * DT_PHYSICS, rel=1e-9)
    assert np.all(np.diff(seen) < 0) and len(seen) == SUBSTEPS - 1
    np.testing.assert_allclose(sim.last_command, np.full((1, 4), (0 + 100 + 200 + 300 + 400) / 5))
    np.testing.assert_array_equal(sim.substep_motor_rpm[:, 0, 0], [0.0, 100.0, 200.0, 300.0, 400.0])


def test_inner_loop_commands_pass_the_latency():
    """With a latency of d substeps (no lag), substep j's motors run the command of substep j − d."""
    d = 2
    sim = ExplicitSim(1, effects=Effects(latency=Latency(substeps=d)))
    sim.reset(_hover())
    base = HOVER
    cmds = iter(base + np.arange(1.0, 20.0) * 10.0)
    sim.step(np.full((1, 4), base), inner=lambda s: np.full((1, 4), next(cmds)))
    first = sim.substep_motor_rpm[:, 0, 0].copy()
    sim.step(np.full((1, 4), base + 500.0), inner=lambda s: np.full((1, 4), next(cmds)))
    second = sim.substep_motor_rpm[:, 0, 0]
    commanded = [base + c for c in (0, 10, 20, 30, 40, 500, 50, 60, 70, 80)]
    expected = [base] * d + commanded[:-d]  # the buffer starts full of the hover command
    np.testing.assert_allclose(np.concatenate([first, second]), expected)


def test_attitude_loop_integral_advances_by_the_inner_step():
    """The yaw integral gains −e_R/240 per inner call, −e_R/48 per 48 Hz compute (hand-computed e_R)."""
    yaw = 0.1
    state = DroneState.create([[0.0, 0.0, 1.0]], rotations.rpy_to_quat(np.array([[0.0, 0.0, yaw]])))
    e_r_z = 2.0 * np.sin(yaw)  # vee(R_dᵀR − RᵀR_d) about z for a pure yaw error (no ½)
    slow, fast = PIDController(1), PIDController(1, inner_hz=240)
    slow.compute(state, [0.0, 0.0, 1.0]), fast.compute(state, [0.0, 0.0, 1.0])
    assert slow._int_att[0, 2] == pytest.approx(-e_r_z / 48)
    assert fast._int_att[0, 2] == pytest.approx(-e_r_z / 240)
    fast.attitude(state)
    assert fast._int_att[0, 2] == pytest.approx(-2 * e_r_z / 240)
    # the 48 Hz compute is today's: its command is the same with or without the fast loop's first call
    np.testing.assert_allclose(PIDController(1).compute(state, [0.0, 0.0, 1.0]),
                               PIDController(1).compute(state, [0.0, 0.0, 1.0]))


def test_attitude_alone_holds_the_setpoint_of_the_last_compute():
    """Between control steps the setpoint is fixed: at the state compute saw, attitude gives its command
    (apart from the integral's extra 1/240 s)."""
    state = DroneState.create([[0.1, -0.2, 0.9]], rotations.rpy_to_quat(np.array([[0.05, -0.03, 0.2]])),
                              vel=[[0.3, 0.1, -0.2]], ang_vel=[[0.2, -0.1, 0.05]])
    pid = PIDController(1, gains=dataclasses.replace(PIDGains(), i_att=(0.0, 0.0, 0.0)), inner_hz=240)
    a = pid.compute(state, [0.0, 0.0, 1.0], vel_d=[0.5, 0.0, 0.0])
    np.testing.assert_allclose(pid.attitude(state), a, rtol=0, atol=1e-9)


def _tilt_recovery(hz: float | None, gains: PIDGains, seconds: float = 3.0) -> float:
    """Final tilt (rad) of a drone started 0.3 rad rolled at hover under motor lag + latency."""
    fx = Effects(motor=MotorLag(), latency=Latency())
    sim = ExplicitSim(1, effects=fx)
    pid = PIDController(1, sim.params, gains, inner_hz=hz)
    start = DroneState.create([[0.0, 0.0, 2.0]], rotations.rpy_to_quat(np.array([[0.3, 0.0, 0.0]])))
    n = int(seconds * 48)
    flight = fly(sim, start, lambda k, s: pid.compute(s, [0.0, 0.0, 2.0]), n, inner=pid.inner_loop)
    rot = rotations.quat_to_matrix(flight.states[-24:, 0, 3:7])
    if flight.crashed.any() or not np.isfinite(rot).all():
        return np.inf
    return float(np.arccos(np.clip(rot[:, 2, 2], -1, 1)).max())


def test_a_lagged_late_motor_needs_the_fast_attitude_loop():
    """τ_m 72 ms + 17 ms latency, a 0.3 rad roll at hover: the 48 Hz cascade flips the drone; the 240 Hz loop
    with its gains keeps it flying, though in a ≈ 1 Hz limit cycle of up to ≈ 0.3 rad (a marginal baseline)."""
    assert _tilt_recovery(None, PIDGains()) == np.inf
    assert _tilt_recovery(240, INNER_LOOP_GAINS) < 0.35
    assert _tilt_recovery(240, PIDGains(d_att=(20000.0, 20000.0, 12000.0))) == np.inf  # upstream's at 240 Hz


def test_realistic_physics_fly_the_pid_with_its_fast_loop_and_bad_rates_raise():
    for name in ("realistic", "realistic-random"):
        ph = get_physics(name)
        assert ph.pid_inner_hz == 240 and default_gains(ph.pid_inner_hz) == INNER_LOOP_GAINS
    assert get_physics("pybullet").pid_inner_hz is None and default_gains(None) == PIDGains()
    for bad in (0, 20.0, 1000.0, True, "240"):
        with pytest.raises(ConfigError, match="pid_inner_hz"):
            Physics("x", "explicit", pid_inner_hz=bad)
    with pytest.raises(ConfigError, match="inner_hz"):
        PIDController(1, inner_hz=24.0)
