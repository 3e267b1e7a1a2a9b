"""Crazyflie 2.x ("CF2X") parameters, loaded from the project's own URDF.

All quantities are SI; motor speeds are in RPM. The body frame is x forward, z along thrust,
arms at 45° to the body axes; motors in the official Crazyflie order 0 (+,−), 1 (−,−), 2 (−,+),
3 (+,+) in body x, y.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, fields
from functools import lru_cache
from pathlib import Path

import numpy as np

from quadmppi.core.errors import ConfigError
from quadmppi.core.validation import check_fields

URDF_PATH = Path(__file__).parents[1] / "assets" / "cf2x.urdf"

PHYSICS_HZ: int = 240
"""Physics integration rate (Hz)."""
CTRL_HZ: int = 48
"""Control and logging rate (Hz)."""
SUBSTEPS: int = PHYSICS_HZ // CTRL_HZ
"""Physics steps per control step (5)."""
DT_PHYSICS: float = 1.0 / PHYSICS_HZ
"""Physics time step (s)."""
DT_CTRL: float = 1.0 / CTRL_HZ
"""Control time step (s)."""

RAD_S_PER_RPM: float = 2.0 * math.pi / 60.0
"""One RPM in rad/s."""
PWM_FULL: float = 65535.0
"""Full-scale motor PWM of the Crazyflie's 16-bit motor driver (PWM units)."""
CF_PWM_TO_RPM_SLOPE: float = 0.2685
"""Slope of the Crazyflie 2.x motor map RPM = a·PWM + b (RPM per PWM unit)."""
CF_PWM_TO_RPM_OFFSET: float = 4070.3
"""Offset b of the Crazyflie 2.x motor map (RPM)."""

_PROPERTIES = {
    "arm": "arm",
    "kf": "kf",
    "km": "km",
    "thrust2weight": "thrust2weight",
    "gravity": "gravity",
    "prop_radius": "prop_radius",
    "k_ge": "gnd_eff_coeff",
    "drag_xy": "drag_coeff_xy",
    "drag_z": "drag_coeff_z",
    "dw_c1": "dw_coeff_1",
    "dw_c2": "dw_coeff_2",
    "dw_c3": "dw_coeff_3",
    "collision_radius": "collision_radius",
    "collision_height": "collision_height",
}


@dataclass(frozen=True)
class QuadParams:
    """Physical parameters of one quadcopter (SI units, RPM for motor speeds)."""

    mass: float
    """Total mass m (kg)."""
    inertia: tuple[float, float, float]
    """Principal moments of inertia (Ixx, Iyy, Izz) about the body axes (kg·m²)."""
    arm: float
    """Arm length L, centre to motor (m)."""
    kf: float
    """Thrust coefficient: F_i = kf·ω_i² (N/RPM²)."""
    km: float
    """Reaction-torque coefficient: M_i = km·ω_i² (N·m/RPM²)."""
    thrust2weight: float
    """Maximum total thrust over weight (dimensionless)."""
    gravity: float
    """Gravitational acceleration g (m/s²), acting along world −z."""
    prop_radius: float
    """Propeller radius r_p (m)."""
    k_ge: float
    """Ground-effect coefficient (dimensionless)."""
    drag_xy: float
    """Drag coefficient along body x and y (kg/rad)."""
    drag_z: float
    """Drag coefficient along body z (kg/rad)."""
    dw_c1: float
    """Downwash coefficient c1 (N)."""
    dw_c2: float
    """Downwash coefficient c2 (dimensionless)."""
    dw_c3: float
    """Downwash coefficient c3 (m)."""
    collision_radius: float
    """Radius of the collision cylinder (m)."""
    collision_height: float
    """Height of the collision cylinder (m)."""
    motor_positions: np.ndarray = field(repr=False)
    """Motor positions in the body frame, shape (4, 3) (m), rows in motor order 0..3."""
    yaw_signs: tuple[float, float, float, float] = (-1.0, 1.0, -1.0, 1.0)
    """Sign of each motor's reaction torque about body z: τz = km·Σ s_i·ω_i² (−1: the rotor spins
    counter-clockwise seen from above, so its drag turns the body clockwise; two of each)."""
    min_rpm: float = 0.0
    """The lowest speed the motors are commanded to (RPM): an idle speed, or the speed of a minimum thrust; 0 for
    the CF2X. MPPI's samples, the PID and the simulators clip to [min_rpm, :attr:`max_rpm`]."""
    pwm_to_rpm: tuple[float, float] = (CF_PWM_TO_RPM_SLOPE, CF_PWM_TO_RPM_OFFSET)
    """The motor driver's map RPM = a·PWM + b for PWM in [0, PWM_FULL] ((RPM per PWM unit, RPM)): what the PID
    commands through (its ceiling is min(a·PWM_FULL + b, :attr:`max_rpm`)). Default: the Crazyflie 2.x map."""

    def __post_init__(self) -> None:
        check_fields(self)  # every number finite (and a number)
        for name in ("mass", "kf", "km", "arm", "prop_radius", "gravity", "collision_radius", "collision_height"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"QuadParams.{name}={getattr(self, name)!r} must be > 0")
        if not self.thrust2weight > 1:
            raise ConfigError(f"QuadParams.thrust2weight={self.thrust2weight!r} must be > 1: at or below 1 the "
                              "maximum thrust cannot carry the weight (MAX_RPM ≤ HOVER_RPM)")
        if len(self.inertia) != 3 or not all(v > 0 for v in self.inertia):
            raise ConfigError(f"QuadParams.inertia={self.inertia!r} must be 3 finite numbers > 0 "
                              "(Ixx, Iyy, Izz) (kg·m²)")
        signs = tuple(self.yaw_signs)
        if len(signs) != 4 or sorted(signs) != [-1.0, -1.0, 1.0, 1.0]:
            raise ConfigError(f"QuadParams.yaw_signs={self.yaw_signs!r} must be four of ±1, two of each (motor order "
                              "0..3; −1: spins counter-clockwise seen from above)")
        a, b = (tuple(self.pwm_to_rpm) + (None, None))[:2] if len(self.pwm_to_rpm) == 2 else (None, None)
        if a is None or not a > 0 or not b >= 0:
            raise ConfigError(f"QuadParams.pwm_to_rpm={self.pwm_to_rpm!r} must be (a > 0 RPM per PWM unit, b ≥ 0 RPM): "
                              "the motor map RPM = a·PWM + b")
        if not 0.0 <= self.min_rpm < self.hover_rpm:
            raise ConfigError(f"QuadParams.min_rpm={self.min_rpm!r} must be in [0, hover speed {self.hover_rpm:.1f}) "
                              "(RPM): the motors must be able to go below hover")
        motors = self.motor_positions
        try:
            motors = np.asarray(motors, dtype=float)
        except (TypeError, ValueError):
            motors = None
        if motors is None or motors.shape != (4, 3) or not np.isfinite(motors).all():
            shown = motors.tolist() if motors is not None else self.motor_positions
            raise ConfigError(f"QuadParams.motor_positions={shown!r} must be a (4, 3) array of finite numbers (m), "
                              "one row per motor 0..3")

    def __eq__(self, other: object) -> bool:
        """Field-by-field equality; the motor positions are compared as arrays (the generated ``==`` cannot)."""
        if not isinstance(other, QuadParams):
            return NotImplemented
        return all(np.array_equal(getattr(self, f.name), getattr(other, f.name)) for f in fields(self))

    @property
    def weight(self) -> float:
        """m·g (N)."""
        return self.mass * self.gravity

    @property
    def hover_rpm(self) -> float:
        """RPM at which four motors carry the weight: √(mg / 4kf) (RPM)."""
        return math.sqrt(self.weight / (4.0 * self.kf))

    @property
    def max_rpm(self) -> float:
        """Maximum motor speed √(t2w·mg / 4kf) (RPM)."""
        return math.sqrt(self.thrust2weight * self.weight / (4.0 * self.kf))

    @property
    def kf_si(self) -> float:
        """Thrust coefficient per (rad/s)²: F_i = kf_si·Ω_i² (N/(rad/s)²)."""
        return self.kf / RAD_S_PER_RPM**2

    @property
    def km_si(self) -> float:
        """Reaction-torque coefficient per (rad/s)²: M_i = km_si·Ω_i² (N·m/(rad/s)²)."""
        return self.km / RAD_S_PER_RPM**2

    @property
    def max_speed(self) -> float:
        """Maximum motor speed in rad/s (:attr:`max_rpm` · 2π/60)."""
        return self.max_rpm * RAD_S_PER_RPM

    @classmethod
    def from_si(cls, mass: float, inertia: tuple[float, float, float], kf: float, km: float, max_speed: float,
                arm: float, motor_positions: np.ndarray | None = None, min_speed: float = 0.0,
                **kw: object) -> QuadParams:
        """A quadcopter from SI coefficients.

        Args:
            mass: m (kg).
            inertia: (Ixx, Iyy, Izz) (kg·m²).
            kf: thrust coefficient F_i = kf·Ω_i² (N/(rad/s)²).
            km: reaction-torque coefficient M_i = km·Ω_i² (N·m/(rad/s)²).
            max_speed: the motors' maximum speed Ω_max (rad/s): it sets ``thrust2weight`` = 4·kf·Ω_max² / (m·g).
            arm: centre-to-motor distance L (m).
            motor_positions: (4, 3) body-frame motor positions (m); default (±L/√2, ±L/√2, 0), the X layout in the
                Crazyflie's order 0 (+,−), 1 (−,−), 2 (−,+), 3 (+,+).
            min_speed: the motors' lowest commanded speed (rad/s), 0 by default (sets ``min_rpm``).
            kw: any other field (``gravity``, ``yaw_signs``, ``pwm_to_rpm``, ``prop_radius``, the aerodynamic and
                collision fields); those not given are the CF2X's, except ``pwm_to_rpm``, which defaults to the
                Crazyflie map scaled so that full PWM gives ``max_speed``.
        """
        names = {f.name for f in fields(cls)}
        derived = {"kf", "km", "thrust2weight", "mass", "inertia", "arm", "motor_positions", "min_rpm"}
        bad = sorted(set(kw) - (names - derived))
        if bad:
            raise ConfigError(f"QuadParams.from_si: unknown or derived field(s) {bad}; allowed: "
                              f"{sorted(names - derived)}")
        for name, v in (("mass", mass), ("kf", kf), ("km", km), ("max_speed", max_speed), ("arm", arm)):
            if isinstance(v, bool) or not isinstance(v, int | float | np.floating) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"QuadParams.from_si: {name}={v!r} must be a finite number > 0")
        base = cf2x()
        g = float(kw.get("gravity", base.gravity))  # type: ignore[arg-type]
        t2w = 4.0 * kf * max_speed**2 / (mass * g)
        if not t2w > 1:
            hover = math.sqrt(mass * g / (4.0 * kf))
            raise ConfigError(f"QuadParams.from_si: max_speed={max_speed!r} rad/s must exceed the hover speed "
                              f"√(m·g / 4kf) = {hover:.1f} rad/s (else the motors cannot carry the weight)")
        if motor_positions is None:
            c = arm / math.sqrt(2.0)
            motor_positions = np.array([[c, -c, 0.0], [-c, -c, 0.0], [-c, c, 0.0], [c, c, 0.0]])
        if "pwm_to_rpm" not in kw:
            scale = max_speed / RAD_S_PER_RPM / (CF_PWM_TO_RPM_SLOPE * PWM_FULL + CF_PWM_TO_RPM_OFFSET)
            kw["pwm_to_rpm"] = (CF_PWM_TO_RPM_SLOPE * scale, CF_PWM_TO_RPM_OFFSET * scale)
        rest = {f.name: getattr(base, f.name) for f in fields(cls) if f.name not in derived}
        return cls(mass=float(mass), inertia=tuple(float(v) for v in inertia), arm=float(arm),  # type: ignore[arg-type]
                   kf=kf * RAD_S_PER_RPM**2, km=km * RAD_S_PER_RPM**2, thrust2weight=t2w,
                   motor_positions=np.asarray(motor_positions, dtype=float), min_rpm=min_speed / RAD_S_PER_RPM,
                   **{**rest, **kw})

    @property
    def max_thrust(self) -> float:
        """Total thrust at MAX_RPM on all motors, 4·kf·MAX_RPM² (N)."""
        return 4.0 * self.kf * self.max_rpm**2

    @property
    def gnd_eff_h_clip(self) -> float:
        """Height below which the ground effect stops growing (m)."""
        return 0.25 * self.prop_radius * math.sqrt(
            15.0 * self.max_rpm**2 * self.kf * self.k_ge / self.max_thrust
        )

    @property
    def inertia_matrix(self) -> np.ndarray:
        """diag(Ixx, Iyy, Izz), shape (3, 3) (kg·m²)."""
        return np.diag(self.inertia)


def _float_attr(elem: ET.Element, name: str, what: str, path: Path) -> float:
    raw = elem.get(name)
    if raw is None:
        raise ConfigError(f"{path}: {what} has no attribute {name!r}; it is required")
    try:
        value = float(raw)
    except ValueError:
        raise ConfigError(f"{path}: {what} attribute {name!r}={raw!r} is not a number") from None
    if not math.isfinite(value):
        raise ConfigError(f"{path}: {what} attribute {name!r}={raw!r} must be finite")
    return value


def _xyz(raw: str, what: str, path: Path) -> list[float]:
    """The three numbers of an ``xyz="x y z"`` attribute; anything else raises ConfigError."""
    parts = raw.split()
    if len(parts) != 3:
        raise ConfigError(f"{path}: {what} xyz={raw!r} has {len(parts)} value(s); xyz needs 3 numbers 'x y z' (m)")
    try:
        xyz = [float(v) for v in parts]
    except ValueError:
        raise ConfigError(f"{path}: {what} xyz={raw!r} holds a non-number; xyz needs 3 numbers 'x y z' (m)") from None
    if not all(math.isfinite(v) for v in xyz):
        raise ConfigError(f"{path}: {what} xyz={raw!r} must hold 3 finite numbers 'x y z' (m)")
    return xyz


def load_params(path: str | Path = URDF_PATH) -> QuadParams:
    """Read a CF2X-style URDF into :class:`QuadParams`; a missing property raises ConfigError."""
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise ConfigError(f"cannot read URDF {path}: {exc}") from exc
    props = root.find("properties")
    if props is None:
        raise ConfigError(f"{path}: no <properties> element; it must hold {sorted(_PROPERTIES.values())}")
    values = {key: _float_attr(props, attr, "<properties>", path) for key, attr in _PROPERTIES.items()}

    base = root.find("link[@name='base_link']/inertial")
    if base is None:
        raise ConfigError(f"{path}: no base_link <inertial> element")
    mass_el, inertia_el = base.find("mass"), base.find("inertia")
    if mass_el is None or inertia_el is None:
        raise ConfigError(f"{path}: base_link <inertial> needs <mass> and <inertia>")
    mass = _float_attr(mass_el, "value", "base_link <mass>", path)
    inertia = tuple(_float_attr(inertia_el, k, "base_link <inertia>", path) for k in ("ixx", "iyy", "izz"))

    motors = np.zeros((4, 3))
    for i in range(4):
        origin = root.find(f"joint[@name='prop{i}_joint']/origin")
        if origin is None or origin.get("xyz") is None:
            raise ConfigError(f"{path}: joint 'prop{i}_joint' with an <origin xyz=...> is required")
        motors[i] = _xyz(origin.get("xyz"), f"joint 'prop{i}_joint' <origin>", path)
    motors.setflags(write=False)

    for key in ("mass", "kf", "km", "thrust2weight", "gravity", "arm", "prop_radius"):
        v = mass if key == "mass" else values[key]
        if v <= 0:
            raise ConfigError(f"{path}: {key}={v} must be > 0")
    if min(inertia) <= 0:
        raise ConfigError(f"{path}: inertia={inertia} must be > 0 on every axis")
    if values["thrust2weight"] <= 1:
        raise ConfigError(f"{path}: <properties> thrust2weight={values['thrust2weight']} must be > 1: at or below 1 "
                          "the maximum thrust cannot carry the weight (MAX_RPM ≤ HOVER_RPM)")
    try:
        return QuadParams(mass=mass, inertia=inertia, motor_positions=motors, **values)  # type: ignore[arg-type]
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


@lru_cache(maxsize=1)
def cf2x() -> QuadParams:
    """The project's Crazyflie 2.x parameters (cached)."""
    return load_params(URDF_PATH)
