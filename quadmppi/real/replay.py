"""Real flights' setpoint streams flown again in simulation, and the measures that compare the two.

A NanoBench flight logs the position setpoint its onboard controller was given (``Flight.setpoint``). The
**replay** starts a simulated drone at the flight's measured state, battery voltage and thrust, and feeds a
controller (by default :class:`~quadmppi.control.firmware.FirmwarePID`) the same stream at the same times. Real
and simulated flights are measured alike by :func:`track_metrics` over the **window**: the airborne samples with
the first and last :data:`MARGIN_S` dropped (take-off and landing are not replayed).

Measures (docs/design.md, "Real flights in closed loop"):

* ``error_m`` — mean ‖p − p_sp‖ (m);
* ``lag_s`` — the time shift τ ∈ [0, 1.5] s minimising the mean ‖p(t) − p_sp(t − τ) − c‖ with c the mean offset;
  ``aligned_m`` — that minimum (m);
* ``pwm_mean``, ``pwm_std`` — of the four motor commands (PWM);
* ``du_rpm`` — mean |Δu| of the commands sampled every 1/48 s, through the nominal PWM→RPM map (RPM per step);
* ``tilt_p50_deg``, ``tilt_p95_deg`` — the tilt's median and 95th percentile (deg);
* ``vdrop_v`` — loaded voltage at the window's start minus at its end (V).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from quadmppi.control.firmware import FirmwareController, FirmwarePID
from quadmppi.control.mellinger import FirmwareMellinger
from quadmppi.control.tracker import Controller
from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, QuadParams, cf2x
from quadmppi.core.state import DroneState
from quadmppi.real.fit import PWM_TO_RPM, pwm_to_rpm
from quadmppi.real.flights import PWM_MAX, Flight
from quadmppi.sim.effects import Effects
from quadmppi.tasks.sampled import SetpointStream, SmoothedStream
from quadmppi.tasks.trajectories import Trajectory

MARGIN_S = 2.0
"""Seconds dropped after take-off and before landing (s)."""
STEP_SPEED = 5.0
"""A logged setpoint moving faster than this between two samples jumped (m/s; ``SetpointStream.max_speed``): the
jumps to a flight's start and landing points move 5–100 m/s, its curves at most 3.2 m/s (99.5th percentile of
every window's sample-to-sample speed). A firmware controller reads positions only; MPPI reads the velocity too."""
SMOOTH_FAMILIES = ("figure_eight", "helix")
"""Families whose setpoint stream samples a smooth curve (:func:`smooth_reference`); the others' (a star, ramps,
steps) have corners."""
LAGS_S = np.round(np.arange(0.0, 1.501, 0.01), 2)
"""Time shifts searched for the best-fit lag (s)."""


FIRMWARE_CONTROLLERS = {"pid": FirmwarePID, "mellinger": FirmwareMellinger}
"""The firmware's controllers by the flights' catalogue name (``controller``): they start holding the real flight's
thrust and log their motor PWM."""


def firmware_controller(name: str, params: QuadParams | None = None) -> Callable[[], Controller]:
    """A factory of the firmware controller the catalogue names ``name`` ('pid', 'mellinger'), for ``params``."""
    if name not in FIRMWARE_CONTROLLERS:
        raise ConfigError(f"controller={name!r} is not a firmware controller; known: {sorted(FIRMWARE_CONTROLLERS)}")
    return lambda: FIRMWARE_CONTROLLERS[name](params)


@dataclass(frozen=True, eq=False)
class Track:
    """One flight, real or simulated, on the real flight's grid over its window."""

    flight: str
    family: str
    source: str
    """'real' or the simulated world's name."""
    t: np.ndarray
    """Time since the window's start (M,) (s)."""
    pos: np.ndarray
    """Position (M, 3) (m)."""
    setpoint: np.ndarray
    """Position setpoint (M, 3) (m)."""
    pwm: np.ndarray
    """Motor commands (M, 4) (PWM)."""
    vbat: np.ndarray
    """Loaded battery voltage (M,) (V); NaN where the world has no battery."""
    tilt_deg: np.ndarray
    """Angle between body z and world z (M,) (deg)."""
    crashed: bool = False


def window(f: Flight, margin_s: float = MARGIN_S) -> np.ndarray:
    """Indices of the flight's samples from its first airborne one + margin to its last − margin."""
    idx = np.flatnonzero(f.airborne)
    if idx.size == 0:
        raise ConfigError(f"flight {f.name!r} has no airborne sample")
    lo, hi = f.t[idx[0]] + margin_s, f.t[idx[-1]] - margin_s
    keep = np.flatnonzero((f.t >= lo) & (f.t <= hi))
    if keep.size < 2 / f.dt:
        raise ConfigError(f"flight {f.name!r}: its window (airborne ± {margin_s} s) is shorter than 2 s")
    return keep


def smooth_reference(f: Flight, margin_s: float = MARGIN_S) -> SmoothedStream:
    """The smooth curve behind the flight's setpoint stream over its window, its steps kept as steps.

    ``tasks.sampled.SmoothedStream`` with ``max_speed`` :data:`STEP_SPEED`.

    ConfigError for a flight whose family is not in :data:`SMOOTH_FAMILIES`: its corners are not a smooth curve.
    """
    if f.family not in SMOOTH_FAMILIES:
        raise ConfigError(f"flight {f.name!r} is of family {f.family!r}, whose setpoints are not a sampled smooth "
                          f"curve; smooth references exist for {SMOOTH_FAMILIES}")
    k = window(f, margin_s)
    return SmoothedStream(f.t[k], f.setpoint[k], max_speed=STEP_SPEED)


def _tilt(quat: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(rotations.body_z_up_parts(quat[..., 0], quat[..., 1]), -1.0, 1.0)))


def real_track(f: Flight, margin_s: float = MARGIN_S) -> Track:
    """What the real Crazyflie flew over its window."""
    k = window(f, margin_s)
    return Track(f.name, f.family, "real", f.t[k] - f.t[k[0]], f.states[k, 0:3], f.setpoint[k], f.pwm[k], f.vbat[k],
                 _tilt(f.states[k, 3:7]))


def replay(flights: Sequence[Flight], physics: str, controller: Callable[[], Controller] | None = None,
           effects: Sequence[Effects] | None = None, margin_s: float = MARGIN_S, seed: int = 0,
           params: QuadParams | None = None, references: Sequence[Trajectory] | None = None) -> list[Track]:
    """Fly each flight's setpoint stream in ``physics``, all flights side by side in one simulator.

    Args:
        flights: the real flights (``quadmppi.real.flights.flights``); one may appear more than once (with other
            ``effects``: a grid of worlds flown in one batch).
        physics: a registered physics name.
        controller: makes the controller (default :class:`FirmwarePID` with ``params``); a firmware controller
            (:data:`FIRMWARE_CONTROLLERS`) starts with the thrust the real one held at the window's start
            (``reset(thrust=...)``) and logs its motor PWM.
        effects: one ``Effects`` per flight (e.g. its battery's charge), default the physics' own.
        margin_s: seconds dropped after take-off and before landing (:func:`window`).
        seed: the simulator's seed (gusts, estimate noise).
        params: the drone the default controller believes it flies (default the physics' or the CF2X).
        references: what each flight flies instead of its logged stream (held, steps above :data:`STEP_SPEED`),
            one per flight and as long as its window, e.g. :func:`smooth_reference`; the tracks' setpoints are then
            these.
    """
    from quadmppi.sim import make_sim
    from quadmppi.sim.physics import get_physics

    spec = get_physics(physics)
    flights = list(flights)
    if not flights:
        raise ConfigError("replay needs at least one flight")
    windows = [window(f, margin_s) for f in flights]
    grids = [f.t[k] - f.t[k[0]] for f, k in zip(flights, windows, strict=True)]
    if references is None:
        streams: list[Trajectory] = [SetpointStream(f.t[k], f.setpoint[k], max_speed=STEP_SPEED)
                                     for f, k in zip(flights, windows, strict=True)]
    else:
        streams = list(references)
        if len(streams) != len(flights):
            raise ConfigError(f"references holds {len(streams)} trajectories for {len(flights)} flights (one each)")
        for f, r, g in zip(flights, streams, grids, strict=True):
            if abs(r.duration - g[-1]) > 1e-6:
                raise ConfigError(f"the reference of flight {f.name!r} lasts {r.duration:.3f} s; its window lasts "
                                  f"{g[-1]:.3f} s")
    kwargs: dict = {"seed": seed}
    if effects is not None:
        if len(effects) != len(flights):
            raise ConfigError(f"effects holds {len(effects)} Effects for {len(flights)} flights (one each)")
        kwargs["effects"] = list(effects)
    sim = make_sim(spec, len(flights), **kwargs)
    state = DroneState.from_array(np.stack([f.states[k[0]] for f, k in zip(flights, windows, strict=True)]))
    ctrl = controller() if controller is not None else FirmwarePID(params or spec.params or cf2x())
    # the four motors' mean PWM at the window's start is the thrust the firmware held: its mixer adds and subtracts
    # the same torque commands (unless a motor was clipped)
    thrust = np.array([f.pwm[k[0]].mean() for f, k in zip(flights, windows, strict=True)])
    motor = np.clip(pwm_to_rpm(thrust), sim.params.min_rpm, sim.params.max_rpm)
    state = sim.reset(state, motor_rpm=np.tile(motor[:, None], (1, 4)))
    ends = np.array([g[-1] for g in grids])
    firmware = isinstance(ctrl, FirmwareController)
    if firmware:
        ctrl.reset(state, streams, end_s=ends, thrust=thrust)
    else:
        ctrl.reset(state, streams, end_s=ends)
    n_steps = int(np.ceil(ends.max() / DT_CTRL)) + 1
    pos, quat, pwm, volt, crashed = [], [], [], [], []
    for k in range(n_steps):
        pos.append(state.pos.copy())
        quat.append(state.quat.copy())
        crashed.append(state.crashed.copy())
        volt.append(sim.battery_voltage.copy())
        rpm = ctrl.command(sim.observe(state), k * DT_CTRL)
        pwm.append(ctrl.last_pwm.copy() if firmware else _rpm_to_pwm(rpm))
        state = sim.step(rpm, inner=ctrl.inner_loop)
    sim.close()
    t_sim = np.arange(n_steps) * DT_CTRL
    pos, quat, pwm, volt, crashed = (np.array(a) for a in (pos, quat, pwm, volt, crashed))
    tracks = []
    for i, (f, g, s) in enumerate(zip(flights, grids, streams, strict=True)):
        def on_grid(v: np.ndarray, i: int = i, g: np.ndarray = g) -> np.ndarray:
            v = v[:, i].reshape(n_steps, -1)
            return np.stack([np.interp(g, t_sim, v[:, j]) for j in range(v.shape[1])], axis=1)

        q = on_grid(quat)
        tracks.append(Track(f.name, f.family, spec.name, g, on_grid(pos), s.sample(g).pos, on_grid(pwm),
                            on_grid(volt)[:, 0], _tilt(q / np.linalg.norm(q, axis=1, keepdims=True)),
                            bool(crashed[t_sim <= g[-1] + 1e-9, i].any())))  # after its end a drone only hovers
    return tracks


def _rpm_to_pwm(rpm: np.ndarray) -> np.ndarray:
    """The PWM (0..65535) whose nominal map gives ``rpm`` (a controller that commands RPM, measured like the PWM)."""
    a, b = PWM_TO_RPM
    return np.clip((rpm - b) / a, 0.0, PWM_MAX)


def best_lag(t: np.ndarray, pos: np.ndarray, setpoint: np.ndarray, lags: np.ndarray = LAGS_S) -> tuple[float, float]:
    """(τ, e) minimising e(τ) = mean ‖p(t) − p_sp(t − τ) − c(τ)‖ over t ≥ max τ, c(τ) the mean offset."""
    use = t >= lags.max()
    if use.sum() < 10:
        raise ConfigError(f"a track of {t[-1]:.1f} s is too short for lags up to {lags.max()} s")
    errs = []
    for tau in lags:
        shifted = np.stack([np.interp(t[use] - tau, t, setpoint[:, j]) for j in range(3)], axis=1)
        d = pos[use] - shifted
        errs.append(np.linalg.norm(d - d.mean(axis=0), axis=1).mean())
    j = int(np.argmin(errs))
    return float(lags[j]), float(errs[j])


def du_per_step(t: np.ndarray, pwm: np.ndarray) -> float:
    """Mean |Δu| of the commands sampled every 1/48 s, through the nominal PWM→RPM map (RPM per step)."""
    grid = np.arange(t[0], t[-1], DT_CTRL)
    rpm = np.stack([np.interp(grid, t, pwm_to_rpm(pwm[:, j])) for j in range(pwm.shape[1])], axis=1)
    return float(np.abs(np.diff(rpm, axis=0)).mean())


def track_metrics(track: Track) -> dict:
    """The measures of the module docstring for one track (a row of :func:`metrics_table`)."""
    lag, aligned = best_lag(track.t, track.pos, track.setpoint)
    return {"flight": track.flight, "family": track.family, "source": track.source, "crashed": track.crashed,
            "duration_s": float(track.t[-1]),
            "error_m": float(np.linalg.norm(track.pos - track.setpoint, axis=1).mean()),
            "lag_s": lag, "aligned_m": aligned, "pwm_mean": float(track.pwm.mean()),
            "pwm_std": float(track.pwm.std()), "du_rpm": du_per_step(track.t, track.pwm),
            "tilt_p50_deg": float(np.median(track.tilt_deg)), "tilt_p95_deg": float(np.percentile(track.tilt_deg, 95)),
            "vdrop_v": float(track.vbat[0] - track.vbat[-1])}


def metrics_table(tracks: Sequence[Track]) -> pd.DataFrame:
    """One row of :func:`track_metrics` per track."""
    return pd.DataFrame([track_metrics(tr) for tr in tracks])


def family_table(metrics: pd.DataFrame) -> pd.DataFrame:
    """Per source and family: flights, crashes and the mean of every measure."""
    cols = ["error_m", "lag_s", "aligned_m", "pwm_mean", "pwm_std", "du_rpm", "tilt_p50_deg", "tilt_p95_deg",
            "vdrop_v"]
    g = metrics.groupby(["source", "family"], sort=False)
    out = g[cols].mean()
    out.insert(0, "crashes", g["crashed"].sum().astype(int))
    out.insert(0, "flights", g.size())
    return out.reset_index()


TARGETS = {"error_m": 0.20, "lag_s": 0.10, "aligned_m": 0.50, "du_rpm": 1.5}
"""The replay check's tolerances: mean error within ±20 %, lag within ±0.1 s, lag-aligned error within ±50 %,
mean |Δu| within a factor 1.5 of the real flights' (per family)."""


def replay_check(real: pd.DataFrame, sim: pd.DataFrame) -> pd.DataFrame:
    """Per family: the real and simulated means of the four measures, their ratio (lag: difference) and pass flags.

    ``real`` and ``sim`` are :func:`metrics_table` rows of the same flights; a family with a crash fails.
    """
    rows = []
    for fam, r in real.groupby("family", sort=False):
        s = sim.set_index("flight").loc[r["flight"]]
        row = {"family": fam, "flights": len(r), "crashes": int(s["crashed"].sum())}
        for m in TARGETS:
            row[f"real_{m}"], row[f"sim_{m}"] = float(r[m].mean()), float(s[m].mean())
        row["error_ratio"] = row["sim_error_m"] / row["real_error_m"]
        row["lag_diff_s"] = row["sim_lag_s"] - row["real_lag_s"]
        row["aligned_ratio"] = row["sim_aligned_m"] / row["real_aligned_m"]
        row["du_ratio"] = row["sim_du_rpm"] / row["real_du_rpm"]
        row["error_ok"] = abs(row["error_ratio"] - 1) <= TARGETS["error_m"]
        row["lag_ok"] = abs(row["lag_diff_s"]) <= TARGETS["lag_s"]
        row["aligned_ok"] = abs(row["aligned_ratio"] - 1) <= TARGETS["aligned_m"]
        row["du_ok"] = 1 / TARGETS["du_rpm"] <= row["du_ratio"] <= TARGETS["du_rpm"]
        row["passed"] = bool(row["crashes"] == 0 and row["error_ok"] and row["lag_ok"] and row["aligned_ok"]
                             and row["du_ok"])
        rows.append(row)
    return pd.DataFrame(rows)


def simulated_log(physics: str, effects: Effects | None, times: np.ndarray, setpoints: np.ndarray,
                  start: DroneState, thrust: float, idle_s: float = 0.5, seed: int = 0,
                  controller: str = "pid") -> pd.DataFrame:
    """A flight flown in simulation by a firmware controller, logged in NanoBench's source columns at the physics rate.

    ``controller`` names one of :data:`FIRMWARE_CONTROLLERS` (default the PID).
    The drone starts at ``start`` holding ``thrust`` (PWM) and flies the setpoint stream (``times`` (M,) s,
    ``setpoints`` (M, 3) m); every physics substep logs the state the controller saw, its motor PWM and the
    loaded voltage; ``idle_s`` seconds of idle rows (motors off, the pack's open-circuit voltage) come first, as
    a real log's pre-flight samples do. Body rates go into both ``w*_vicon`` and ``imu_gyro_*``. With the effects'
    noise off, what :func:`replay` of the converted flight must give back (tests/test_replay.py), and flights of
    known parameters for the calibration (tests/test_calibrate.py).
    """
    from quadmppi.real.flights import GYRO_COLS, MOTOR_COLS, RATE_COLS, SETPOINT_COLS
    from quadmppi.sim import make_sim

    stream = SetpointStream(times, setpoints)
    sim = make_sim(physics, 1, effects=effects, seed=seed)
    motor = np.clip(pwm_to_rpm(np.array([thrust])), sim.params.min_rpm, sim.params.max_rpm)
    state = sim.reset(start, motor_rpm=np.tile(motor[:, None], (1, 4)))
    ctrl = firmware_controller(controller, sim.params)()
    ctrl.reset(state, [stream], end_s=[stream.duration], thrust=[thrust])
    pack = effects.battery if effects is not None else None
    v_idle = pack.v_full - pack.dvoc_dq * pack.initial_drawn if pack is not None else 3.9  # open circuit (V)
    rows: list[list[float]] = []

    def log(seen: DroneState) -> None:
        x = seen.as_array()[0]
        volt = float(sim.battery_voltage[0])
        t = len(rows) * sim.dt
        rows.append([t, *x[0:3], *x[3:7], *x[7:10], *x[10:13], *x[10:13], *ctrl.last_pwm[0],
                     volt if np.isfinite(volt) else v_idle, *stream.sample(np.array([t])).pos[0]])

    def inner(seen: DroneState) -> np.ndarray:
        rpm = ctrl.inner_loop(seen)
        log(seen)
        return rpm

    for k in range(int(np.ceil(stream.duration / DT_CTRL))):
        seen = sim.observe(state)
        rpm = ctrl.command(seen, k * DT_CTRL)
        log(seen)
        state = sim.step(rpm, inner=inner)
    sim.close()
    cols = ["t", "px", "py", "pz", "qx", "qy", "qz", "qw", "vx", "vy", "vz", *RATE_COLS, *GYRO_COLS, *MOTOR_COLS,
            "pwr_pm_vbat", *SETPOINT_COLS]
    flown = pd.DataFrame(rows, columns=cols)
    idle_t = -np.arange(int(round(idle_s / sim.dt)), 0, -1) * sim.dt
    if idle_t.size:
        idle = pd.DataFrame(np.repeat(flown.iloc[:1].to_numpy(), idle_t.size, axis=0), columns=cols)
        idle["t"] = idle_t
        idle[list(MOTOR_COLS)] = 0.0
        idle[["vx", "vy", "vz", *RATE_COLS, *GYRO_COLS]] = 0.0
        idle["pwr_pm_vbat"] = v_idle
        flown = pd.concat([idle, flown], ignore_index=True)
    flown["t"] -= flown["t"].iloc[0]
    return flown
