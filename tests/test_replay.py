"""Tests of the real-flight replay (quadmppi.real.replay): a simulated log flown again, the measures by hand."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from quadmppi.control.mellinger import GRAVITY_FIRMWARE, MellingerGains
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, DT_PHYSICS
from quadmppi.core.state import DroneState
from quadmppi.real.flights import to_flight
from quadmppi.real.replay import (
    Track,
    best_lag,
    du_per_step,
    firmware_controller,
    metrics_table,
    real_track,
    replay,
    replay_check,
    simulated_log,
    smooth_reference,
    track_metrics,
    window,
)
from quadmppi.sim.nanobench import CALIBRATED, effects_from_values
from quadmppi.tasks.sampled import SetpointStream

QUIET = {**CALIBRATED, "gust_sigma_mps": 0.0, **{f"noise_{k}_{a}": 0.0 for k in ("gyro", "pos", "vel") for a in "xyz"}}
"""The calibrated world without its random parts: a replay must then give back the recorded flight."""


def _stream(seconds: float = 6.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, seconds, DT_CTRL)
    w = 0.8
    return t, np.stack([0.5 * np.sin(w * t), 0.5 * (1 - np.cos(w * t)), 1.0 + 0.1 * np.sin(0.5 * w * t)], axis=1)


@pytest.fixture(scope="module")
def recorded():
    effects = effects_from_values(QUIET, v_full=4.1, drawn_c=20.0)
    t, sp = _stream()
    log = simulated_log("nanobench", effects, t, sp, DroneState.hover([[0.0, 0.0, 1.0]]), thrust=52000.0)
    return effects, log, to_flight(log, "sim_circle", "circle", dt=DT_PHYSICS)


def test_log_has_nanobench_columns_and_passes_the_schema_check(recorded):
    _, log, flight = recorded
    assert {"sp_ctrltarget_x", "motor_motor_m4", "pwr_pm_vbat", "imu_gyro_z", "wx_vicon"} <= set(log.columns)
    assert flight.airborne.sum() == len(log) - (~flight.airborne).sum() and (~flight.airborne).sum() > 0
    assert (log.loc[~flight.airborne, "motor_motor_m1"] == 0).all()


def test_replay_in_the_same_world_returns_the_recorded_flight(recorded):
    effects, _, flight = recorded
    sim = replay([flight], "nanobench", effects=[effects], margin_s=0.0)[0]
    real = real_track(flight, margin_s=0.0)
    assert not sim.crashed
    np.testing.assert_allclose(sim.setpoint, real.setpoint, atol=1e-12)
    gap = np.linalg.norm(sim.pos - real.pos, axis=1)
    assert gap.max() < 2e-3, gap.max()  # the same drone, controller and stream: the same flight
    np.testing.assert_allclose(sim.pwm.mean(), real.pwm.mean(), rtol=2e-3)
    np.testing.assert_allclose(sim.vbat, real.vbat, atol=5e-3)  # the replay samples it at 48 Hz, the log at 240
    m_sim, m_real = track_metrics(sim), track_metrics(real)
    assert abs(m_sim["error_m"] - m_real["error_m"]) < 1e-3 and m_sim["lag_s"] == m_real["lag_s"]


def test_a_mellinger_flight_replayed_by_the_mellinger_returns_the_recorded_flight():
    effects = effects_from_values(QUIET, v_full=4.1, drawn_c=20.0)
    t, sp = _stream()
    g = MellingerGains()
    # the thrust it commands at rest on the setpoint with its z integral full: the replay starts the motors at the
    # first logged command, so the log must start there too (the PID's integral holds any thrust, this one's ±0.4 m·s)
    thrust = g.mass_thrust * (g.mass * GRAVITY_FIRMWARE + g.ki_z * g.i_range_z)
    log = simulated_log("nanobench", effects, t, sp, DroneState.hover([[0.0, 0.0, 1.0]]), thrust=thrust,
                        controller="mellinger")
    flight = to_flight(log, "sim_helix_mell", "helix", dt=DT_PHYSICS)
    real = real_track(flight, margin_s=0.0)
    same = replay([flight], "nanobench", controller=firmware_controller("mellinger"), effects=[effects],
                  margin_s=0.0)[0]
    assert not same.crashed
    assert np.linalg.norm(same.pos - real.pos, axis=1).max() < 2e-3
    # the PID on the Mellinger's log is another controller: it trails the stream by 1/k_p, not K_d/K_p
    pid = replay([flight], "nanobench", effects=[effects], margin_s=0.0)[0]
    assert np.linalg.norm(pid.pos - real.pos, axis=1).max() > 1e-2
    with pytest.raises(ConfigError, match="lee"):
        firmware_controller("lee")


def test_replay_in_another_world_differs(recorded):
    _, _, flight = recorded
    other = replay([flight], "nanobench", effects=[effects_from_values({**QUIET, "kf_factor": 0.8})], margin_s=0.0)[0]
    assert np.linalg.norm(other.pos - real_track(flight, 0.0).pos, axis=1).max() > 5e-3


def test_best_lag_recovers_a_known_shift():
    t = np.arange(0.0, 20.0, 0.01)
    sp = np.stack([np.sin(0.7 * t), np.cos(0.5 * t), 0 * t + 1], axis=1)
    pos = np.stack([np.sin(0.7 * (t - 0.37)), np.cos(0.5 * (t - 0.37)), 0 * t + 1.03], axis=1)
    lag, aligned = best_lag(t, pos, sp)
    assert lag == pytest.approx(0.37) and aligned < 1e-3  # the constant 3 cm offset is removed


def test_du_per_step_by_hand():
    t = np.arange(0.0, 2.0, 0.001)
    pwm = np.tile((20000.0 + t * 1000.0)[:, None], (1, 4))  # a ramp of 1000 PWM/s
    # 1000 PWM/s × 1/48 s × 0.2685 RPM/PWM per step
    assert du_per_step(t, pwm) == pytest.approx(1000.0 / 48 * 0.2685, rel=1e-6)


def test_replay_check_flags_each_tolerance():
    def rows(src: str, err: float, lag: float, aligned: float, du: float, crashed: bool = False) -> pd.DataFrame:
        return pd.DataFrame([{"flight": "f", "family": "star", "source": src, "crashed": crashed, "error_m": err,
                              "lag_s": lag, "aligned_m": aligned, "du_rpm": du}])

    real = rows("real", 0.5, 0.55, 0.08, 90.0)
    ok = replay_check(real, rows("sim", 0.41, 0.64, 0.041, 135.0)).iloc[0]
    assert ok.passed and ok.error_ok and ok.lag_ok and ok.aligned_ok and ok.du_ok
    cases = ((rows("sim", 0.39, 0.55, 0.08, 90.0), "error_ok"), (rows("sim", 0.5, 0.66, 0.08, 90.0), "lag_ok"),
             (rows("sim", 0.5, 0.55, 0.03, 90.0), "aligned_ok"), (rows("sim", 0.5, 0.55, 0.08, 140.0), "du_ok"))
    for bad, flag in cases:
        c = replay_check(real, bad).iloc[0]
        assert not c[flag] and not c.passed
    assert not replay_check(real, rows("sim", 0.5, 0.55, 0.08, 90.0, crashed=True)).iloc[0].passed


def test_bad_inputs_are_named(recorded):
    _, _, flight = recorded
    with pytest.raises(ConfigError, match="one each"):
        replay([flight], "nanobench", effects=[], margin_s=0.0)
    with pytest.raises(ConfigError, match="at least one flight"):
        replay([], "nanobench")
    short = Track("f", "star", "real", np.arange(0, 1.0, 0.01), np.zeros((100, 3)), np.zeros((100, 3)),
                  np.zeros((100, 4)), np.zeros(100), np.zeros(100))
    with pytest.raises(ConfigError, match="too short"):
        metrics_table([short])


def test_replay_flies_the_references_it_is_given(recorded):
    effects, _, flight = recorded
    k = window(flight, 0.0)
    logged = replay([flight], "nanobench", effects=[effects], margin_s=0.0)[0]
    same = replay([flight], "nanobench", effects=[effects], margin_s=0.0,
                  references=[SetpointStream(flight.t[k], flight.setpoint[k])])[0]
    np.testing.assert_array_equal(same.pos, logged.pos)  # the firmware PID reads positions: the same flight
    lifted = flight.setpoint[k] + np.array([0.0, 0.0, 0.3])
    up = replay([flight], "nanobench", effects=[effects], margin_s=0.0,
                references=[SetpointStream(flight.t[k], lifted)])[0]
    np.testing.assert_allclose(up.setpoint, lifted)  # the track's setpoint is the reference flown
    assert np.mean(up.pos[-100:, 2] - logged.pos[-100:, 2]) == pytest.approx(0.3, abs=0.05)
    with pytest.raises(ConfigError, match="one each"):
        replay([flight], "nanobench", references=[], margin_s=0.0)
    with pytest.raises(ConfigError, match="lasts"):
        replay([flight], "nanobench", margin_s=0.0, references=[SetpointStream(flight.t[k][:50],
                                                                               flight.setpoint[k][:50])])


def test_smooth_reference_only_for_sampled_curves(recorded):
    _, log, flight = recorded
    with pytest.raises(ConfigError, match="not a sampled smooth curve"):
        smooth_reference(flight, margin_s=0.0)  # a 'circle' flight: not among SMOOTH_FAMILIES
    helix = to_flight(log, "sim_helix", "helix", dt=DT_PHYSICS)
    ref = smooth_reference(helix, margin_s=0.0)
    k = window(helix, 0.0)
    g = helix.t[k] - helix.t[k[0]]
    assert ref.duration == pytest.approx(g[-1])
    # the log holds each 48 Hz setpoint for 5 samples: the curve passes through the staircase, within half a step's
    # motion at the stream's 0.4 m/s
    gap = np.linalg.norm(ref.sample(g[10:-10]).pos - helix.setpoint[k][10:-10], axis=1)
    assert gap.max() < 0.5 * 0.4 * DT_CTRL + 1e-3, gap.max()
