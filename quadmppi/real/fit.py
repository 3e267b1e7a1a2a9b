"""Physics models of a real Crazyflie driven by PWM and battery voltage: nominal (CF2X) and fitted.

Every model here steps the state of docs/design.md (13-vector, body rates) over one step ``dt`` of a
resampled :class:`~quadmppi.real.flights.Flight` and takes *controls* ``u`` (…, m) built from the flight's
command history by its ``controls`` method, so that a rollout needs only x₀ and the recorded commands.

* :class:`NominalModel` — the CF2X analytical model (``models/analytical.py``, 27 g, kf = 3.16e-10 N/RPM²)
  under the PWM→RPM map of gym-pybullet-drones' DSLPIDControl (docs/design.md),
  RPM = 0.2685·PWM + 4070.3; no motor lag, no voltage.
* :class:`FittedPhysics` — rigid body with mass-normalised parameters fitted by least squares on the
  training flights (:func:`fit_physics`): per-motor thrust f_i/m = (k_f + k_fv·(V − V_ref))·p_i² + k_1·p_i
  with p_i the motor command PWM/65535 after a pure delay and a first-order motor lag τ, linear body drag,
  roll/pitch/yaw gains on the thrust-shaped mix p_i²·(1 + k_v(V − V_ref)), angular damping and torque
  offsets.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np
import pandas as pd
import torch
from torch import nn

from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import QuadParams, cf2x
from quadmppi.core.validation import check_fields
from quadmppi.models.analytical import AnalyticalModel
from quadmppi.real.flights import PWM_MAX, Flight

G_REAL = 9.81
"""Gravity used for the real flights (m/s²)."""
V_REF = 3.7
"""Reference battery voltage of the voltage law (V): a typical in-flight value."""
PWM_TO_RPM = (0.2685, 4070.3)
"""Nominal map RPM = a·PWM + b (gym-pybullet-drones DSLPIDControl; docs/design.md)."""
ROLL_MIX = np.array([-1.0, -1.0, 1.0, 1.0])
"""Σ y_i-sign per motor 0..3: + roll ← raise motors 2, 3 (docs/design.md)."""
PITCH_MIX = np.array([-1.0, 1.0, 1.0, -1.0])
"""−Σ x_i-sign: + pitch ← raise motors 1, 2."""
YAW_MIX = np.array([-1.0, 1.0, -1.0, 1.0])
"""Reaction-torque signs s_i: + yaw ← raise motors 1, 3."""


def pwm_to_rpm(pwm: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
    """The nominal PWM (0..65535) → RPM map, RPM = 0.2685·PWM + 4070.3 (0 PWM → 0 RPM)."""
    a, b = PWM_TO_RPM
    return (a * pwm + b) * (pwm > 0)


def lag_filter(pwm: np.ndarray, dt: float, tau: float, delay: float) -> np.ndarray:
    """Motor commands (N, 4) seen through a pure delay and a first-order lag τ (s), as the normalised p = PWM/65535.

    m_k = m_{k−1} + α·(u_{k−d} − m_{k−1}), α = 1 − exp(−dt/τ) (τ = 0: α = 1), d = round(delay/dt),
    started at the first command. Only the command history enters (no state), so it is computed once per
    flight and open-loop rollouts stay exact.
    """
    from scipy.signal import lfilter

    u = np.asarray(pwm, dtype=np.float64) / PWM_MAX
    d = int(round(delay / dt))
    if d:
        u = np.concatenate([np.repeat(u[:1], d, 0), u[:-d]], 0)
    if tau <= 0:
        return u
    a = 1.0 - math.exp(-dt / tau)
    zi = (1 - a) * u[:1]
    return lfilter([a], [1, -(1 - a)], u, axis=0, zi=zi)[0]


def measured_accelerations(f: Flight, window: int = 9) -> tuple[np.ndarray, np.ndarray]:
    """Specific force in the body frame (N, 3) (m/s²) and body angular acceleration (N, 3) (rad/s²) of a flight.

    Savitzky–Golay derivatives (order 2, ``window`` samples) of the world velocity and body rates, averaged
    over samples k and k+1 (the derivative at t_k + dt/2: a step's acceleration acts over [t_k, t_k+1]);
    specific force = Rᵀ(dv/dt + g·e_z) with R at t_k.
    """
    from scipy.signal import savgol_filter

    def mid(a: np.ndarray) -> np.ndarray:  # the derivative at t_k + dt/2, where a step's acceleration acts
        return np.concatenate([(a[:-1] + a[1:]) / 2, a[-1:]], 0)

    acc = mid(savgol_filter(f.states[:, 7:10], window, 2, deriv=1, delta=f.dt, axis=0))
    alpha = mid(savgol_filter(f.states[:, 10:13], window, 2, deriv=1, delta=f.dt, axis=0))
    rot = rotations.quat_to_matrix(f.states[:, 3:7])
    spec = np.einsum("nji,nj->ni", rot, acc + np.array([0.0, 0.0, G_REAL]))
    return spec, alpha


def body_velocity(f: Flight) -> np.ndarray:
    """Rᵀv, the velocity in the body frame (N, 3) (m/s)."""
    rot = rotations.quat_to_matrix(f.states[:, 3:7])
    return np.einsum("nji,nj->ni", rot, f.states[:, 7:10])


# -- integration shared by the real-flight models -------------------------------------------------


def integrate(x: torch.Tensor, acc_world: torch.Tensor, ang_acc_body: torch.Tensor, dt: float) -> torch.Tensor:
    """One step (…, 13): v, ω first; p with the mean of v_k, v_k+1 (exact at constant acceleration); q ⊗ exp(ω·dt).

    The position update differs from §5.3's semi-implicit p += v_k+1·dt, which is off by a·dt²/2 per step:
    at 100 Hz and 1 m/s² that is 50 µm, a third of the one-step error floor of these flights.
    """
    v1 = x[..., 7:10] + acc_world * dt
    w1 = x[..., 10:13] + ang_acc_body * dt
    p1 = x[..., 0:3] + 0.5 * (x[..., 7:10] + v1) * dt
    q1 = rotations.integrate_body_rates(x[..., 3:7], w1, dt)
    return torch.cat([p1, q1, v1, w1], -1)


class ConstantVelocity(nn.Module):
    """Naive baseline: p += v·dt; attitude, velocity and rates held."""

    name = "constant-velocity"

    def __init__(self, dt: float) -> None:
        super().__init__()
        self.dt = dt

    def controls(self, f: Flight) -> np.ndarray:
        """No controls: an (N, 0) array."""
        return np.zeros((len(f.t), 0))

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Next state (…, 13)."""
        return torch.cat([x[..., 0:3] + x[..., 7:10] * self.dt, x[..., 3:]], -1)


class NominalModel(nn.Module):
    """The CF2X analytical model (docs/design.md) on PWM: RPM = 0.2685·PWM + 4070.3, integrated at dt.

    Args:
        dt: step (s); integrated in ``substeps`` equal substeps of the held motor wrench.
        params: CF2X parameters (default: the project's URDF).
        substeps: integration substeps per step.
    """

    name = "nominal"

    def __init__(self, dt: float, params: QuadParams | None = None, substeps: int = 2) -> None:
        super().__init__()
        self.dt, self.substeps = dt, substeps
        self.base = AnalyticalModel(params or cf2x(), substeps=1)

    def controls(self, f: Flight) -> np.ndarray:
        """Motor speeds (N, 4) (RPM) of the recorded PWM by the nominal map."""
        return pwm_to_rpm(f.pwm)

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Next state (…, 13) under RPM u (…, 4)."""
        s, rpm = list(x.unbind(-1)), list(u.unbind(-1))
        thrust, tau, w2 = self.base.motor_accelerations(rpm)
        for _ in range(self.substeps):
            s = self.base.substep_soa(s, thrust, tau, w2, self.dt / self.substeps)
        return torch.stack(s, -1)


# -- the fitted physics --------------------------------------------------------------------------


@dataclass(frozen=True)
class FittedParams:
    """Mass-normalised physics of a real Crazyflie, fitted on flights (see :func:`fit_physics`)."""

    tau: float
    """First-order motor lag τ (s) of the command p = PWM/65535."""
    delay: float
    """Pure delay of the command before the lag (s)."""
    kf: float
    """Thrust per motor per p² at V_ref, mass-normalised (m/s²)."""
    kfv: float
    """Voltage slope of the p² thrust coefficient (m/s² per V)."""
    k1: float
    """Linear thrust term per motor per p (m/s²)."""
    drag_xy: float
    """Linear drag along body x, y: a = −drag_xy·v_b (1/s)."""
    drag_z: float
    """Linear drag along body z (1/s)."""
    c_roll: float
    """Roll acceleration per unit of the roll mix Σ sign(y_i)·g_i (rad/s²)."""
    c_pitch: float
    """Pitch acceleration per unit of the pitch mix (rad/s²)."""
    c_yaw: float
    """Yaw acceleration per unit of the yaw mix Σ s_i·g_i (rad/s²)."""
    damp_xy: float
    """Angular damping of the roll and pitch rates (1/s)."""
    damp_z: float
    """Angular damping of the yaw rate (1/s)."""
    bias: tuple[float, float, float]
    """Constant body angular acceleration offsets (rad/s²): motor imbalance, centre-of-mass offset."""
    v_ref: float = V_REF
    """Reference battery voltage (V)."""
    gravity: float = G_REAL
    """g (m/s²)."""

    def __post_init__(self) -> None:
        check_fields(self)
        if self.tau < 0 or self.delay < 0:
            raise ConfigError(f"FittedParams tau={self.tau!r}, delay={self.delay!r} must be ≥ 0 (s)")

    @property
    def kv(self) -> float:
        """Relative voltage sensitivity of the thrust, k_fv/k_f (1/V)."""
        return self.kfv / self.kf

    def hover_pwm(self, vbat: float = V_REF) -> float:
        """PWM of four equal motors that carries the weight at battery voltage ``vbat`` (V)."""
        a, b, c = self.kf + self.kfv * (vbat - self.v_ref), self.k1, -self.gravity / 4
        p = (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)
        return p * PWM_MAX

    def as_dict(self) -> dict:
        """Plain numbers (``bias`` split into bias_x, bias_y, bias_z)."""
        d = asdict(self)
        bx, by, bz = d.pop("bias")
        return {**d, "bias_x": bx, "bias_y": by, "bias_z": bz}


class FittedPhysics(nn.Module):
    """Rigid body with :class:`FittedParams`; controls u = [p_lagged (4), V, p_raw (4)] (…, 9).

    Args:
        params: the fitted parameters.
        dt: step (s).
    """

    name = "fitted-physics"
    n_controls = 9

    def __init__(self, params: FittedParams, dt: float) -> None:
        super().__init__()
        self.params, self.dt = params, dt
        self.register_buffer("mix", torch.tensor(np.stack([ROLL_MIX, PITCH_MIX, YAW_MIX]), dtype=torch.float32))

    def controls(self, f: Flight) -> np.ndarray:
        """[lag_filter(PWM) (4), V, PWM/65535 (4)] per sample (N, 9)."""
        p = self.params
        lagged = lag_filter(f.pwm, f.dt, p.tau, p.delay)
        return np.concatenate([lagged, f.vbat[:, None], f.pwm / PWM_MAX], -1)

    def accelerations(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World linear (…, 3) (m/s²) and body angular (…, 3) (rad/s²) accelerations."""
        p = self.params
        m, dv = u[..., 0:4], u[..., 4:5] - p.v_ref
        g = m * m * (1 + p.kv * dv)  # thrust shape of each motor
        thrust = ((p.kf + p.kfv * dv) * m * m + p.k1 * m).sum(-1)
        rot = rotations.quat_to_matrix(x[..., 3:7])
        vb = (x[..., 7:10].unsqueeze(-2) @ rot).squeeze(-2)
        fb = torch.stack([-p.drag_xy * vb[..., 0], -p.drag_xy * vb[..., 1], thrust - p.drag_z * vb[..., 2]], -1)
        acc = (rot @ fb.unsqueeze(-1)).squeeze(-1)
        acc = acc - torch.tensor([0.0, 0.0, p.gravity], dtype=x.dtype, device=x.device)
        mix = g @ self.mix.to(x.dtype).T
        w = x[..., 10:13]
        gains = torch.tensor([p.c_roll, p.c_pitch, p.c_yaw], dtype=x.dtype, device=x.device)
        damp = torch.tensor([p.damp_xy, p.damp_xy, p.damp_z], dtype=x.dtype, device=x.device)
        alpha = gains * mix - damp * w + torch.tensor(p.bias, dtype=x.dtype, device=x.device)
        return acc, alpha

    def step(self, x: torch.Tensor, u: torch.Tensor, extra: torch.Tensor | None = None) -> torch.Tensor:
        """Next state (…, 13); ``extra`` (…, 6) = added world linear and body angular accelerations."""
        acc, alpha = self.accelerations(x, u)
        if extra is not None:
            acc, alpha = acc + extra[..., 0:3], alpha + extra[..., 3:6]
        return integrate(x, acc, alpha, self.dt)


# -- least squares ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class FitConfig:
    """Grid and bootstrap of :func:`fit_physics`."""

    taus: tuple[float, ...] = (0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.08, 0.1, 0.12, 0.15)
    """Motor lag candidates (s)."""
    delays: tuple[float, ...] = (0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.08)
    """Pure delay candidates (s)."""
    n_boot: int = 200
    """Bootstrap resamples of whole training flights for the confidence intervals."""
    seed: int = 0
    """Seed of the bootstrap."""

    def __post_init__(self) -> None:
        check_fields(self)
        if not self.taus or not self.delays or min(self.taus) < 0 or min(self.delays) < 0:
            raise ConfigError(f"FitConfig taus={self.taus!r}, delays={self.delays!r} must be non-empty and ≥ 0 (s)")
        if self.n_boot < 0:
            raise ConfigError(f"FitConfig.n_boot={self.n_boot!r} must be ≥ 0")


_LIN = ("kf", "kfv", "k1", "drag_z")


def _designs(f: Flight, meas: tuple[np.ndarray, np.ndarray, np.ndarray], tau: float, delay: float,
             kv: float | None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per regression: (X (n, k), y (n,)) on the flight's airborne samples away from its ends.

    ``meas`` = (specific force, angular acceleration, body velocity) of the flight.
    """
    spec, alpha, vb = meas
    m = lag_filter(f.pwm, f.dt, tau, delay)
    dv = f.vbat - V_REF
    ok = f.airborne.copy()
    ok[:50], ok[-50:] = False, False  # 0.5 s from the ends: no take-off/landing transients
    out = {"thrust": (np.stack([(m * m).sum(-1), (m * m).sum(-1) * dv, m.sum(-1), -vb[:, 2]], -1)[ok], spec[ok, 2]),
           "drag": (-np.concatenate([vb[ok, 0], vb[ok, 1]])[:, None], np.concatenate([spec[ok, 0], spec[ok, 1]]))}
    if kv is not None:
        g = m * m * (1 + kv * dv[:, None])
        one = np.ones(ok.sum())
        for i, (name, mix) in enumerate((("roll", ROLL_MIX), ("pitch", PITCH_MIX), ("yaw", YAW_MIX))):
            out[name] = (np.stack([g[ok] @ mix, -f.states[ok, 10 + i], one], -1), alpha[ok, i])
    return out


def _normal(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    """[XᵀX | Xᵀy; yᵀy] packed as a (k+1, k+1) matrix."""
    a = np.concatenate([X, y[:, None]], -1)
    return a.T @ a


def _solve(n: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Coefficients, SSE and SST·0+yᵀy from a packed normal matrix."""
    k = n.shape[0] - 1
    theta = np.linalg.solve(n[:k, :k], n[:k, k])
    sse = n[k, k] - 2 * theta @ n[:k, k] + theta @ n[:k, :k] @ theta
    return theta, float(sse), float(n[k, k])


def fit_physics(train: list[Flight], cfg: FitConfig | None = None) -> tuple[FittedParams, pd.DataFrame, pd.DataFrame]:
    """Least-squares fit of :class:`FittedParams` on training flights, with flight-bootstrap intervals.

    For every (τ, delay) of the grid: linear least squares of the body-z specific force on
    [Σp², Σp²(V − V_ref), Σp, −v_bz] (k_f, k_fv, k_1, drag_z), then of the body angular accelerations on
    [mix of p²(1 + k_v(V − V_ref)), −ω, 1] per axis (damping constrained ≥ 0: a negative least-squares value is
    refitted at 0); (τ, delay) minimises the mean relative residual
    SSE/yᵀy of the four regressions. Targets are Savitzky–Golay derivatives of the Vicon velocity and
    body rates (:func:`measured_accelerations`). Intervals: 2.5–97.5 % percentiles over ``cfg.n_boot``
    resamples of whole flights (with replacement; grid search repeated in each), so the serial correlation
    within a flight does not shrink them.

    Returns:
        The parameters, a table ``parameter, value, ci_lo, ci_hi, unit`` and the grid ``tau, delay, cost``.
    """
    cfg = cfg or FitConfig()
    if not train:
        raise ConfigError("fit_physics needs at least one training flight; got none")
    grid = [(t, d) for t in cfg.taus for d in cfg.delays]
    per: dict[tuple[float, float], dict[str, np.ndarray]] = {}
    kvs: dict[tuple[float, float], float] = {}
    meas = [(*measured_accelerations(f), body_velocity(f)) for f in train]
    for g in grid:
        thr = [_designs(f, m, *g, None) for f, m in zip(train, meas, strict=True)]
        tot = sum(_normal(*d["thrust"]) for d in thr)
        th, _, _ = _solve(tot)
        kvs[g] = th[1] / th[0]
        ds = [_designs(f, m, *g, kvs[g]) for f, m in zip(train, meas, strict=True)]
        per[g] = {k: np.stack([_normal(*d[k]) for d in ds]) for k in ("thrust", "drag", "roll", "pitch", "yaw")}

    def solve(n: np.ndarray, k: str) -> tuple[np.ndarray, float, float]:
        th, sse, yty = _solve(n)
        if k in ("roll", "pitch", "yaw") and th[1] < 0:
            # angular damping must be ≥ 0 (rotor drag opposes the rate): refit with it fixed at 0
            keep = [0, 2, 3]
            th2, sse, yty = _solve(n[np.ix_(keep, keep)])
            th = np.array([th2[0], 0.0, th2[1]])
        return th, sse, yty

    def choose(w: np.ndarray) -> tuple[tuple[float, float], dict[str, np.ndarray], list[float]]:
        costs = []
        for g in grid:
            c = [solve(np.tensordot(w, per[g][k], 1), k) for k in ("thrust", "roll", "pitch", "yaw")]
            costs.append(float(np.mean([sse / yty for _, sse, yty in c])))
        best = grid[int(np.argmin(costs))]
        return best, {k: solve(np.tensordot(w, per[best][k], 1), k)[0] for k in per[best]}, costs

    def params_of(g: tuple[float, float], th: dict[str, np.ndarray]) -> FittedParams:
        return FittedParams(tau=g[0], delay=g[1], kf=th["thrust"][0], kfv=th["thrust"][1], k1=th["thrust"][2],
                            drag_z=th["thrust"][3], drag_xy=th["drag"][0], c_roll=th["roll"][0],
                            c_pitch=th["pitch"][0], c_yaw=th["yaw"][0], damp_xy=(th["roll"][1] + th["pitch"][1]) / 2,
                            damp_z=th["yaw"][1], bias=(th["roll"][2], th["pitch"][2], th["yaw"][2]))

    g0, th0, costs = choose(np.ones(len(train)))
    best = params_of(g0, th0)
    rng = np.random.default_rng(cfg.seed)
    boots = []
    for _ in range(cfg.n_boot):
        w = np.bincount(rng.integers(0, len(train), len(train)), minlength=len(train)).astype(float)
        try:
            g, th, _ = choose(w)
            boots.append(params_of(g, th).as_dict())
        except np.linalg.LinAlgError:
            continue
    units = {"tau": "s", "delay": "s", "kf": "m/s² per p²", "kfv": "m/s² per p² per V", "k1": "m/s² per p",
             "drag_xy": "1/s", "drag_z": "1/s", "c_roll": "rad/s²", "c_pitch": "rad/s²", "c_yaw": "rad/s²",
             "damp_xy": "1/s", "damp_z": "1/s", "bias_x": "rad/s²", "bias_y": "rad/s²", "bias_z": "rad/s²",
             "kv": "1/V", "hover_pwm_3.7V": "PWM", "hover_pwm_4.0V": "PWM", "hover_pwm_3.4V": "PWM"}
    bd = pd.DataFrame(boots)
    if len(bd):
        bd["kv"] = bd["kfv"] / bd["kf"]
        for v in (3.7, 4.0, 3.4):
            bd[f"hover_pwm_{v}V"] = [FittedParams(**_undict(r)).hover_pwm(v) for r in bd.to_dict("records")]
    vals = {**best.as_dict(), "kv": best.kv, **{f"hover_pwm_{v}V": best.hover_pwm(v) for v in (3.7, 4.0, 3.4)}}
    rows = []
    for k, unit in units.items():
        lo, hi = (np.percentile(bd[k], [2.5, 97.5]) if len(bd) else (math.nan, math.nan))
        rows.append({"parameter": k, "value": vals[k], "ci_lo": lo, "ci_hi": hi, "unit": unit,
                     "n_boot": len(bd), "n_flights": len(train)})
    gtab = pd.DataFrame([{"tau": t, "delay": d, "cost": c} for (t, d), c in zip(grid, costs, strict=True)])
    return best, pd.DataFrame(rows), gtab


def _undict(r: dict) -> dict:
    names = {f.name for f in fields(FittedParams)}
    out = {k: v for k, v in r.items() if k in names}
    out["bias"] = (r["bias_x"], r["bias_y"], r["bias_z"])
    return out
