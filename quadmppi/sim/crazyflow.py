"""crazyflow (learnsyslab's JAX/MuJoCo Crazyflie simulator, MIT) as a :class:`~quadmppi.sim.world.World`.

Its first-principles Crazyflie ("first_principles" dynamics, drone ``cf2x_L250``): rigid body with a thrust curve
F_i = k1·ω_i + k2·ω_i² and a torque curve in RPM, first-order-like rotor dynamics (spin-up
dω/dt = a1·(u − ω), spin-down d2·(u² − ω²); time constants ≈ 1/a1 = 136 ms and 1/(2·d2·ω) ≈ 106 ms at hover), linear
body-frame drag, propeller gyroscopics; commands are rotor speeds in RPM (``rotor_vel`` control), clipped to
the speeds of its per-motor thrust limits. Its states are ours: position, quaternion (x, y, z, w), world
velocity, body rates; its motor order and spin signs are the Crazyflie's, like ours (tested: hover and
single-motor torque signs, tests/test_crazyflow.py).

Needs the optional extra: ``pip install -e '.[crazyflow]'``. Nothing here is crazyflow's code: it is driven
through its public ``Sim`` API; the numbers below are its published parameters, checked against the installed
package by the tests.
"""

from __future__ import annotations

import math

import numpy as np

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, QuadParams
from quadmppi.core.state import STATE_DIM, DroneState

DRONE = "cf2x_L250"
"""crazyflow's drone whose parameters :data:`CRAZYFLOW_CF2X` reproduces."""
INTEGRATION_HZ = 960
"""crazyflow's integration rate here (Hz): four of its Euler steps per 240 Hz substep (its default rate is 500)."""

MASS = 0.0328
"""kg."""
INERTIA = (16.8e-6, 16.8e-6, 29.8e-6)
"""kg·m²."""
GRAVITY = 9.81
"""m/s²."""
ARM_TO_AXIS = 0.03253
"""crazyflow's L: each motor's distance from the body x and y axes (m); the arm is L·√2."""
THRUST_CURVE = (0.0, -5.382196214637237e-7, 2.4582929831265485e-10)
"""F_i = k0 + k1·ω + k2·ω² per motor (N, ω in RPM)."""
TORQUE_CURVE = (0.0, 1.410454111996297e-9, 1.4592584373980652e-12)
"""Reaction torque per motor c0 + c1·ω + c2·ω² (N·m, ω in RPM)."""
THRUST_LIMITS = (0.012817578393224994, 0.12)
"""Per-motor thrust limits (N) its rotor commands are clipped to."""
ROTOR_DYNAMICS = (7.355623702172756, 0.0, 0.0, 0.00024443862952110715)
"""Spin-up a1, a2 and spin-down d1, d2: dω/dt = a1·(u − ω) + a2·(u² − ω²) (or d1, d2 when u < ω)."""
DRAG = (-0.014953790232821078, -0.014953790232821078, -0.013900090000325344)
"""Body-frame linear drag diagonal (N per m/s)."""


def curve_rpm(force: float, curve: tuple[float, float, float] = THRUST_CURVE) -> float:
    """The rotor speed (RPM) at which a quadratic curve k0 + k1·ω + k2·ω² gives ``force``."""
    k0, k1, k2 = curve
    return (-k1 + math.sqrt(k1 * k1 - 4.0 * k2 * (k0 - force))) / (2.0 * k2)


def crazyflow_params() -> QuadParams:
    """Crazyflow's CF2X (``cf2x_L250``) in quadmppi's units: what our PID and analytical model are told.

    Our models' thrust is kf·ω²: kf (and km) are its curves' values at hover divided by ω_hover², exact at hover
    and ≈ 2 % off at the speed limits (its curve has a linear term); the speed limits are its thrust limits'.
    Its rotor dynamics and drag are what our analytical model does not know.
    """
    hover = curve_rpm(MASS * GRAVITY / 4.0)
    kf = (THRUST_CURVE[1] * hover + THRUST_CURVE[2] * hover**2) / hover**2  # N/RPM²
    km = (TORQUE_CURVE[1] * hover + TORQUE_CURVE[2] * hover**2) / hover**2  # N·m/RPM²
    rpm_si = (2.0 * math.pi / 60.0) ** 2
    top = curve_rpm(THRUST_LIMITS[1]) * 2.0 * math.pi / 60.0
    idle = curve_rpm(THRUST_LIMITS[0]) * 2.0 * math.pi / 60.0
    return QuadParams.from_si(MASS, INERTIA, kf / rpm_si, km / rpm_si, top, ARM_TO_AXIS * math.sqrt(2.0),
                              min_speed=idle, gravity=GRAVITY)


class CrazyflowWorld:
    """N crazyflow Crazyflies (one per crazyflow world), motor-level commands, integrated at :data:`INTEGRATION_HZ`."""

    integration_hz: float = float(INTEGRATION_HZ)

    def __init__(self, n_drones: int, seed: int = 0, control: str = "rotor_vel") -> None:
        try:
            import jax.numpy as jnp
            from crazyflow.sim import Sim
        except ImportError as exc:
            raise ConfigError(f"the crazyflow world needs crazyflow ({exc}); install: pip install -e '.[crazyflow]'"
                              ) from exc
        except RuntimeError as exc:  # scipy imported before quadmppi without SCIPY_ARRAY_API=1
            raise ConfigError("crazyflow needs scipy's array-API mode: import quadmppi before scipy, or set "
                              f"SCIPY_ARRAY_API=1 in the environment ({exc})") from exc
        if control not in ("rotor_vel", "state"):
            raise ConfigError(f"control={control!r} unknown; allowed: ('rotor_vel', 'state')")
        self._jnp = jnp
        self.n = int(n_drones)
        self.params = crazyflow_params()
        self.control = control
        self.sim = Sim(n_worlds=self.n, n_drones=1, drone=DRONE, dynamics="first_principles", control=control,
                       freq=INTEGRATION_HZ, state_freq=100, rng_key=int(seed))

    def set_state(self, x: np.ndarray, motor_rpm: np.ndarray | None) -> None:
        """Place the drones at flat states (N, 13); with ``motor_rpm`` its rotors spin at those speeds (RPM)."""
        jnp = self._jnp
        x = np.asarray(x, dtype=np.float32).reshape(self.n, 1, STATE_DIM)
        st = self.sim.data.states
        new = {"pos": x[..., 0:3], "quat": x[..., 3:7], "vel": x[..., 7:10], "ang_vel": x[..., 10:13]}
        if motor_rpm is not None:
            new["rotor_vel"] = np.asarray(motor_rpm, dtype=np.float32).reshape(self.n, 1, 4)
        self.sim.data = self.sim.data.replace(states=st.replace(**{k: jnp.asarray(v) for k, v in new.items()}))

    def get_state(self) -> np.ndarray:
        """Flat states (N, 13) (float64)."""
        s = self.sim.data.states
        return np.concatenate([np.asarray(a, dtype=np.float64)[:, 0] for a in (s.pos, s.quat, s.vel, s.ang_vel)],
                              axis=-1)

    @property
    def rotor_rpm(self) -> np.ndarray:
        """The rotors' speeds now (N, 4) (RPM): its motor state."""
        return np.asarray(self.sim.data.states.rotor_vel, dtype=np.float64)[:, 0]

    def step(self, rpm: np.ndarray, dt: float) -> None:
        """Command rotor speeds ``rpm`` (N, 4) (RPM) and integrate dt seconds (a whole number of its steps)."""
        n = round(dt * INTEGRATION_HZ)
        if n < 1 or abs(n - dt * INTEGRATION_HZ) > 1e-6:
            raise ConfigError(f"dt={dt!r} s is not a whole number of crazyflow steps (1/{INTEGRATION_HZ} s)")
        self.sim.rotor_vel_control(np.asarray(rpm, dtype=np.float32).reshape(self.n, 1, 4))
        self.sim.step(n)

    def close(self) -> None:
        """Close crazyflow's simulator."""
        self.sim.close()


def fly_own_controller(pos: np.ndarray, vel: np.ndarray, acc: np.ndarray, yaw: np.ndarray, seed: int = 0
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Crazyflie's own position controller in crazyflow (its Mellinger state controller at 100 Hz) on a reference.

    ``pos``, ``vel``, ``acc`` (S+1, E, 3) (m, m/s, m/s², world) and ``yaw`` (S+1, E) (rad) are the reference at the
    48 Hz control steps (``tasks.trajectories.stack_samples``). Each drone starts hovering at pos[0]; every step
    the controller gets that step's position, velocity, acceleration and yaw, as our controllers do. Returns the
    states (S+1, E, 13) at the control steps and the rotor speeds (S+1, E, 4) (RPM).
    """
    pos, vel, acc, yaw = (np.asarray(a, dtype=float) for a in (pos, vel, acc, yaw))
    if pos.ndim != 3 or pos.shape[-1] != 3 or vel.shape != pos.shape or acc.shape != pos.shape \
            or yaw.shape != pos.shape[:2]:
        raise ConfigError(f"pos/vel/acc {pos.shape}/{vel.shape}/{acc.shape} must be (S+1, E, 3) and yaw {yaw.shape} "
                          "(S+1, E)")
    E = pos.shape[1]
    world = CrazyflowWorld(E, seed, control="state")
    world.set_state(DroneState.hover(pos[0], yaw[0]).as_array(), np.full((E, 4), curve_rpm(MASS * GRAVITY / 4.0)))
    per_step = round(DT_CTRL * INTEGRATION_HZ)
    states, rotors = [world.get_state()], [world.rotor_rpm]
    for k in range(pos.shape[0] - 1):
        cmd = np.zeros((E, 1, 16), dtype=np.float32)
        cmd[:, 0, 0:3], cmd[:, 0, 3:6], cmd[:, 0, 6:9] = pos[k], vel[k], acc[k]
        cmd[:, 0, 11], cmd[:, 0, 12] = np.sin(0.5 * yaw[k]), np.cos(0.5 * yaw[k])  # yaw as a quaternion (x, y, z, w)
        world.sim.state_control(cmd)
        world.sim.step(per_step)
        states.append(world.get_state())
        rotors.append(world.rotor_rpm)
    world.close()
    return np.stack(states), np.stack(rotors)
