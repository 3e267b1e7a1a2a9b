"""The ``nanobench`` world's parameters, identified on the real flights of the training families only.

Every parameter is one of the simulator's own effects (``quadmppi.sim.effects``), fitted by least squares on the
airborne windows of the training flights (``quadmppi.real.replay.window``), with 95 % intervals from a bootstrap
over whole flights. The drone stays the nominal CF2X's geometry and mass; what the data pin is expressed as its
factors (``ParamSpread``):

* **battery** — V = V_idle − k_q·q − R·I with I = c_I·Σ(u_i·(V/V_ref)^β)² (c_I nominal, u the commanded RPM,
  β the voltage exponent below, q = ∫I dt since take-off, V_idle the flight's voltage before take-off): R and k_q
  by regression of V_idle − V on (I, q);
* **motor lag τ, latency d, thrust and the voltage exponent β** — the specific force along body z is
  (k_f/m)·Σ(ũ_i·(V/V_ref)^β)², ũ the command through a delay d and a first-order lag τ: (τ, d, β) on a grid,
  k_f/m by regression, scored jointly with the angular fits below (their summed relative residuals);
* **inertia** (reported, not flown: the fit is aliased — the rate loop runs at 500 Hz, 240 Hz here, the log at
  100 Hz, and on simulated flights of known inertia it returns 20–80×) — each body angular acceleration is a
  torque / inertia plus damping and a constant offset:
  ω̇_x = (k_f/I_xx)·Σ y_i ũ_i² − c_x·ω_x + b_x (y: −Σ x_i ũ_i²; z: the reaction-torque signs with k_m/I_zz), so
  I = k_f / slope; yaw pins only k_m/I_zz: I_zz is capped at the rigid body's 0.99·(I_xx + I_yy) and k_m carries
  the rest (k_m scaled as k_f otherwise);
* **drag** — the body-x, y specific force, less PyBullet's own damping −d(1 + |v|)·v (which the world adds), is the
  world's rotor drag −k_xy·Σω·v_b/m times a factor, by regression;
* **estimate noise** — the high-pass (order-2 Savitzky–Golay over 9 samples) standard deviation of the onboard
  gyroscope and of the motion-capture position and velocity.

:func:`calibrate` returns the table (parameter, value, interval, unit); :func:`nanobench_effects` turns a row set
into per-flight ``Effects`` (each flight's own idle voltage and charge at its window's start).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from quadmppi.core.constants import PYBULLET_DEFAULT_DAMPING, RPM_TO_RAD_S
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import QuadParams, cf2x
from quadmppi.real.fit import body_velocity, lag_filter, measured_accelerations, pwm_to_rpm
from quadmppi.real.flights import PWM_MAX, Flight
from quadmppi.real.replay import MARGIN_S, window
from quadmppi.sim.effects import BATTERY_CURRENT_COEFF, Effects
from quadmppi.sim.nanobench import V_REF, effects_from_values

TAUS_S = (0.0, 0.01, 0.02, 0.03, 0.04, 0.05)
"""Motor lag candidates (s)."""
DELAYS_S = (0.0, 0.01, 0.02, 0.03, 0.04, 0.05)
"""Latency candidates (s); the world rounds them to whole 240 Hz substeps."""
BETAS = (0.0, 0.25, 0.5, 0.75, 1.0)
"""Voltage exponent candidates."""


@dataclass(frozen=True)
class CalibrationConfig:
    """Grids and bootstrap of :func:`calibrate`."""

    taus: tuple[float, ...] = TAUS_S
    delays: tuple[float, ...] = DELAYS_S
    betas: tuple[float, ...] = BETAS
    n_boot: int = 100
    """Bootstrap resamples of whole flights (0: no intervals)."""
    seed: int = 0
    margin_s: float = MARGIN_S

    def __post_init__(self) -> None:
        for name in ("taus", "delays", "betas"):
            v = getattr(self, name)
            if not v or min(v) < 0:
                raise ConfigError(f"CalibrationConfig.{name}={v!r} must be a non-empty tuple of values ≥ 0")
        if isinstance(self.n_boot, bool) or not isinstance(self.n_boot, int) or self.n_boot < 0:
            raise ConfigError(f"CalibrationConfig.n_boot={self.n_boot!r} must be an integer ≥ 0")


def idle_voltage(f: Flight) -> float:
    """The battery voltage before take-off (V): the median over the samples before the first motor command."""
    on = np.flatnonzero(f.pwm.max(axis=1) > 0)
    if on.size == 0 or on[0] < 3:
        raise ConfigError(f"flight {f.name!r} has no idle samples before take-off to read its idle voltage")
    return float(np.median(f.vbat[: on[0]]))


def _current(pwm: np.ndarray, vbat: np.ndarray, beta: float) -> np.ndarray:
    """The pack current (A) of motors at the speed the commands reach, c_I·Σ(u_i·(V/V_ref)^β)²."""
    return BATTERY_CURRENT_COEFF * (pwm_to_rpm(pwm) ** 2).sum(axis=-1) * (vbat / V_REF) ** (2 * beta)


def drawn_charge(f: Flight, beta: float = 1.0) -> np.ndarray:
    """The charge drawn since the first motor command (N,) (C), by that current."""
    return np.cumsum(_current(f.pwm, f.vbat, beta)) * f.dt


def _geometry(params: QuadParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r = np.asarray(params.motor_positions, dtype=float)
    return r[:, 1], -r[:, 0], np.asarray(params.yaw_signs, dtype=float)


@dataclass(frozen=True, eq=False)
class _Measured:
    """What every grid point of one flight's regressions shares: its window and the measured motion there."""

    k: np.ndarray
    spec: np.ndarray
    alpha: np.ndarray
    v_body: np.ndarray
    speed: np.ndarray

    @classmethod
    def of(cls, f: Flight, margin_s: float) -> _Measured:
        k = window(f, margin_s)
        spec, alpha = measured_accelerations(f)
        return cls(k, spec, alpha, body_velocity(f)[k, 0:2], np.linalg.norm(f.states[k, 7:10], axis=1))


def _flight_sums(f: Flight, m: _Measured, tau: float, delay: float, betas: Sequence[float],
                 params: QuadParams) -> dict:
    """Per-flight normal-equation sums of the thrust (per β) and angular regressions at (τ, d)."""
    k, spec, alpha, v_body, speed = m.k, m.spec, m.alpha, m.v_body, m.speed
    lagged = lag_filter(f.pwm, f.dt, tau, delay) * PWM_MAX
    u2 = pwm_to_rpm(lagged)[k] ** 2  # (M, 4) RPM²
    volt = f.vbat[k]
    w = f.states[k, 10:13]
    out: dict = {"thrust": [], "ang": [], "drag": []}
    for beta in betas:
        scale = (volt / V_REF) ** beta
        x = (u2 * (scale**2)[:, None]).sum(axis=1)
        out["thrust"].append((float(x @ x), float(x @ spec[k, 2]), float(spec[k, 2] @ spec[k, 2])))
        # the world's rotor drag at drag factor 1: −drag_xy·Σω (rad/s)·v_b / m, ω the speed the command reaches
        omega_sum = RPM_TO_RAD_S * (np.sqrt(u2) * scale[:, None]).sum(axis=1)
        xd = (-params.drag_xy * omega_sum[:, None] * v_body / params.mass).ravel()
        # PyBullet's own damping, −d(1 + |v|)·v, acts in the world too: the rotor drag is what remains
        damped = spec[k, 0:2] + PYBULLET_DEFAULT_DAMPING * (1 + speed)[:, None] * v_body
        out["drag"].append((float(xd @ xd), float(xd @ damped.ravel())))
    lever_x, lever_y, signs = _geometry(params)
    for j, lever in enumerate((lever_x, lever_y, signs)):
        X = np.stack([u2 @ lever, -w[:, j], np.ones(len(k))], axis=1)
        y = alpha[k, j]
        out["ang"].append((X.T @ X, X.T @ y, float(y @ y)))
    return out


def _solve_thrust(sums: list[dict], weights: np.ndarray, b: int) -> tuple[float, float]:
    xx = sum(wt * s["thrust"][b][0] for s, wt in zip(sums, weights, strict=True))
    xy = sum(wt * s["thrust"][b][1] for s, wt in zip(sums, weights, strict=True))
    yy = sum(wt * s["thrust"][b][2] for s, wt in zip(sums, weights, strict=True))
    slope = xy / xx
    return slope, (yy - slope * xy) / yy


def _solve_ang(sums: list[dict], weights: np.ndarray, j: int) -> tuple[np.ndarray, float]:
    xtx = sum(wt * s["ang"][j][0] for s, wt in zip(sums, weights, strict=True))
    xty = sum(wt * s["ang"][j][1] for s, wt in zip(sums, weights, strict=True))
    yy = sum(wt * s["ang"][j][2] for s, wt in zip(sums, weights, strict=True))
    coef = np.linalg.solve(xtx, xty)
    return coef, float((yy - coef @ xty) / yy)


def _estimate(grid: dict, weights: np.ndarray, cfg: CalibrationConfig, params: QuadParams) -> dict:
    """The parameters for flight weights (1 each: the fit; bootstrap counts: a resample)."""
    best = None
    for (tau, delay), sums in grid.items():
        ang = [_solve_ang(sums, weights, j) for j in range(3)]
        for b, beta in enumerate(cfg.betas):
            slope, rel_t = _solve_thrust(sums, weights, b)
            score = rel_t + sum(r for _, r in ang)
            if best is None or score < best[0]:
                best = (score, tau, delay, beta, slope, ang)
    _, tau, delay, beta, slope, ang = best
    b = cfg.betas.index(beta)
    dxx = sum(wt * s["drag"][b][0] for s, wt in zip(grid[(tau, delay)], weights, strict=True))
    dxy = sum(wt * s["drag"][b][1] for s, wt in zip(grid[(tau, delay)], weights, strict=True))
    kf = slope * params.mass  # N/RPM²
    kf_factor = kf / params.kf
    inertia = [kf / ang[0][0][0], kf / ang[1][0][0], params.km * kf_factor / ang[2][0][0]]
    # yaw pins only k_m/I_zz; a rigid body has I_zz ≤ I_xx + I_yy, so past that the reaction torque is weaker instead
    izz_max = 0.99 * (inertia[0] + inertia[1])
    km_factor = kf_factor * min(1.0, izz_max / inertia[2])
    inertia[2] = min(inertia[2], izz_max)
    return {"tau_s": tau, "latency_s": delay, "speed_exponent": beta, "kf_factor": kf_factor, "km_factor": km_factor,
            "inertia_x_factor": inertia[0] / params.inertia[0], "inertia_y_factor": inertia[1] / params.inertia[1],
            "inertia_z_factor": inertia[2] / params.inertia[2],
            "damping_xy_per_s": 0.5 * (ang[0][0][1] + ang[1][0][1]), "damping_z_per_s": ang[2][0][1],
            "drag_factor": dxy / dxx}


def _battery_design(flights: Sequence[Flight], margin_s: float, beta: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per flight, the battery regression's (X, y): X = (I, q) over its window, y = V_idle − V."""
    out = []
    for f in flights:
        k = window(f, margin_s)
        out.append((np.stack([_current(f.pwm[k], f.vbat[k], beta), drawn_charge(f, beta)[k]], axis=1),
                    idle_voltage(f) - f.vbat[k]))
    return out


def _battery_fit(design: list[tuple[np.ndarray, np.ndarray]], weights: np.ndarray) -> tuple[float, float]:
    xtx, xty = np.zeros((2, 2)), np.zeros(2)
    for (X, y), wt in zip(design, weights, strict=True):
        xtx += wt * X.T @ X
        xty += wt * X.T @ y
    r, kq = np.linalg.solve(xtx, xty)
    return float(r), float(kq)


def _noise(flights: Sequence[Flight], margin_s: float) -> dict:
    from scipy.signal import savgol_filter

    def hp(a: np.ndarray) -> np.ndarray:
        return a - savgol_filter(a, 9, 2, axis=0)

    parts: dict = {"gyro": [], "pos": [], "vel": []}
    for f in flights:
        k = window(f, margin_s)
        parts["gyro"].append(hp(f.gyro)[k])
        parts["pos"].append(hp(f.states[:, 0:3])[k])
        parts["vel"].append(hp(f.states[:, 7:10])[k])
    return {f"noise_{name}_{ax}": float(np.concatenate(parts[name])[:, i].std())
            for name in ("gyro", "pos", "vel") for i, ax in enumerate("xyz")}


UNITS = {"tau_s": "s", "latency_s": "s", "open_loop_tau_s": "s", "open_loop_delay_s": "s", "speed_exponent": "1",
         "damping_xy_per_s": "1/s", "damping_z_per_s": "1/s", "r_internal_ohm": "Ω", "dvoc_dq_v_per_c": "V/C",
         **{f"{pre}{name}": "× CF2X" for pre in ("", "open_loop_")
            for name in ("km_factor", "inertia_x_factor", "inertia_y_factor", "inertia_z_factor")},
         "kf_factor": "× CF2X", "drag_factor": "× CF2X",
         **{f"noise_gyro_{a}": "rad/s" for a in "xyz"}, **{f"noise_pos_{a}": "m" for a in "xyz"},
         **{f"noise_vel_{a}": "m/s" for a in "xyz"}}


def calibrate_open_loop(flights: Sequence[Flight], cfg: CalibrationConfig | None = None,
                        params: QuadParams | None = None) -> pd.DataFrame:
    """Fit the open-loop parameters on ``flights``: columns parameter, value, ci_lo, ci_hi, unit, n_flights, n_boot."""
    cfg = cfg or CalibrationConfig()
    params = params or cf2x()
    flights = list(flights)
    if len(flights) < 2:
        raise ConfigError(f"calibrate needs at least 2 flights, got {len(flights)}")
    measured = [_Measured.of(f, cfg.margin_s) for f in flights]
    grid = {(tau, d): [_flight_sums(f, m, tau, d, cfg.betas, params) for f, m in zip(flights, measured, strict=True)]
            for tau in cfg.taus for d in cfg.delays}
    battery = {beta: _battery_design(flights, cfg.margin_s, beta) for beta in cfg.betas}
    ones = np.ones(len(flights))

    def one(weights: np.ndarray) -> dict:
        est = _estimate(grid, weights, cfg, params)
        r, kq = _battery_fit(battery[est["speed_exponent"]], weights)
        return {**est, "r_internal_ohm": r, "dvoc_dq_v_per_c": kq}

    point = {**one(ones), **_noise(flights, cfg.margin_s)}
    rng = np.random.default_rng(cfg.seed)
    boots = [one(np.bincount(rng.integers(0, len(flights), len(flights)), minlength=len(flights)).astype(float))
             for _ in range(cfg.n_boot)]
    rows = []
    for name, value in point.items():
        vals = np.array([b[name] for b in boots if name in b])
        lo, hi = (np.percentile(vals, [2.5, 97.5]) if vals.size else (math.nan, math.nan))
        rows.append({"parameter": name, "value": value, "ci_lo": float(lo), "ci_hi": float(hi), "unit": UNITS[name],
                     "n_flights": len(flights), "n_boot": cfg.n_boot if vals.size else 0})
    return pd.DataFrame(rows)


def nanobench_effects(values: dict[str, float], f: Flight | None = None, margin_s: float = MARGIN_S) -> Effects:
    """The calibrated world's Effects (``sim.nanobench.effects_from_values``) for flight ``f``'s battery.

    With ``f`` the pack starts at the flight's idle voltage with the charge it had drawn at its window's start;
    without, a full pack with nothing drawn.
    """
    if f is None:
        return effects_from_values(values)
    drawn = drawn_charge(f, values["speed_exponent"])[window(f, margin_s)[0]]
    return effects_from_values(values, idle_voltage(f), float(drawn))


# -- closed loop: what only the flights' own controller reveals -------------------------------------------------------

CLOSED_LOOP_GRID = {"tau_s": (0.02, 0.04), "gyro_noise_scale": (0.1, 0.25), "inertia_factor": (1.0,),
                    "gust_sigma_mps": (0.0, 0.6, 1.2), "estimate_delay_s": (0.0,)}
"""The closed-loop grid: motor lag (s), the gyroscope noise the controller sees as a factor of the high-pass
noise of the logged gyroscope, the CF2X's inertia scaled on all three axes (its k_m scaled as k_f), the indoor
turbulence's horizontal σ (m/s) and the age of the position and velocity estimates (s)."""
LAG_SCALE_S = 0.1
"""Lag differences are scored in units of this (s): the replay check's tolerance."""


def closed_loop_values(open_values: dict[str, float], tau: float, noise_scale: float, inertia: float,
                       gust: float, delay: float) -> dict:
    """The world's values for one closed-loop grid point.

    Command latency 0, the motor lag, the scaled gyro noise, the inertia factor on every axis with k_m scaled as k_f
    (the open-loop angular fits are reported, not flown).
    """
    v = {**open_values, "tau_s": tau, "latency_s": 0.0, "estimate_delay_s": delay, "gyro_noise_scale": noise_scale,
         "inertia_factor": inertia, "inertia_x_factor": inertia, "inertia_y_factor": inertia,
         "inertia_z_factor": inertia, "km_factor": open_values["kf_factor"], "gust_sigma_mps": gust}
    for a in "xyz":
        v[f"noise_gyro_{a}"] = open_values[f"noise_gyro_{a}"] * noise_scale
    return v


def closed_loop_scores(real: pd.DataFrame, sim: pd.DataFrame) -> pd.Series:
    """Per flight: Σ |log ratio| of |Δu|, error and lag-aligned error + |lag difference| / LAG_SCALE_S; a crash: 10."""
    r, s = real.set_index("flight"), sim.set_index("flight").loc[real["flight"]]
    score = (sum(np.abs(np.log(s[m].to_numpy() / r[m].to_numpy())) for m in ("du_rpm", "error_m", "aligned_m"))
             + np.abs(s["lag_s"].to_numpy() - r["lag_s"].to_numpy()) / LAG_SCALE_S)
    return pd.Series(np.where(s["crashed"].to_numpy(), 10.0, score), index=r.index)


def calibrate_closed_loop(flights: Sequence[Flight], open_values: dict[str, float], physics: str = "nanobench",
                          grid: dict[str, tuple[float, ...]] | None = None, n_boot: int = 100, seed: int = 0,
                          margin_s: float = MARGIN_S) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Replay the flights with the firmware PID at every grid point (one batch) and keep the best-matching point.

    Returns (rows of the chosen values with bootstrap intervals over flights, the per-point mean scores).
    """
    from quadmppi.real.replay import metrics_table, real_track, replay

    grid = grid or CLOSED_LOOP_GRID
    flights = list(flights)
    points = [dict(zip(grid, combo, strict=True)) for combo in np.array(np.meshgrid(*grid.values(), indexing="ij"))
              .reshape(len(grid), -1).T]
    values = [closed_loop_values(open_values, p["tau_s"], p["gyro_noise_scale"], p["inertia_factor"],
                                 p["gust_sigma_mps"], p["estimate_delay_s"]) for p in points]
    batch = [f for _ in points for f in flights]
    effects = [nanobench_effects(v, f, margin_s) for v in values for f in flights]
    tracks = replay(batch, physics, effects=effects, margin_s=margin_s, seed=seed)
    real = metrics_table([real_track(f, margin_s) for f in flights])
    n = len(flights)
    scores = np.stack([closed_loop_scores(real, metrics_table(tracks[i * n:(i + 1) * n])).to_numpy()
                       for i in range(len(points))])  # (points, flights)
    best = int(np.argmin(scores.mean(axis=1)))
    rng = np.random.default_rng(seed)
    picks = [int(np.argmin(scores[:, rng.integers(0, n, n)].mean(axis=1))) for _ in range(n_boot)]
    rows = []
    for name in grid:
        chosen = np.array([points[i][name] for i in picks]) if picks else np.array([])
        lo, hi = np.percentile(chosen, [2.5, 97.5]) if chosen.size else (math.nan, math.nan)
        rows.append({"parameter": name, "value": float(points[best][name]), "ci_lo": float(lo), "ci_hi": float(hi),
                     "unit": {"tau_s": "s", "gyro_noise_scale": "× logged", "inertia_factor": "× CF2X",
                              "gust_sigma_mps": "m/s", "estimate_delay_s": "s"}[name],
                     "n_flights": n, "n_boot": n_boot})
    table = pd.DataFrame([{**p, "score": float(sc)} for p, sc in zip(points, scores.mean(axis=1), strict=True)])
    return pd.DataFrame(rows), table


def calibrate(flights: Sequence[Flight], cfg: CalibrationConfig | None = None, physics: str = "nanobench",
              grid: dict[str, tuple[float, ...]] | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The open-loop fit, then the closed-loop one: (every parameter with its interval, the closed-loop scores).

    The open-loop motor lag, latency, k_m and inertia stay in the table as ``open_loop_*``; the world flies the
    closed-loop lag, inertia and k_m (scaled as k_f), and no command latency.
    """
    cfg = cfg or CalibrationConfig()
    open_tab = calibrate_open_loop(flights, cfg)
    renamed = {"tau_s": "open_loop_tau_s", "latency_s": "open_loop_delay_s", "km_factor": "open_loop_km_factor",
               **{f"inertia_{a}_factor": f"open_loop_inertia_{a}_factor" for a in "xyz"}}
    open_tab["parameter"] = open_tab["parameter"].replace(renamed)
    open_values = dict(zip(open_tab["parameter"], open_tab["value"], strict=True))
    closed, scores = calibrate_closed_loop(flights, open_values, physics, grid, cfg.n_boot, cfg.seed, cfg.margin_s)
    return pd.concat([open_tab, closed], ignore_index=True), scores


def world_values(table: pd.DataFrame) -> dict[str, float]:
    """The values :func:`nanobench_effects` takes, from :func:`calibrate`'s table."""
    v = dict(zip(table["parameter"], table["value"], strict=True))
    return closed_loop_values(v, v["tau_s"], v["gyro_noise_scale"], v["inertia_factor"], v["gust_sigma_mps"],
                              v["estimate_delay_s"])
