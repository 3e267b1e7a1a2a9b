"""The realistic effects (quadmppi/sim/effects.py), each against its own formula, in both backends."""

import dataclasses
import math
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from gymnasium.utils.env_checker import check_env

from quadmppi.core import aero, rotations
from quadmppi.core.constants import RPM_TO_RAD_S
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, DT_PHYSICS, cf2x
from quadmppi.core.state import DroneState
from quadmppi.sim import (
    PHYSICS_NAMES,
    STAGED_PHYSICS,
    Battery,
    DrydenGust,
    Effects,
    EstimateNoise,
    Latency,
    MotorLag,
    ParamSpread,
    RandomEffects,
    Wind,
    get_physics,
    make_sim,
)
from quadmppi.sim import effects as fx
from quadmppi.sim import effects_state as fxs
from quadmppi.sim.env import HoverEnv
from quadmppi.sim.rollout import fly

BACKENDS = ["explicit", "pybullet"]
ROOT = Path(__file__).resolve().parents[1]


def sim_for(backend, n=1, **kw):
    if backend == "pybullet":
        kw.setdefault("damping", 0.0)
    return make_sim(backend, n, **kw)


def hover(n=1, z=1.0):
    return DroneState.hover(np.tile([0.0, 0.0, z], (n, 1)))


# -- every effect off: today's simulators, bit for bit ----------------------------------------------

# the flight below as the code before the effects existed flew it (GOLDEN's docstring says why not a hash).
GOLDEN = {  # drone 0's final state, the sample at which drone 1 has crashed and where it lies (recorded at ec137c0)
    "explicit": ([-0.190119653259, -0.354356726239, 0.878423352241, 0.672853748477, -0.240070365459, 0.058542067485,
                  0.697285364198, -1.096282187371, -2.239309990642, -1.214284881268, 5.157150848369, -0.112907490093,
                  0.401966089527], 22, [0.702376821881, -0.39029158985, 0.011085960193]),
    "pybullet": ([-0.20834699978, -0.395096802076, 0.857214136028, 0.688352800533, -0.231659379944, 0.074105381141,
                  0.683383308378, -1.105080252876, -2.369003296864, -1.354790998517, 3.986795111886, 0.449194114497,
                  0.726741756317], 19, [0.621829555688, -0.316987855745, 0.054227248869]),
    "pybullet-aero": ([-0.203083345547, -0.385190403183, 0.85942763461, 0.688389876593, -0.231636923499,
                       0.074140937779, 0.68334971634, -1.063351986878, -2.288580900637, -1.329201897836,
                       3.985490232287, 0.450599348018, 0.726744376634], 25, [0.79118804166, -0.456579844759,
                                                                            0.037795078476]),
}
"""The flights of :func:`_golden_flight` before the effects existed, to 1e-9: a recorded hash of the states held only
on one CPU (the last bits of NumPy's and PyBullet's float maths differ between AVX2 and AVX-512 machines; the
hashes recorded on an AVX-512 machine failed on an AVX2 one), so bit-identity is checked within the run."""
NEUTRAL = Effects(motor=MotorLag(0.0), latency=Latency(0), spread=ParamSpread())
"""Effects switched on at values that change nothing: lag 0, latency 0, every factor 1."""


def _golden_flight(physics, **kw):
    sim = make_sim(physics, 2, **kw)
    u = sim.params.hover_rpm * (1 + 0.05 * np.random.default_rng(42).standard_normal((48, 2, 4)))
    start = DroneState.hover(np.array([[0.0, 0.0, 1.0], [0.5, -0.2, 0.1]]))  # the second drone crashes
    return fly(sim, start, lambda k, s: u[k], 48)


@pytest.mark.parametrize("physics", list(GOLDEN))
@pytest.mark.parametrize("effects", [None, Effects(), NEUTRAL], ids=["none", "all-off", "neutral"])
def test_every_effect_off_is_bit_identical_to_today(physics, effects):
    flight = _golden_flight(physics, effects=effects)
    bare = flight if effects is None else _golden_flight(physics)
    np.testing.assert_array_equal(flight.states, bare.states)  # effects off: bit-identical to no effects
    final, k_crash, wreck = GOLDEN[physics]
    np.testing.assert_allclose(flight.states[-1, 0], final, rtol=1e-9, atol=1e-11)
    assert int(np.argmax(flight.crashed[:, 1])) == k_crash
    np.testing.assert_allclose(flight.states[-1, 1, :3], wreck, rtol=1e-9, atol=1e-11)
    assert flight.observed is None


@pytest.mark.parametrize("effects", [None, Effects(motor=MotorLag())])
def test_without_estimate_noise_the_policy_gets_the_true_state_object(effects, params):
    sim = make_sim("explicit", 2, effects=effects)
    s = sim.reset(hover(2))
    assert sim.observe(s) is s
    seen = []

    def policy(k, state):
        seen.append(state.as_array())
        return np.full((2, 4), params.hover_rpm * (1 + 0.01 * k))

    flight = fly(sim, hover(2), policy, 10)
    np.testing.assert_array_equal(np.array(seen), flight.states[:-1])  # each step's own state
    assert flight.observed is None


# -- 1. motor lag -----------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
def test_motor_step_response_reaches_63_percent_at_tau(backend, params):
    tau = 0.072
    sim = sim_for(backend, effects=Effects(motor=MotorLag(tau)))
    sim.reset(hover())
    w0, u1 = params.hover_rpm, 1.2 * params.hover_rpm
    np.testing.assert_allclose(sim.motor_rpm, w0, rtol=0, atol=1e-9)  # reset to the hover speed
    omegas, vz = [], []
    for _ in range(6):
        s = sim.step(np.full((1, 4), u1))
        omegas.append(sim.substep_motor_rpm[:, 0, 0])
        vz.append(s.vel[0, 2])
    omega = np.concatenate(omegas)  # speed used in substep k = 1..30, at the end of k·Δt of lag
    k = np.arange(1, omega.size + 1)
    np.testing.assert_allclose(omega, u1 + (w0 - u1) * np.exp(-k * DT_PHYSICS / tau), rtol=1e-12)
    frac = (omega - w0) / (u1 - w0)
    i = int(np.argmax(frac >= 1 - math.exp(-1)))
    t63 = (i + (1 - math.exp(-1) - frac[i - 1]) / (frac[i] - frac[i - 1])) * DT_PHYSICS  # k=i ↔ frac[i-1]
    assert abs(t63 - tau) < 0.1 * DT_PHYSICS
    # the thrust follows the lagged motors: v_z = Σ_k (4 kf ω_k² / m − g)·Δt (semi-implicit Euler)
    expected = np.cumsum(4 * params.kf * omega**2 / params.mass - params.gravity) * DT_PHYSICS
    np.testing.assert_allclose(vz, expected[4::5], rtol=1e-9, atol=1e-12)


# -- 2. latency -------------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("delay", [4, 7])
@pytest.mark.parametrize("lag", [None, MotorLag(0.03)])
def test_latency_shifts_the_response_by_exactly_the_set_substeps(backend, delay, lag, params):
    cmds = params.hover_rpm * (1 + 0.1 * np.random.default_rng(3).standard_normal((8, 1, 4)))

    def motor_sequence(effects):
        sim = sim_for(backend, effects=effects)
        sim.reset(hover())
        out = []
        for u in cmds:
            sim.step(u)
            out.append(sim.substep_motor_rpm[:, 0])
        return np.concatenate(out)

    base = motor_sequence(Effects(motor=lag) if lag else None)
    late = motor_sequence(Effects(motor=lag, latency=Latency(delay)))
    np.testing.assert_array_equal(late[delay:], base[:-delay])  # exactly shifted, bit for bit
    np.testing.assert_allclose(late[:delay], params.hover_rpm, rtol=1e-15)  # the hover held at reset


# -- 3. battery sag ---------------------------------------------------------------------------------


def test_battery_defaults_reproduce_the_facts(params):
    b = Battery()
    i_hover = b.current(np.full(4, params.hover_rpm))
    assert b.r_internal == pytest.approx((4.01 - 3.30) / 4.4)
    assert float(b.current(np.full(4, fx.PWM94_RPM))) == pytest.approx(4.4)  # 94 % PWM draws 4.4 A
    assert float(i_hover) == pytest.approx(2.17, abs=0.01)  # ≈ 7 min of hover on 250 mAh
    assert float(b.voltage(0.0, i_hover)) == pytest.approx(b.v_ref, abs=1e-12)  # full pack: nominal thrust
    assert float(b.voltage(i_hover * 300.0, i_hover)) == pytest.approx(3.5, abs=1e-9)  # 5 min: 3.5 V
    assert float(b.voltage(0.0, 0.0)) == 4.2
    # the idle → 50 % PWM point of the facts (3.71 V) is not fitted, only predicted
    v50 = 4.01 - b.r_internal * float(b.current(np.full(4, 0.2685 * 0.5 * 65535 + 4070.3)))
    assert v50 == pytest.approx(3.71, abs=0.03)


@pytest.mark.parametrize("backend", BACKENDS)
def test_sag_lowers_hover_thrust_as_modelled(backend, params):
    b = Battery()
    i_hover = float(b.current(np.full(4, params.hover_rpm)))
    drawn = i_hover * 300.0  # five minutes into a hover flight
    sim = sim_for(backend, effects=Effects(battery=dataclasses.replace(b, initial_drawn=drawn)))
    sim.reset(hover())
    s = sim.step(np.full((1, 4), params.hover_rpm))
    # by hand: each substep ω = u·V/V_ref, V from the charge drawn and the last substep's current
    w, q, vz = params.hover_rpm, drawn, 0.0
    for _ in range(5):
        i = b.current_coeff * 4 * w**2
        v = b.v_full - b.dvoc_dq * q - b.r_internal * i
        q += i * DT_PHYSICS
        w = params.hover_rpm * v / b.v_ref
        vz += (4 * params.kf * w**2 / params.mass - params.gravity) * DT_PHYSICS
    assert s.vel[0, 2] == pytest.approx(vz, rel=1e-9)
    # the sag's fixed point: V = V_oc(q) − R·c_I·4·(u·V/V_ref)², thrust (V/V_ref)² of the weight (3.55 V, 0.85)
    k = b.r_internal * b.current_coeff * 4 * (params.hover_rpm / b.v_ref) ** 2

    def fixed_point(q):
        return (-1 + math.sqrt(1 + 4 * k * (b.v_full - b.dvoc_dq * q))) / (2 * k)

    v1 = s.vel[0, 2]
    s = sim.step(np.full((1, 4), params.hover_rpm))  # the second step flies at the fixed point
    v_eq = fixed_point(sim.charge_drawn[0])
    assert sim.battery_voltage[0] == pytest.approx(v_eq, rel=1e-6)
    assert (s.vel[0, 2] - v1) / DT_CTRL == pytest.approx(params.gravity * ((v_eq / b.v_ref) ** 2 - 1), rel=1e-4)
    assert (v_eq / b.v_ref) ** 2 == pytest.approx(0.851, abs=0.002)


def test_five_minute_hover_sags_to_3_5_volts_and_needs_10_percent_more_command(params):
    """A z-held hover, the last 20 s of a 300 s flight: the pack is at 3.5 V loaded; the command rises as V_ref/V.

    (The whole 300 s integrate the same way: the battery state alone is checked over 300 s below.)
    """
    b = Battery()
    i_hover = float(b.current(np.full(4, params.hover_rpm)))
    sim = make_sim("explicit", 1, effects=Effects(battery=dataclasses.replace(b, initial_drawn=280 * i_hover)))
    sim.reset(hover())
    s, u = sim.state(), params.hover_rpm
    for _ in range(20 * 48):
        v = sim.battery_voltage[0] if np.isfinite(sim.battery_voltage[0]) else b.v_ref
        accel = params.gravity + 4.0 * (1.0 - s.pos[0, 2]) - 3.0 * s.vel[0, 2]  # PD on height
        u = params.hover_rpm * b.v_ref / v * math.sqrt(accel / params.gravity)
        s = sim.step(np.full((1, 4), u))
    assert abs(s.pos[0, 2] - 1.0) < 1e-3
    assert sim.charge_drawn[0] == pytest.approx(i_hover * 300.0, rel=1e-3)
    assert sim.battery_voltage[0] == pytest.approx(3.5, abs=2e-3)
    assert u == pytest.approx(b.hover_command(params.hover_rpm, i_hover * 300.0), rel=1e-3)
    assert u / params.hover_rpm == pytest.approx(b.v_ref / 3.5, rel=1e-3)  # ≈ 1.10


def test_the_battery_state_integrates_300_s_of_hover(params):
    b = Battery()
    state = fxs.EffectState([Effects(battery=b)], params, np.random.default_rng(0), np.random.default_rng(1))
    hover_speed = np.full((1, 4), params.hover_rpm)
    state.reset(hover_speed)
    volts = [state.voltage[0]]
    for k in range(300 * 240):
        cmd = hover_speed * b.v_ref / state.voltage[0]  # the command that keeps the motors at hover speed
        np.testing.assert_allclose(state.substep(cmd), hover_speed, rtol=2e-6) if k % 7200 == 0 else state.substep(cmd)
        if (k + 1) % 14400 == 0:
            volts.append(state.voltage[0])
    np.testing.assert_allclose(volts, np.linspace(b.v_ref, 3.5, 6), atol=2e-4)  # linear 3.85 → 3.5 V in 5 min


# -- 4. parameter spread ----------------------------------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
def test_spread_changes_hover_rpm_as_mg_over_4kf_says(backend, params):
    spread = ParamSpread(mass=1.1, inertia=(1.2, 1.2, 1.35), kf=0.92, km=1.1)
    sim = sim_for(backend, effects=Effects(spread=spread))
    true_hover = math.sqrt(1.1 * params.mass * params.gravity / (4 * 0.92 * params.kf))
    assert sim.hover_rpm[0] == pytest.approx(true_hover, rel=1e-12)
    assert true_hover / params.hover_rpm == pytest.approx(math.sqrt(1.1 / 0.92))
    assert sim.params == params  # the nominal parameters (the analytical model's) are unchanged
    sim.reset(hover())
    np.testing.assert_allclose(sim.motor_rpm, true_hover, rtol=1e-12)
    for _ in range(48):  # the drone's own hover speed holds it
        s = sim.step(np.full((1, 4), true_hover))
    assert abs(s.pos[0, 2] - 1.0) < 1e-9 and abs(s.vel[0, 2]) < 1e-9
    sim.reset(hover())
    s = sim.step(np.full((1, 4), params.hover_rpm))  # the nominal hover no longer does
    assert s.vel[0, 2] / DT_CTRL == pytest.approx(params.gravity * (0.92 / 1.1 - 1), rel=1e-9)
    # torques act on the scaled inertia: raise motors 2, 3 by δ → ṗ = L/√2·2kf'·(2ωδ+δ²)/(1.2·Ixx), plus km'
    sim.reset(hover())
    u = np.full((1, 4), true_hover)
    u[0, 2:] += 50.0
    s = sim.step(u)
    arm = params.motor_positions[2, 1]
    tau_x = 2 * arm * 0.92 * params.kf * ((true_hover + 50) ** 2 - true_hover**2)
    assert s.ang_vel[0, 0] / DT_CTRL == pytest.approx(tau_x / (1.2 * params.inertia[0]), rel=1e-3)
    sim.reset(hover())
    u = np.full((1, 4), true_hover)
    u[0, [1, 3]] += 50.0
    s = sim.step(u)
    tau_z = 2 * 1.1 * params.km * ((true_hover + 50) ** 2 - true_hover**2)
    assert s.ang_vel[0, 2] / DT_CTRL == pytest.approx(tau_z / (1.35 * params.inertia[2]), rel=1e-3)


def test_pybullet_bodies_carry_each_drones_mass_and_inertia(params):
    import pybullet as p

    drones = [Effects(spread=ParamSpread(mass=f, inertia=(f, f, 1.2 * f))) for f in (0.9, 1.15)]
    sim = make_sim("pybullet", 2, effects=drones)
    sim.reset(hover(2))
    for body, f in zip(sim._ids, (0.9, 1.15), strict=True):
        info = p.getDynamicsInfo(body, -1, physicsClientId=sim._client)
        assert info[0] == pytest.approx(f * params.mass, rel=1e-12)
        np.testing.assert_allclose(info[2], np.array(params.inertia) * (f, f, 1.2 * f), rtol=1e-6)


# -- 5. wind ----------------------------------------------------------------------------------------


def test_dryden_filters_have_the_spectrums_variance():
    """The forming filters' stationary variance, and the spectrum's integral, are σ² (the MIL-F-8785C norm)."""
    from scipy.integrate import quad
    from scipy.linalg import solve_continuous_lyapunov

    g = DrydenGust(sigma=(0.5, 0.4, 0.3), length=(7.8, 6.0, 1.0), airspeed=3.0)
    for axis, (a, b, c) in enumerate(g.filters()):
        p = solve_continuous_lyapunov(a, -math.pi * b @ b.T)
        assert (c @ p @ c.T).item() == pytest.approx(g.sigma[axis] ** 2, rel=1e-9)
        integral = quad(lambda w, ax=axis: g.psd(w)[ax], 0, np.inf, limit=200)[0]
        assert integral == pytest.approx(g.sigma[axis] ** 2, rel=1e-6)


def test_low_altitude_dryden_follows_mil_f_8785c():
    g = DrydenGust.low_altitude(2.0, height=1.0)
    h_ft = 1.0 / 0.3048
    assert g.length[2] == 1.0 and g.length[0] == g.length[1] == pytest.approx(1.0 / (0.177 + 0.000823 * h_ft) ** 1.2)
    assert g.sigma[2] == pytest.approx(0.2) and g.sigma[0] == pytest.approx(0.2 / (0.177 + 0.000823 * h_ft) ** 0.4)
    assert g.airspeed == 2.0


def test_dryden_gust_statistics_match_the_spectrum():
    """A long seeded run: variance and autocorrelation at one correlation time against the spectrum.

    Tolerance: 5 standard errors of the sample variance, SE/σ² = √(2·T_ρ/(T·N)) with T_ρ = ∫ρ(τ)²dτ
    (= L/V for u, 0.625·L/V for v and w), T = 300 s per drone, N = 64 independent drones (≈ 6 % for u).
    """
    gust = DrydenGust(sigma=(0.4, 0.3, 0.2), length=(7.5, 6.0, 1.5), airspeed=5.0)
    n, steps = 64, 300 * 240
    field = fxs.GustField([gust] * n, np.tile(np.eye(3), (n, 1, 1)), np.random.default_rng(7))
    series = np.empty((steps, n, 3))
    for k in range(steps):
        series[k] = field.step()
    t_corr = np.array(gust.length) / gust.airspeed
    t_rho = t_corr * np.array([1.0, 0.625, 0.625])
    se = np.sqrt(2 * t_rho / (steps * DT_PHYSICS * n))
    var = series.var(axis=0).mean(axis=0)
    np.testing.assert_array_less(np.abs(var / np.square(gust.sigma) - 1), 5 * se)
    # autocorrelation at lag T = L/V: e^{-1} (u) and (1 − 1/2)·e^{-1} (v, w), the Dryden correlation functions
    for axis, expect in ((0, math.exp(-1)), (1, 0.5 * math.exp(-1)), (2, 0.5 * math.exp(-1))):
        lag = int(round(t_corr[axis] / DT_PHYSICS))
        x = series[:, :, axis]
        rho = (x[lag:] * x[:-lag]).mean() / x.var(axis=0).mean()
        assert rho == pytest.approx(expect, abs=5 * se[axis])


def test_gusts_are_seeded_per_episode():
    eff = Effects(wind=Wind((1.0, 0.0, 0.0), DrydenGust.low_altitude(1.0)))
    a, b = make_sim("explicit", 2, effects=eff, seed=3), make_sim("explicit", 2, effects=eff, seed=3)

    def winds(sim, episode):
        sim.reset(hover(2), episode=episode)
        out = []
        for _ in range(20):
            sim.step(np.full((2, 4), sim.params.hover_rpm))
            out.append(sim.wind)
        return np.array(out)

    np.testing.assert_array_equal(winds(a, 0), winds(b, 0))
    assert not np.array_equal(winds(a, 0), winds(a, 1))
    assert not np.array_equal(winds(a, 0)[:, 0], winds(a, 0)[:, 1])  # each drone its own gusts


@pytest.mark.parametrize("backend", BACKENDS)
def test_wind_pushes_through_the_drag_model(backend, params):
    """Steady wind w, no gust: F = drag_body(ω, −Rᵀw) = +k_xy·Σω·w at hover, in both backends."""
    wind = (2.0, -1.0, 0.0)
    sim = sim_for(backend, effects=Effects(wind=Wind(wind, None)))
    sim.reset(hover())
    s = sim.step(np.full((1, 4), params.hover_rpm))
    omega_sum = 4 * params.hover_rpm * RPM_TO_RAD_S
    expected = np.array([params.drag_xy, params.drag_xy, params.drag_z]) * omega_sum * wind / params.mass
    np.testing.assert_allclose(s.vel[0] / DT_CTRL, expected, rtol=2e-3, atol=1e-9)
    assert abs(expected[0]) == pytest.approx(0.206 * 2.0, rel=0.01)  # docs/design.md: 0.206 m/s² per m/s


def test_with_drag_on_a_drone_moving_with_the_wind_feels_no_drag(params):
    wind = np.array([1.5, 0.5, 0.0])
    sim = make_sim("pybullet-aero", 1, damping=0.0, effects=Effects(wind=Wind(tuple(wind), None)))
    sim.reset(DroneState.create([[0.0, 0.0, 1.0]], vel=wind[None]))
    s = sim.step(np.full((1, 4), params.hover_rpm))
    np.testing.assert_allclose(s.vel[0, :2], wind[:2], atol=1e-9)  # airspeed 0: no horizontal force
    still = make_sim("pybullet-aero", 1, damping=0.0)
    still.reset(DroneState.create([[0.0, 0.0, 1.0]], vel=wind[None]))
    assert np.abs(still.step(np.full((1, 4), params.hover_rpm)).vel[0, :2] - wind[:2]).max() > 1e-4


# -- 6. estimate noise ------------------------------------------------------------------------------


def test_estimate_noise_has_the_set_std_and_the_recorded_states_ignore_it(params):
    noise = EstimateNoise(pos=(0.01, 0.02, 0.005), att=(0.01, 0.01, 0.03), vel=(0.03, 0.05, 0.02),
                          ang_vel=(0.1, 0.1, 0.25))
    n, steps = 20, 200
    u = params.hover_rpm * (1 + 0.02 * np.random.default_rng(1).standard_normal((steps, n, 4)))
    seen = []

    def policy(k, state):
        seen.append(state.as_array())
        return u[k]

    noisy = fly(make_sim("explicit", n, effects=Effects(estimate=noise)), hover(n), policy, steps)
    exact = fly(make_sim("explicit", n), hover(n), lambda k, s: u[k], steps)
    np.testing.assert_array_equal(noisy.states, exact.states)  # the truth is untouched
    np.testing.assert_array_equal(np.array(seen), noisy.observed[:-1])  # the policy saw the noisy state
    d = noisy.observed - noisy.states
    m = d.shape[0] * d.shape[1]
    tol = 5 / math.sqrt(2 * m)  # 5 standard errors of a sample std
    for sl, want in ((slice(0, 3), noise.pos), (slice(7, 10), noise.vel), (slice(10, 13), noise.ang_vel)):
        np.testing.assert_allclose(d[..., sl].reshape(-1, 3).std(axis=0), want, rtol=tol)
    q_err = rotations.quat_multiply(noisy.states[..., 3:7] * [-1, -1, -1, 1], noisy.observed[..., 3:7])
    rotvec = 2 * q_err[..., :3] * np.sign(q_err[..., 3:4])  # small angles: θ ≈ 2·vec(q)
    np.testing.assert_allclose(rotvec.reshape(-1, 3).std(axis=0), noise.att, rtol=tol)
    np.testing.assert_allclose(np.linalg.norm(noisy.observed[..., 3:7], axis=-1), 1.0, atol=1e-12)


def test_closed_loop_metrics_use_the_true_state(params):
    """A height P-controller fed the noisy estimate: the flight records what the simulator did."""
    sim = make_sim("explicit", 3, effects=Effects(estimate=EstimateNoise()))
    truth = []

    def policy(k, state):
        truth.append(sim.state().as_array())
        return np.tile(params.hover_rpm * (1 + 0.1 * (1.0 - state.pos[:, 2:3])), (1, 4))

    flight = fly(sim, hover(3), policy, 30)
    np.testing.assert_array_equal(np.array(truth), flight.states[:-1])
    assert np.abs(flight.observed - flight.states)[..., 0:3].max() > 1e-3


# -- realistic and realistic-random -----------------------------------------------------------------


def test_the_realistic_worlds_are_pipeline_physics():
    assert not set(STAGED_PHYSICS) & set(PHYSICS_NAMES)
    out = subprocess.run(["make", "--no-print-directory", "names"], cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout.splitlines()  # in every stage
    assert out[0].split(":")[1].split() == ["explicit", "pybullet", "pybullet-aero", "realistic", "realistic-random"]
    r = get_physics("realistic")
    assert r.backend == "pybullet" and set(r.aero) == {"drag", "ground_effect"}
    assert r.effects == Effects.realistic() and set(r.effects.on) == set(fx._EFFECT_TYPES)
    assert isinstance(get_physics("realistic-random").effects, RandomEffects)
    with pytest.raises(ConfigError, match=r"physics='nope' is unknown; allowed: .*pybullet-aero.*realistic-random"):
        get_physics("nope")


def test_realistic_defaults_are_the_issues_values():
    e = Effects.realistic()
    assert e.motor.tau_s == 0.072 and e.latency.substeps == 4 and e.latency.seconds == pytest.approx(4 / 240)
    assert e.spread == ParamSpread() and e.battery == Battery() and e.estimate.ang_vel == (0.1, 0.1, 0.25)
    assert 0 < np.linalg.norm(e.wind.steady) <= 3 and e.wind.gust is not None
    rr = RandomEffects()
    assert (rr.tau_s, rr.latency_substeps, rr.mass, rr.inertia, rr.kf, rr.wind_speed) == (
        (0.03, 0.12), (0, 6), (0.85, 1.15), (0.8, 1.2), (0.9, 1.1), (0.0, 2.0))


def test_realistic_flies_in_both_backends_with_every_effect(params):
    eff = Effects.realistic()
    for backend in BACKENDS:
        sim = sim_for(backend, 2, effects=eff)
        f = fly(sim, hover(2), lambda k, s: np.full((2, 4), params.hover_rpm), 24)
        assert not f.crashed.any() and f.observed is not None and f.motor_rpm.shape == (25, 2, 4)
        assert np.abs(f.states[-1, :, 0]).max() > 1e-3  # the wind moved them
    assert isinstance(make_sim("realistic", 1), type(make_sim("pybullet", 1)))


def test_realistic_random_draws_are_seeded_and_recorded(params):
    a, b, c = (make_sim("realistic-random", 6, seed=s) for s in (5, 5, 6))
    for sim in (a, b, c):
        for _ in range(3):
            sim.reset(hover(6))
    da, db, dc = a.draws, b.draws, c.draws
    assert len(da) == 18 and list(da.episode) == [0] * 6 + [1] * 6 + [2] * 6 and list(da.drone[:6]) == list(range(6))
    assert da.equals(db) and not da.equals(dc)
    assert da.tau_m_s.between(0.03, 0.12).all() and da.latency_substeps.isin(range(7)).all()
    assert da.mass_factor.between(0.85, 1.15).all() and da.kf_factor.between(0.9, 1.1).all()
    assert da.ixx_factor.between(0.8, 1.2).all() and (da.ixx_factor == da.iyy_factor).all()
    assert da.izz_factor.between(0.8, 1.2).all() and da.wind_speed.between(0.0, 2.0).all()
    assert da.tau_m_s.nunique() == 18  # every episode and drone draws anew
    # the simulator flies the recorded drones: hover speeds from the drawn mass and kf, replayable by episode
    a.reset(hover(6), episode=1)
    row = da[da.episode == 1]
    np.testing.assert_allclose(a.hover_rpm, params.hover_rpm * np.sqrt(row.mass_factor / row.kf_factor), rtol=1e-12)
    assert [e.latency.substeps for e in a.drone_effects] == list(row.latency_substeps)

    def replay(sim):
        sim.reset(hover(6), episode=2)
        return np.array([sim.step(np.full((6, 4), params.hover_rpm)).as_array() for _ in range(10)])

    np.testing.assert_array_equal(replay(a), replay(b))


@pytest.mark.parametrize("physics", ["realistic", "realistic-random"])
def test_a_drone_draws_the_same_whatever_the_batch_size(physics, params):
    """Drone i's effects, gusts and estimate noise come from its own stream: in a batch of 2 or of 5 the first
    two drones fly bit for bit alike (an evaluation's episode is the same in a 2-episode trace and in the table)."""
    def flight(n):
        sim = make_sim(physics, n, seed=4)
        sim.reset(hover(n), episode=3)
        u = np.full((n, 4), params.hover_rpm)
        seen = [sim.observe(sim.step(u)).as_array() for _ in range(12)]  # gusts and noise at every step
        return sim.draws, np.array([sim.step(u).as_array() for _ in range(12)]), np.array(seen)

    (d2, x2, o2), (d5, x5, o5) = flight(2), flight(5)
    pd.testing.assert_frame_equal(d2.reset_index(drop=True), d5.iloc[:2].reset_index(drop=True))
    np.testing.assert_array_equal(x2, x5[:, :2])
    np.testing.assert_array_equal(o2, o5[:, :2])
    assert not np.array_equal(o5[:, 0], o5[:, 1])  # and the drones differ from each other


@pytest.mark.parametrize("physics", ["realistic-random", "explicit-random"])
def test_a_drone_of_a_batch_flies_alone_with_its_index(physics, params):
    """``drone_ids=[i]``: drone i of a batch alone, with its draws, gusts and estimate noise (the per-drone oracle
    flies each evaluation episode so). Equal to rounding: the batch's vectorised sums group differently."""
    def sim_of(n, **kw):
        if physics == "explicit-random":
            return make_sim("explicit", n, effects=RandomEffects(), seed=4, **kw)
        return make_sim(physics, n, seed=4, **kw)

    u = params.hover_rpm * (1 + 0.05 * np.random.default_rng(1).standard_normal((30, 5, 4)))
    runs = []
    for sim, rows in ((sim_of(5), slice(None)), (sim_of(1, drone_ids=[3]), slice(3, 4))):
        sim.reset(hover(sim.n_drones), episode=2)
        seen = np.array([sim.observe(sim.step(u[k, rows])).as_array() for k in range(30)])
        runs.append((sim.draws, sim.drone_effects, np.array(sim.state().as_array()), seen))
        sim.close()
    (d5, e5, x5, o5), (d1, e1, x1, o1) = runs
    assert e1 == [e5[3]] and list(d1.drone) == [3]
    pd.testing.assert_frame_equal(d1.reset_index(drop=True), d5.iloc[3:4].reset_index(drop=True))
    np.testing.assert_allclose(x1[0], x5[3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(o1[:, 0], o5[:, 3], rtol=0, atol=1e-12)
    assert np.abs(o1[:, 0] - o5[:, 2]).max() > 1e-3  # and not like its neighbour


@pytest.mark.parametrize("ids", [[1], [0, 0], [0, -1], [0, True], (0.0, 1), 3, "01"])
def test_drone_ids_are_checked(ids):
    with pytest.raises(ConfigError, match=r"drone_ids=.* must be 2 distinct integers ≥ 0"):
        make_sim("explicit", 2, drone_ids=ids)


def test_drone_streams_check_their_shape():
    streams = fx.DroneStreams((1, 2), 3)
    assert streams.standard_normal((3, 4)).shape == (3, 4)
    np.testing.assert_array_equal(fx.DroneStreams((1, 2), 3).standard_normal((3, 2))[1],
                                  np.random.default_rng([1, 2, 1]).standard_normal(2))
    # cut into calls of any size, each drone's values are its own generator's sequence
    many = fx.DroneStreams((1, 2), 3)
    got = np.concatenate([many.standard_normal((3, k)) for k in (5, 1000, 3, 2000)], axis=1)
    for i in range(3):
        np.testing.assert_array_equal(got[i], np.random.default_rng([1, 2, i]).standard_normal(3008))
    with pytest.raises(ConfigError, match=r"shape \(2, 4\) for 3 drones"):
        streams.standard_normal((2, 4))
    with pytest.raises(ConfigError, match="2 streams for n=3 drones"):
        RandomEffects().draw(fx.DroneStreams((0,), 2), 3)
    picked = fx.DroneStreams((1, 2), [2, 0])  # given indices: their streams, in that order
    np.testing.assert_array_equal(picked.standard_normal((2, 3)),
                                  [np.random.default_rng([1, 2, i]).standard_normal(3) for i in (2, 0)])


def test_env_accepts_the_staged_physics():
    for name in ("realistic", "realistic-random"):
        env = HoverEnv(name, max_steps=20)
        check_env(env, skip_render_check=True)
        obs, _ = env.reset(seed=3)
        obs2, _ = env.reset(seed=3)
        np.testing.assert_array_equal(obs, obs2)
        obs, reward, _, _, info = env.step(np.full(4, env.sim.params.hover_rpm, dtype=np.float32))
        assert not np.array_equal(obs, info["state"])  # the observation is the noisy estimate
        assert reward == pytest.approx(-np.linalg.norm(info["state"][:3].astype(float) - env.target), rel=1e-6)
        env.close()


# -- bad values are named ---------------------------------------------------------------------------


@pytest.mark.parametrize(("make", "match"), [
    (lambda: MotorLag(-0.01), r"MotorLag.tau_s=-0.01 must be ≥ 0 \(s\)"),
    (lambda: MotorLag(float("nan")), r"MotorLag.tau_s=nan"),
    (lambda: Latency(1.5), r"Latency.substeps=1.5"),
    (lambda: Latency(-1), r"Latency.substeps=-1 must be an integer ≥ 0"),
    (lambda: Battery(v_ref=0.0), r"Battery.v_ref=0.0 must be > 0 \(V\)"),
    (lambda: Battery(initial_drawn=-1.0), r"Battery.initial_drawn=-1.0 must be ≥ 0 \(C\)"),
    (lambda: ParamSpread(mass=0.0), r"ParamSpread.mass=0.0 must be > 0"),
    (lambda: ParamSpread(inertia=(0.5, 0.5, 1.2)).apply(cf2x()), r"Izz ≤ Ixx \+ Iyy"),
    (lambda: ParamSpread(inertia=(1.0, 1.0)), r"ParamSpread.inertia=\(1.0, 1.0\) must be 3 finite numbers > 0"),
    (lambda: DrydenGust(length=(1.0, 0.0, 1.0)), r"DrydenGust.length=.*must be 3 finite numbers > 0 \(m\)"),
    (lambda: DrydenGust(sigma=(-0.1, 0.0, 0.0)), r"DrydenGust.sigma=.*≥ 0"),
    (lambda: DrydenGust(airspeed=0.0), r"DrydenGust.airspeed=0.0 must be > 0 \(m/s\)"),
    (lambda: DrydenGust.low_altitude(-1.0), r"wind_speed=-1.0 must be a finite number ≥ 0"),
    (lambda: Wind(steady=(1.0, 2.0)), r"Wind.steady=\(1.0, 2.0\) must be 3 finite numbers"),
    (lambda: Wind(gust=0.3), r"Wind.gust=0.3 must be a DrydenGust or None"),
    (lambda: EstimateNoise(pos=(-0.01, 0.0, 0.0)), r"EstimateNoise.pos=.*≥ 0"),
    (lambda: Effects(motor=0.072), r"Effects.motor=0.072 must be a MotorLag or None"),
    (lambda: RandomEffects(mass=(1.2, 0.8)), r"RandomEffects.mass=\(1.2, 0.8\) must be a range \(low, high\)"),
    (lambda: RandomEffects(latency_substeps=(0, 2.5)), r"RandomEffects.latency_substeps"),
    (lambda: make_sim("explicit", 2, effects=[Effects()]), r"effects holds 1 Effects; .*n_drones=2"),
    (lambda: make_sim("explicit", 1, effects="realistic"), r"effects='realistic' must be an Effects"),
    (lambda: make_sim("explicit", 1, seed=-1), r"seed=-1 must be an integer ≥ 0"),
    (lambda: make_sim("explicit", 1).reset(hover(), episode=-2), r"episode=-2 must be an integer ≥ 0"),
    (lambda: make_sim("explicit", 1).reset(hover(), motor_rpm=[1.0, 2.0]), r"motor_rpm=.*must be \(1, 4\)"),
])
def test_bad_effect_values_are_named(make, match):
    with pytest.raises(ConfigError, match=match):
        make()


def test_aero_drag_formula_is_what_the_wind_uses(params):
    """wind_force_body is the drag formula's wind part: drag(v − w) = drag(v) + wind_force (linear in v)."""
    rng = np.random.default_rng(0)
    rpm = params.hover_rpm * (1 + 0.1 * rng.standard_normal((5, 4)))
    rot = rotations.quat_to_matrix(rotations.rpy_to_quat(rng.uniform(-0.5, 0.5, (5, 3))))
    v, w = rng.standard_normal((5, 3)), rng.standard_normal((5, 3))
    body = lambda x: np.einsum("nji,nj->ni", rot, x)  # noqa: E731
    np.testing.assert_allclose(aero.drag_body(params, rpm, body(v - w)),
                               aero.drag_body(params, rpm, body(v)) + fxs.wind_force_body(params, rpm, rot, w),
                               rtol=1e-12, atol=1e-18)


def test_every_random_drone_is_a_rigid_body_even_at_the_inertia_cap(params):
    """Draws where the Izz ≤ Ixx + Iyy cap binds (low Ixx, high Izz) apply without a rounding error
    (a 1-ulp excess at the cap once stopped a realistic-random dataset)."""
    rr = RandomEffects(inertia=(0.8, 1.2))
    drones = rr.draw(np.random.default_rng(3), 4000, params)
    capped = 0
    for e in drones:
        p = e.spread.apply(params)  # raises ConfigError if not a rigid body
        ixx, iyy, izz = p.inertia
        assert izz <= ixx + iyy
        capped += izz > 0.999999 * (ixx + iyy)
    assert capped > 50  # the cap did bind
