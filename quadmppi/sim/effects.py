"""What a real Crazyflie adds to the rigid body (docs/design.md, "A realistic Crazyflie"), for both simulator backends.

Six effects, each a frozen parameter dataclass and each off unless given (``None`` in
:class:`Effects`):

1. :class:`MotorLag` — first-order motor speed, ω̇ = (u − ω)/τ_m, integrated exactly over each
   1/240 s substep (zero-order hold): ω ← u + (ω − u)·exp(−Δt/τ_m). The motor speeds are part of
   the simulator's state (``Simulator.motor_rpm``).
2. :class:`Latency` — the command reaches the motors d whole 240 Hz substeps late: u_k = cmd_{k−d}.
3. :class:`Battery` — sag: the motor speed a command reaches scales with the loaded pack voltage,
   ω_target = u·(V/V_ref)^β (β = 1: a DC motor's speed at a fixed duty is ∝ its voltage), so thrust ∝ (V/V_ref)^2β;
   V = V_oc(q) − R·I, V_oc(q) = V_full − k_q·q, I = c_I·Σω_i², q = ∫I dt (the charge drawn).
4. :class:`ParamSpread` — the simulated drone's mass, inertia, kf and km are the nominal CF2X's times
   given factors (``Simulator.params`` stays nominal: it is what the analytical model and the clip use).
5. :class:`Wind` — steady wind plus :class:`DrydenGust` turbulence (MIL-F-8785C forming filters, our
   own implementation), acting through the drag model on the air-relative velocity: since the drag
   F = −K·Σω·Rᵀv is linear in v, the wind adds F_wind = drag_body(ω, −Rᵀw) (body frame, at the
   centre of mass), whether or not the world's own drag is on — with drag on, the sum is exactly
   drag_body(ω, Rᵀ(v − w)).
6. :class:`EstimateNoise` — the controller sees the true state plus white Gaussian noise, its position and
   velocity optionally some substeps old (``Simulator.observe``); simulators and metrics keep the true state.

Order in every physics substep: latency buffer → battery scale → motor lag → the backend's wrench.
:class:`RandomEffects` draws per-drone effects (the ``realistic-random`` family), seeded per episode. The
runtime state of N drones' effects (motor speeds, latency buffers, charge, gusts) is :mod:`quadmppi.sim.effects_state`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_PHYSICS, QuadParams, cf2x
from quadmppi.core.validation import check_fields

# -- the facts the defaults are fitted to (docs/design.md, "A realistic Crazyflie") ------------------------------------

MOTOR_TAU_S: float = 0.072
"""Crazyflie motor time constant (s): rotorpy ``crazyflie_params`` τ_m; Eschmann et al., IROS 2024."""
LATENCY_SUBSTEPS: int = 4
"""Default command latency in 240 Hz substeps (4/240 s ≈ 17 ms; Crazyswarm reports 8–26 ms)."""
PWM_MAX: float = 65535.0
"""Full-scale Crazyflie motor PWM."""
PWM94_RPM: float = 0.2685 * 0.94 * PWM_MAX + 4070.3
"""Motor speed at 94 % PWM by the DSLPID motor map RPM = 0.2685·PWM + 4070.3 (≈ 20611 RPM)."""
BATTERY_R_INTERNAL: float = (4.01 - 3.30) / 4.4
"""Pack internal resistance (Ω): 4.01 V idle → 3.30 V at 4.4 A (94 % PWM; Bitcraze "PWM to thrust")."""
BATTERY_CURRENT_COEFF: float = 4.4 / (4.0 * PWM94_RPM**2)
"""c_I in I = c_I·Σω_i² (A/RPM²): 4.4 A with four motors at 94 % PWM. Gives 2.17 A at hover (≈ 7 min on
250 mAh, a Crazyflie's flight time) and 3.73 V at 50 % PWM (measured 3.71 V)."""
BATTERY_V_FULL: float = 4.2
"""Open-circuit voltage of a full 1S LiPo pack (V)."""
FLIGHT_S: float = 300.0
"""The flight over which the pack falls ≈ 4.2 → 3.5 V (s; NanoBench ``pwr_pm_vbat``)."""
V_END_OF_FLIGHT: float = 3.5
"""Loaded pack voltage after :data:`FLIGHT_S` of hover (V)."""


def _hover_current() -> float:
    return BATTERY_CURRENT_COEFF * 4.0 * cf2x().hover_rpm**2


BATTERY_V_REF: float = BATTERY_V_FULL - BATTERY_R_INTERNAL * _hover_current()
"""Loaded voltage of a full pack at the nominal hover (≈ 3.85 V): a command gives exactly its RPM here."""
BATTERY_DVOC_DQ: float = (BATTERY_V_REF - V_END_OF_FLIGHT) / (_hover_current() * FLIGHT_S)
"""Open-circuit voltage drop per coulomb drawn (V/C), fitted so that :data:`FLIGHT_S` of nominal hover
ends at :data:`V_END_OF_FLIGHT` under load (≈ 5.4e-4 V/C)."""


def _positive(cls: str, name: str, value: float, unit: str, allow_zero: bool = False) -> None:
    if not (value >= 0 if allow_zero else value > 0):
        raise ConfigError(f"{cls}.{name}={value!r} must be {'≥ 0' if allow_zero else '> 0'} ({unit})")


def _triple(cls: str, name: str, value: object, unit: str, low: str | None = None) -> tuple[float, float, float]:
    """``value`` as 3 finite floats; ``low`` '> 0' or '≥ 0' adds that bound. Anything else raises ConfigError."""
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        arr = np.array([])
    ok = arr.shape == (3,) and bool(np.isfinite(arr).all())
    if ok and low is not None:
        ok = bool((arr > 0).all() if low == "> 0" else (arr >= 0).all())
    if not ok:
        raise ConfigError(f"{cls}.{name}={value!r} must be 3 finite numbers{' ' + low if low else ''} ({unit})")
    return tuple(float(v) for v in arr)  # type: ignore[return-value]


# -- parameter dataclasses -------------------------------------------------------------------------


@dataclass(frozen=True)
class MotorLag:
    """First-order motor dynamics ω̇ = (u − ω)/τ_m, per motor, integrated exactly per 240 Hz substep."""

    tau_s: float = MOTOR_TAU_S
    """Motor time constant τ_m (s), ≥ 0 (0: the motor follows the command at once)."""

    def __post_init__(self) -> None:
        check_fields(self)
        _positive("MotorLag", "tau_s", self.tau_s, "s", allow_zero=True)

    def decay(self, dt: float = DT_PHYSICS) -> float:
        """exp(−Δt/τ_m): the fraction of a step change still missing after one substep of Δt (s)."""
        return math.exp(-dt / self.tau_s) if self.tau_s > 0 else 0.0


@dataclass(frozen=True)
class Latency:
    """Command latency of a whole number of 240 Hz physics substeps."""

    substeps: int = LATENCY_SUBSTEPS
    """Delay d ≥ 0 in substeps of 1/240 s: the motors get, in substep k, the command of substep k − d."""

    def __post_init__(self) -> None:
        check_fields(self)
        if self.substeps < 0:
            raise ConfigError(f"Latency.substeps={self.substeps!r} must be an integer ≥ 0 (240 Hz substeps)")

    @property
    def seconds(self) -> float:
        """The delay in seconds."""
        return self.substeps * DT_PHYSICS


@dataclass(frozen=True)
class Battery:
    """Battery sag: V = V_full − k_q·q − R·I, I = c_I·Σω_i², q = ∫I dt; motor target ω = u·V/V_ref.

    Defaults fitted to the facts in docs/design.md, "A realistic Crazyflie" (the module constants): thrust at a fixed
    command is ∝ (V/V_ref)², exactly nominal at hover with a full pack; after 5 min of hover the loaded pack
    is at 3.5 V, so holding the hover speed takes V_ref/V ≈ 1.10 × the command, and the unchanged
    hover command gives 0.85 of the weight (V recovers to 3.55 V as the lower speed draws less current).
    The voltage of a substep uses the current of the previous one (no algebraic loop).
    """

    v_full: float = BATTERY_V_FULL
    """Open-circuit voltage of the pack with nothing drawn (V)."""
    r_internal: float = BATTERY_R_INTERNAL
    """Internal resistance R (Ω), ≥ 0."""
    current_coeff: float = BATTERY_CURRENT_COEFF
    """c_I: pack current per Σω_i² of the four motors (A/RPM²), ≥ 0."""
    dvoc_dq: float = BATTERY_DVOC_DQ
    """k_q: open-circuit voltage drop per charge drawn (V/C), ≥ 0."""
    v_ref: float = BATTERY_V_REF
    """Voltage at which a command gives exactly its RPM (V), > 0."""
    initial_drawn: float = 0.0
    """Charge already drawn at reset q_0 (C), ≥ 0 (e.g. I_hover·t to start t seconds into a flight)."""
    speed_exponent: float = 1.0
    """β in ω_target = u·(V/V_ref)^β, > 0: 1 for a DC motor at a fixed duty; a firmware that compensates the voltage
    in part, as a real Crazyflie's does, gives less (the ``nanobench`` world's is fitted to real flights)."""

    def __post_init__(self) -> None:
        check_fields(self)
        _positive("Battery", "v_full", self.v_full, "V")
        _positive("Battery", "v_ref", self.v_ref, "V")
        _positive("Battery", "speed_exponent", self.speed_exponent, "1")
        for name in ("r_internal", "current_coeff", "dvoc_dq", "initial_drawn"):
            _positive("Battery", name, getattr(self, name), {"r_internal": "Ω", "current_coeff": "A/RPM²",
                                                            "dvoc_dq": "V/C", "initial_drawn": "C"}[name], True)

    def current(self, rpm: npt.ArrayLike) -> np.ndarray:
        """Pack current I = c_I·Σω_i² (A), shape (…,), from motor speeds (…, 4) (RPM)."""
        rpm = np.asarray(rpm, dtype=float)
        return self.current_coeff * (rpm**2).sum(axis=-1)

    def voltage(self, drawn: npt.ArrayLike, current: npt.ArrayLike) -> np.ndarray:
        """Loaded voltage V = max(V_full − k_q·q − R·I, 0) (V) after charge ``drawn`` q (C) at ``current`` I (A)."""
        return np.maximum(self.v_full - self.dvoc_dq * np.asarray(drawn) - self.r_internal * np.asarray(current), 0.0)

    def speed_scale(self, volt: npt.ArrayLike) -> npt.ArrayLike:
        """(V/V_ref)^β: the motor speed a command reaches, per RPM commanded, at loaded voltage V (numpy or torch)."""
        r = volt / self.v_ref
        return r if self.speed_exponent == 1.0 else r**self.speed_exponent

    def hover_command(self, hover_rpm: float, drawn: float) -> float:
        """The command (RPM) that holds all four motors at ``hover_rpm`` after ``drawn`` coulombs."""
        v = float(self.voltage(drawn, self.current(np.full(4, hover_rpm))))
        return hover_rpm / float(self.speed_scale(v))


@dataclass(frozen=True)
class ParamSpread:
    """The simulated drone's parameters as factors of the nominal CF2X (dimensionless, > 0)."""

    mass: float = 1.0
    """Mass factor (m = factor · 0.027 kg)."""
    inertia: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """Factors of (Ixx, Iyy, Izz)."""
    kf: float = 1.0
    """Thrust-coefficient factor (also scales the ground-effect thrust, which is ∝ kf·ω²)."""
    km: float = 1.0
    """Reaction-torque coefficient factor."""
    drag: float = 1.0
    """Rotor-drag coefficient factor (both drag_xy and drag_z; PyBullet's ``drag`` aero effect)."""

    def __post_init__(self) -> None:
        check_fields(self)
        object.__setattr__(self, "inertia", _triple("ParamSpread", "inertia", self.inertia,
                                                    "factors of Ixx, Iyy, Izz", "> 0"))
        for name in ("mass", "kf", "km", "drag"):
            _positive("ParamSpread", name, getattr(self, name), "factor of the nominal value")

    def apply(self, params: QuadParams) -> QuadParams:
        """``params`` with mass, inertia, kf and km scaled by these factors.

        The scaled principal moments must be those of a rigid body (each ≤ the sum of the other two;
        PyBullet silently zeroes any other inertia).
        """
        inertia = tuple(i * f for i, f in zip(params.inertia, self.inertia, strict=True))
        ixx, iyy, izz = inertia
        if izz > ixx + iyy or ixx > iyy + izz or iyy > ixx + izz:
            raise ConfigError(f"ParamSpread.inertia={self.inertia!r} gives (Ixx, Iyy, Izz)={inertia!r} kg·m², not a "
                              "rigid body's: each moment must be ≤ the sum of the other two (Izz ≤ Ixx + Iyy)")
        return replace(params, mass=params.mass * self.mass, kf=params.kf * self.kf, km=params.km * self.km,
                       inertia=inertia, drag_xy=params.drag_xy * self.drag, drag_z=params.drag_z * self.drag)


@dataclass(frozen=True)
class DrydenGust:
    """Dryden turbulence (MIL-F-8785C), one forming filter per axis, driven by seeded white noise.

    Axes: u along the steady wind's horizontal direction (world x when there is none), v horizontal
    to its left, w up. Spectra (one-sided, ∫₀^∞ Φ dω = σ², temporal frequency ω = Ω·V):
    Φ_u(ω) = σ_u²·(2L_u/πV)/(1 + (L_u ω/V)²), Φ_{v,w}(ω) = σ²·(L/πV)·(1 + 3(Lω/V)²)/(1 + (Lω/V)²)².
    """

    sigma: tuple[float, float, float] = (0.2, 0.2, 0.1)
    """Gust standard deviations (σ_u, σ_v, σ_w) (m/s), ≥ 0."""
    length: tuple[float, float, float] = (7.8, 7.8, 1.0)
    """Turbulence length scales (L_u, L_v, L_w) (m), > 0."""
    airspeed: float = 1.0
    """V (m/s), > 0: the speed at which the frozen turbulence field passes the drone (the mean wind)."""

    def __post_init__(self) -> None:
        check_fields(self)
        object.__setattr__(self, "sigma", _triple("DrydenGust", "sigma", self.sigma, "m/s", "≥ 0"))
        object.__setattr__(self, "length", _triple("DrydenGust", "length", self.length, "m", "> 0"))
        _positive("DrydenGust", "airspeed", self.airspeed, "m/s")

    @classmethod
    def low_altitude(cls, wind_speed: float, height: float = 1.0, min_airspeed: float = 0.5) -> DrydenGust:
        """MIL-F-8785C low-altitude model with W20 = ``wind_speed`` (m/s) at ``height`` h (m).

        L_w = h, L_u = L_v = h/(0.177 + 0.000823 h)^1.2, σ_w = 0.1·W20, σ_u = σ_v = σ_w/(0.177 + 0.000823 h)^0.4
        (h in feet inside the brackets); airspeed = max(W20, ``min_airspeed``).
        """
        if not (math.isfinite(wind_speed) and wind_speed >= 0):
            raise ConfigError(f"wind_speed={wind_speed!r} must be a finite number ≥ 0 (m/s)")
        if not (math.isfinite(height) and height > 0):
            raise ConfigError(f"height={height!r} must be a finite number > 0 (m)")
        h_ft = height / 0.3048
        k = 0.177 + 0.000823 * h_ft
        l_uv = height / k**1.2
        s_w = 0.1 * wind_speed
        s_uv = s_w / k**0.4
        return cls(sigma=(s_uv, s_uv, s_w), length=(l_uv, l_uv, height), airspeed=max(wind_speed, min_airspeed))

    def psd(self, omega: npt.ArrayLike) -> np.ndarray:
        """One-sided Dryden spectra Φ_u, Φ_v, Φ_w at temporal frequencies ω (rad/s), shape (…, 3) ((m/s)²·s)."""
        w = np.asarray(omega, dtype=float)[..., None]
        s, length, v = np.asarray(self.sigma), np.asarray(self.length), self.airspeed
        x2 = (length * w / v) ** 2
        long = s**2 * 2 * length / (math.pi * v) / (1 + x2)
        lat = s**2 * length / (math.pi * v) * (1 + 3 * x2) / (1 + x2) ** 2
        return np.concatenate([long[..., :1], lat[..., 1:]], axis=-1)

    def filters(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The standard forming filters (A, B, C) of u, v, w; driven by white noise of two-sided PSD π.

        H_u(s) = σ_u·√(2L_u/πV)/(1 + T_u s), H_{v,w}(s) = σ·√(L/πV)·(1 + √3·T s)/(1 + T s)², T = L/V.
        (With ∫₀^∞ |H(iω)|² dω = σ², white noise of two-sided PSD π gives output variance σ².)
        """
        out = []
        for axis in range(3):
            s, length, v = self.sigma[axis], self.length[axis], self.airspeed
            t = length / v
            if axis == 0:
                k = s * math.sqrt(2 * length / (math.pi * v))
                out.append((np.array([[-1 / t]]), np.array([[1.0]]), np.array([[k / t]])))
            else:
                k = s * math.sqrt(length / (math.pi * v))
                a = np.array([[0.0, 1.0], [-1 / t**2, -2 / t]])
                out.append((a, np.array([[0.0], [1.0]]), np.array([[k / t**2, k * math.sqrt(3) / t]])))
        return out


@dataclass(frozen=True)
class Wind:
    """Steady wind plus optional Dryden gusts, in the world frame, acting through the drag model."""

    steady: tuple[float, float, float] = (1.0, 0.0, 0.0)
    """Steady wind velocity, world frame (m/s)."""
    gust: DrydenGust | None = field(default_factory=lambda: DrydenGust.low_altitude(1.0))
    """Turbulence on top of the steady wind (None: none)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "steady", _triple("Wind", "steady", self.steady, "world-frame m/s"))
        if self.gust is not None and not isinstance(self.gust, DrydenGust):
            raise ConfigError(f"Wind.gust={self.gust!r} must be a DrydenGust or None")

    def gust_axes(self) -> np.ndarray:
        """Columns: the gust axes u, v, w in the world frame, shape (3, 3)."""
        h = np.array([self.steady[0], self.steady[1], 0.0])
        n = np.linalg.norm(h)
        u = h / n if n > 1e-12 else np.array([1.0, 0.0, 0.0])
        return np.stack([u, np.array([-u[1], u[0], 0.0]), np.array([0.0, 0.0, 1.0])], axis=1)


@dataclass(frozen=True)
class EstimateNoise:
    """White Gaussian noise on the state the controller sees (onboard estimate); metrics use the truth."""

    pos: tuple[float, float, float] = (0.01, 0.01, 0.01)
    """Position noise std per world axis (m); EKF position error ≈ 3–20 mm (NanoBench task 3)."""
    att: tuple[float, float, float] = (0.01, 0.01, 0.02)
    """Attitude noise std, a body-frame rotation vector q ⊗ exp(δθ) (rad); our choice (≈ 0.6°, 1.1° yaw)."""
    vel: tuple[float, float, float] = (0.03, 0.03, 0.03)
    """Velocity noise std per world axis (m/s); our choice (a 1 cm estimate differenced over ≈ 1/3 s)."""
    ang_vel: tuple[float, float, float] = (0.1, 0.1, 0.25)
    """Body-rate noise std (p, q, r) (rad/s): gyro noise of the firmware's ``physical_constants``."""
    delay_substeps: int = 0
    """Age of the position and velocity estimates in 240 Hz substeps, ≥ 0: motion capture reaches the drone over a
    radio link, while attitude and body rates come from its own gyroscope, current (0: no delay)."""

    def __post_init__(self) -> None:
        for name in ("pos", "att", "vel", "ang_vel"):
            unit = {"pos": "m", "att": "rad", "vel": "m/s", "ang_vel": "rad/s"}[name]
            object.__setattr__(self, name, _triple("EstimateNoise", name, getattr(self, name), f"std, {unit}", "≥ 0"))
        d = self.delay_substeps
        if isinstance(d, bool) or not isinstance(d, int | np.integer) or d < 0:
            raise ConfigError(f"EstimateNoise.delay_substeps={d!r} must be an integer ≥ 0 (240 Hz substeps)")


_EFFECT_TYPES = {"motor": MotorLag, "latency": Latency, "battery": Battery, "spread": ParamSpread, "wind": Wind,
                 "estimate": EstimateNoise}


@dataclass(frozen=True)
class Effects:
    """The effects of one simulated drone; each ``None`` is off. ``Effects()`` is today's ideal world."""

    motor: MotorLag | None = None
    """First-order motor lag."""
    latency: Latency | None = None
    """Command latency."""
    battery: Battery | None = None
    """Battery sag."""
    spread: ParamSpread | None = None
    """Parameter spread of the simulated drone."""
    wind: Wind | None = None
    """Steady wind and gusts."""
    estimate: EstimateNoise | None = None
    """Noise on the state the controller sees."""

    def __post_init__(self) -> None:
        for name, cls in _EFFECT_TYPES.items():
            value = getattr(self, name)
            if value is not None and not isinstance(value, cls):
                raise ConfigError(f"Effects.{name}={value!r} must be a {cls.__name__} or None (off)")

    @classmethod
    def realistic(cls) -> Effects:
        """Every effect at its default (τ_m 0.072 s, 4 substeps, sag, nominal parameters, 1 m/s wind, noise)."""
        return cls(MotorLag(), Latency(), Battery(), ParamSpread(), Wind(), EstimateNoise())

    @property
    def on(self) -> tuple[str, ...]:
        """Names of the effects switched on."""
        return tuple(n for n in _EFFECT_TYPES if getattr(self, n) is not None)


@dataclass(frozen=True)
class RandomEffects:
    """A family of drones: each draws its own effects, uniformly in these ranges, per episode (seeded).

    Ranges are (low, high), inclusive. Inertia draws one factor for Ixx = Iyy (the frame is symmetric) and one
    for Izz, the latter capped so that Izz ≤ Ixx + Iyy (a rigid body's; nominal Izz/(Ixx + Iyy) = 0.78, so the
    cap binds only when Ixx, Iyy are drawn below ≈ 0.93 and Izz high). The wind has a uniform speed and
    horizontal direction, with low-altitude Dryden gusts at that speed.
    """

    tau_s: tuple[float, float] = (0.03, 0.12)
    """Motor time constant τ_m (s)."""
    latency_substeps: tuple[int, int] = (0, 6)
    """Latency (240 Hz substeps), integers."""
    mass: tuple[float, float] = (0.85, 1.15)
    """Mass factor."""
    inertia: tuple[float, float] = (0.8, 1.2)
    """Inertia factors (Ixx = Iyy, and Izz drawn separately)."""
    kf: tuple[float, float] = (0.9, 1.1)
    """Thrust-coefficient factor."""
    km: tuple[float, float] = (1.0, 1.0)
    """Torque-coefficient factor (nominal: the family does not draw it)."""
    wind_speed: tuple[float, float] = (0.0, 2.0)
    """Steady horizontal wind speed (m/s)."""
    gust_height: float = 1.0
    """Height h (m) of the MIL-F-8785C gust scales."""
    battery: Battery | None = field(default_factory=Battery)
    """Battery sag of every drone (None: off)."""
    estimate: EstimateNoise | None = field(default_factory=EstimateNoise)
    """Estimate noise of every drone (None: off)."""

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("tau_s", "latency_substeps", "mass", "inertia", "kf", "km", "wind_speed"):
            lo, hi = getattr(self, name)
            floor = 0 if name in ("tau_s", "latency_substeps", "wind_speed") else 1e-12
            if not floor <= lo <= hi:
                raise ConfigError(f"RandomEffects.{name}={(lo, hi)!r} must be a range (low, high) with "
                                  f"{'0' if floor == 0 else '0 <'} ≤ low ≤ high")
        _positive("RandomEffects", "gust_height", self.gust_height, "m")

    def draw(self, rng: np.random.Generator | DroneStreams, n: int, params: QuadParams | None = None) -> list[Effects]:
        """Effects of ``n`` drones, each drawn in turn (the same rng state gives the same drones).

        ``rng``: one generator for all, or :class:`DroneStreams` (drone i from its own stream, so that a drone
        is the same however many share the batch). ``params`` (default CF2X) are the nominal parameters the
        factors scale (for the Izz cap).
        """
        params = params or cf2x()
        rngs = rng.rngs if isinstance(rng, DroneStreams) else [rng] * n
        if len(rngs) != n:
            raise ConfigError(f"draw: {len(rngs)} streams for n={n} drones (one each)")
        ix, iy, izz = params.inertia
        out = []
        for g in rngs:
            u = g.uniform
            tau, lat = u(*self.tau_s), int(g.integers(self.latency_substeps[0], self.latency_substeps[1] + 1))
            mass, ixy, iz, kf, km = (u(*r) for r in (self.mass, self.inertia, self.inertia, self.kf, self.km))
            # Izz' ≤ Ixx' + Iyy' (Ixx' ≤ Iyy' + Izz' holds: Ixx = Iyy), 1e-9 inside so that rounding in
            # ParamSpread.apply cannot push a capped draw over the bound
            iz = min(iz, ixy * (ix + iy) / izz * (1.0 - 1e-9))
            speed, heading = u(*self.wind_speed), u(0.0, 2 * math.pi)
            steady = (speed * math.cos(heading), speed * math.sin(heading), 0.0)
            gust = DrydenGust.low_altitude(float(speed), self.gust_height) if speed > 0 else None
            out.append(Effects(MotorLag(float(tau)), Latency(lat), self.battery,
                               ParamSpread(float(mass), (float(ixy), float(ixy), float(iz)), float(kf), float(km)),
                               Wind(steady, gust), self.estimate))
        return out


class DroneStreams:
    """One random stream per drone, drone i's from ``default_rng([*key, i])``.

    What a drone draws (its parameters, gusts, estimate noise) then depends on the key and its index only,
    not on how many drones share the simulator (an evaluation flies its episodes as the drones of one batch).
    ``ids``: the drones' indices i (a count n: 0 … n − 1), so drone i of a batch can also fly alone.
    """

    BLOCK = 1024
    """Normals drawn ahead per drone at a time (a drone's sequence is the same however it is cut)."""

    def __init__(self, key: tuple[int, ...], ids: int | Sequence[int]) -> None:
        ids = range(ids) if isinstance(ids, int | np.integer) else ids
        self.rngs = [np.random.default_rng([*key, int(i)]) for i in ids]
        self._buf = np.empty((len(self.rngs), 0))
        self._pos = 0

    def standard_normal(self, shape: tuple[int, ...]) -> np.ndarray:
        """Standard normals of ``shape`` = (N, …), row i the next values of drone i's stream."""
        if shape[0] != len(self.rngs):
            raise ConfigError(f"standard_normal: shape {shape} for {len(self.rngs)} drones (the first axis)")
        k = math.prod(shape[1:])
        if self._pos + k > self._buf.shape[1]:  # every drone draws alike, so one position serves all
            more = max(k, self.BLOCK)
            self._buf = np.concatenate([self._buf[:, self._pos:],
                                        np.stack([g.standard_normal(more) for g in self.rngs])], axis=1)
            self._pos = 0
        out = self._buf[:, self._pos:self._pos + k]
        self._pos += k
        return out.reshape(shape)


EffectsSpec = Effects | RandomEffects | list[Effects] | tuple[Effects, ...] | None
"""What a simulator accepts: one Effects for all drones, one per drone, a random family, or None (off)."""


def describe(effects: Effects) -> dict[str, float]:
    """One flat record of a drone's effect values (the ``Simulator.draws`` columns); NaN where off."""
    nan = float("nan")
    m, lat, b, s, w = effects.motor, effects.latency, effects.battery, effects.spread, effects.wind
    steady = w.steady if w is not None else (nan, nan, nan)
    return {"tau_m_s": m.tau_s if m else nan, "latency_substeps": lat.substeps if lat else nan,
            "mass_factor": s.mass if s else nan, "ixx_factor": s.inertia[0] if s else nan,
            "iyy_factor": s.inertia[1] if s else nan, "izz_factor": s.inertia[2] if s else nan,
            "kf_factor": s.kf if s else nan, "km_factor": s.km if s else nan,
            "wind_x": steady[0], "wind_y": steady[1], "wind_z": steady[2],
            "wind_speed": float(np.linalg.norm(steady)) if w is not None else nan,
            "gust_sigma_u": w.gust.sigma[0] if w is not None and w.gust is not None else (0.0 if w else nan),
            "battery_initial_drawn_c": b.initial_drawn if b else nan}


def episode_drones(spec: EffectsSpec, seed: int, episode: int, ids: Sequence[int],
                   params: QuadParams | None = None) -> list[Effects] | None:
    """The effects of drones ``ids`` in ``episode`` of a simulator seeded ``seed`` (``Simulator``'s draws).

    A random family draws drone i from ``DroneStreams((seed, episode, 0), ids)``; None when all effects are off.
    """
    return resolve(spec, len(ids), DroneStreams((seed, episode, 0), ids), params)


def resolve(spec: EffectsSpec, n: int, rng: np.random.Generator | DroneStreams, params: QuadParams | None = None
            ) -> list[Effects] | None:
    """Per-drone effects of one episode (``rng`` draws a random family around ``params``); None when all are off."""
    if spec is None:
        return None
    if isinstance(spec, RandomEffects):
        drones = spec.draw(rng, n, params)
    elif isinstance(spec, Effects):
        drones = [spec] * n
    elif isinstance(spec, list | tuple) and all(isinstance(e, Effects) for e in spec):
        if len(spec) != n:
            raise ConfigError(f"effects holds {len(spec)} Effects; this simulator has n_drones={n} (one each)")
        drones = list(spec)
    else:
        raise ConfigError(f"effects={spec!r:.100} must be an Effects, a list of one Effects per drone, a "
                          "RandomEffects or None")
    return drones if any(e.on for e in drones) else None
