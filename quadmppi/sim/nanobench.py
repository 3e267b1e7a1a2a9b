"""The ``nanobench`` world's effects: a realistic Crazyflie whose parameters were identified on real flights.

:data:`CALIBRATED` holds the values ``quadmppi.real.calibrate.calibrate`` fitted on the training families of the
shipped NanoBench flights (notebook 06 refits them and checks that these values lie in its intervals);
:func:`effects_from_values` turns such values into the simulator's ``Effects``. This module holds data and that
one translation only: the simulator layer knows nothing of flights.
"""

from __future__ import annotations

from quadmppi.core.params import DT_PHYSICS
from quadmppi.sim.effects import (
    BATTERY_CURRENT_COEFF,
    Battery,
    DrydenGust,
    Effects,
    EstimateNoise,
    Latency,
    MotorLag,
    ParamSpread,
    Wind,
)

V_REF = 3.7
"""The loaded voltage at which a command reaches its RPM in this world (V): a typical in-flight value."""
V_FULL = 4.2
"""A full pack's idle voltage (V): the world's default start."""
GUST_LENGTH_M = (1.0, 1.0, 1.0)
"""Length scales of the indoor turbulence (m): the size of a flight arena's recirculating eddies (our choice)."""
GUST_AIRSPEED_MPS = 0.5
"""The speed at which that turbulence passes the drone (m/s): a slow flight's (our choice)."""

CALIBRATED: dict[str, float] = {
    "tau_s": 0.04, "latency_s": 0.0, "estimate_delay_s": 0.0, "speed_exponent": 0.5, "kf_factor": 0.617,
    "km_factor": 0.617, "inertia_x_factor": 1.0, "inertia_y_factor": 1.0, "inertia_z_factor": 1.0, "drag_factor": 1.24,
    "r_internal_ohm": 0.186, "dvoc_dq_v_per_c": 0.000633, "gust_sigma_mps": 1.2,
    "noise_gyro_x": 0.00278, "noise_gyro_y": 0.00351, "noise_gyro_z": 0.000932,
    "noise_pos_x": 5.82e-05, "noise_pos_y": 4.66e-05, "noise_pos_z": 4.32e-05,
    "noise_vel_x": 0.00125, "noise_vel_y": 0.00128, "noise_vel_z": 0.000805,
}
"""The world's values by parameter name (units: ``quadmppi.real.calibrate.UNITS``)."""


def effects_from_values(values: dict[str, float], v_full: float = V_FULL, drawn_c: float = 0.0) -> Effects:
    """The Effects of a drone with these values, its pack at idle voltage ``v_full`` (V) with ``drawn_c`` (C) drawn.

    Motor lag τ, command latency (whole substeps), battery sag with the voltage exponent β, the CF2X's kf, km, inertia
    and drag scaled by their factors, indoor air turbulence (Dryden gusts of σ ``gust_sigma_mps`` horizontally and half
    of it vertically, no steady wind), and the estimate noise with its position and velocity delay.
    """
    battery = Battery(v_full=v_full, r_internal=values["r_internal_ohm"], current_coeff=BATTERY_CURRENT_COEFF,
                      dvoc_dq=max(values["dvoc_dq_v_per_c"], 0.0), v_ref=V_REF, initial_drawn=drawn_c,
                      speed_exponent=max(values["speed_exponent"], 1e-3))
    spread = ParamSpread(kf=values["kf_factor"], km=values["km_factor"], drag=values["drag_factor"],
                         inertia=(values["inertia_x_factor"], values["inertia_y_factor"], values["inertia_z_factor"]))
    noise = EstimateNoise(pos=tuple(values[f"noise_pos_{a}"] for a in "xyz"), att=(0.0, 0.0, 0.0),
                          vel=tuple(values[f"noise_vel_{a}"] for a in "xyz"),
                          ang_vel=tuple(values[f"noise_gyro_{a}"] for a in "xyz"),
                          delay_substeps=int(round(values.get("estimate_delay_s", 0.0) / DT_PHYSICS)))
    sigma = values.get("gust_sigma_mps", 0.0)
    wind = (Wind(steady=(0.0, 0.0, 0.0), gust=DrydenGust(sigma=(sigma, sigma, 0.5 * sigma), length=GUST_LENGTH_M,
                                                         airspeed=GUST_AIRSPEED_MPS)) if sigma > 0 else None)
    return Effects(motor=MotorLag(values["tau_s"]), latency=Latency(int(round(values["latency_s"] / DT_PHYSICS))),
                   battery=battery, spread=spread, wind=wind, estimate=noise)


def nanobench_effects() -> Effects:
    """The registry entry's effects: :data:`CALIBRATED` with a full pack."""
    return effects_from_values(CALIBRATED)
