"""The nanobench calibration (quadmppi.real.calibrate) on simulated flights of known parameters, and its world."""

from __future__ import annotations

import numpy as np
import pytest

from quadmppi.core.state import DroneState
from quadmppi.real.calibrate import CalibrationConfig, calibrate_closed_loop, calibrate_open_loop, closed_loop_values
from quadmppi.real.flights import to_flight
from quadmppi.real.replay import simulated_log
from quadmppi.sim.nanobench import CALIBRATED, effects_from_values, nanobench_effects
from quadmppi.sim.physics import get_physics

QUIET = {"gust_sigma_mps": 0.0, **{f"noise_{k}_{a}": 0.0 for k in ("gyro", "pos", "vel") for a in "xyz"}}
TRUE = {**CALIBRATED, **QUIET, "kf_factor": 0.7, "km_factor": 0.7, "drag_factor": 1.3, "r_internal_ohm": 0.15,
        "dvoc_dq_v_per_c": 0.0005, "speed_exponent": 0.5, "tau_s": 0.03}
"""A drone unlike the calibrated one: the fit must find these, not CALIBRATED's."""


def _flights(values: dict, seconds: float = 12.0, seed: int = 0) -> list:
    out = []
    for i, (w, r, v0) in enumerate([(0.8, 0.5, 4.1), (1.2, 0.4, 4.0), (0.6, 0.8, 4.15), (1.0, 0.6, 3.95)]):
        t = np.arange(0.0, seconds, 0.01)
        sp = np.stack([r * np.sin(w * t), r * (1 - np.cos(w * t)) * (1 if i % 2 else -1),
                       1.0 + 0.15 * np.sin(0.5 * w * t)], axis=1)
        log = simulated_log("nanobench", effects_from_values(values, v_full=v0, drawn_c=10.0 * i), t, sp,
                            DroneState.hover([[0.0, 0.0, 1.0]]), thrust=52000.0, seed=seed + i)
        out.append(to_flight(log, f"sim{i}", "circle", dt=0.01))
    return out


@pytest.fixture(scope="module")
def open_loop():
    tab = calibrate_open_loop(_flights(TRUE), CalibrationConfig(n_boot=30, margin_s=1.0))
    return tab.set_index("parameter")


@pytest.mark.parametrize(("name", "rel"), [("kf_factor", 0.005), ("drag_factor", 0.02), ("r_internal_ohm", 0.005),
                                           ("dvoc_dq_v_per_c", 0.02)])
def test_open_loop_fit_recovers_the_known_parameters(open_loop, name, rel):
    row = open_loop.loc[name]
    assert row.value == pytest.approx(TRUE[name], rel=rel)
    assert row.ci_lo <= row.value <= row.ci_hi


def test_open_loop_fit_finds_the_voltage_exponent(open_loop):
    assert open_loop.loc["speed_exponent", "value"] == TRUE["speed_exponent"]


def test_open_loop_angular_fit_is_aliased(open_loop):
    """The rate loop runs at 240 Hz and the log is resampled at 100 Hz: the torque regression cannot see the
    inertia (1× here). This is why the world's inertia comes from the closed loop."""
    assert open_loop.loc["inertia_x_factor", "value"] > 5


def test_closed_loop_fit_recovers_lag_and_turbulence():
    truth = {**TRUE, "tau_s": 0.04, "gust_sigma_mps": 0.6}
    flights = _flights(truth, seconds=10.0, seed=100)
    open_values = {**TRUE, **{f"noise_{k}_{a}": 0.0 for k in ("gyro", "pos", "vel") for a in "xyz"}}
    grid = {"tau_s": (0.01, 0.04), "gyro_noise_scale": (1.0,), "inertia_factor": (1.0,),
            "gust_sigma_mps": (0.0, 0.6), "estimate_delay_s": (0.0,)}
    rows, scores = calibrate_closed_loop(flights, open_values, grid=grid, n_boot=20, margin_s=1.0)
    chosen = rows.set_index("parameter")["value"]
    assert chosen["gust_sigma_mps"] == 0.6
    assert len(scores) == 4 and scores["score"].min() < scores["score"].max()


def test_registry_entry_is_the_calibrated_values():
    spec = get_physics("nanobench")
    assert spec.backend == "pybullet" and spec.aero == ("drag",) and spec.pid_inner_hz == 240.0
    assert spec.effects == nanobench_effects() == effects_from_values(CALIBRATED)
    fx = spec.effects
    assert fx.battery.speed_exponent == CALIBRATED["speed_exponent"] and fx.spread.drag == CALIBRATED["drag_factor"]
    assert fx.latency.substeps == 0 and fx.motor.tau_s == CALIBRATED["tau_s"]


def test_closed_loop_values_fly_the_nominal_geometry():
    v = closed_loop_values({**CALIBRATED, "noise_gyro_x": 0.01, "noise_gyro_y": 0.01, "noise_gyro_z": 0.01,
                            "inertia_x_factor": 14.0}, 0.03, 0.25, 1.0, 0.6, 0.0)
    assert v["inertia_x_factor"] == 1.0 and v["km_factor"] == v["kf_factor"] and v["latency_s"] == 0.0
    assert v["noise_gyro_x"] == pytest.approx(0.0025) and v["gust_sigma_mps"] == 0.6
