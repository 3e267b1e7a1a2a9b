"""PyBullet backend: one rigid body per drone in a shared world, ``p.DIRECT``, ground plane.

Each physics step reads every base pose, computes the four prop thrusts (plus the switchable
aerodynamic extras) from that *current* pose, and applies their resultant at the centre of mass
and their moment about it in ``WORLD_FRAME``. This is the same wrench as four forces at the prop
positions, without the one-step lag of forces applied in a prop link's ``LINK_FRAME``
(docs/design.mdpitfall 1). Drones do not collide with one another, only with the ground.
"""

from __future__ import annotations

import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence

import numpy as np
import pybullet as p

from quadmppi.core import aero, rotations
from quadmppi.core.constants import PYBULLET_DEFAULT_DAMPING
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import URDF_PATH, QuadParams
from quadmppi.sim.base import Simulator
from quadmppi.sim.effects import EffectsSpec
from quadmppi.sim.effects_state import wind_force_body
from quadmppi.sim.explicit import motor_wrench
from quadmppi.sim.physics import AERO_EFFECTS


def params_urdf(params: QuadParams) -> str:
    """The packaged CF2X URDF with the numbers PyBullet reads replaced by those of ``params``.

    These are the base mass and principal inertia (the prop links are massless), the collision
    cylinder, the prop joints at ``params.motor_positions`` and the prop radius (visual only).
    """
    root = ET.parse(URDF_PATH).getroot()
    base = root.find("link[@name='base_link']")
    base.find("inertial/mass").set("value", repr(float(params.mass)))
    inertia = base.find("inertial/inertia")
    for key, v in zip(("ixx", "iyy", "izz"), params.inertia, strict=True):
        inertia.set(key, repr(float(v)))
    for key in ("ixy", "ixz", "iyz"):
        inertia.set(key, "0.0")
    cyl = base.find("collision/geometry/cylinder")
    cyl.set("radius", repr(float(params.collision_radius)))
    cyl.set("length", repr(float(params.collision_height)))
    for i, r in enumerate(params.motor_positions):
        root.find(f"joint[@name='prop{i}_joint']/origin").set("xyz", " ".join(repr(float(v)) for v in r))
        root.find(f"link[@name='prop{i}_link']/visual/geometry/cylinder").set("radius", repr(float(params.prop_radius)))
    return ET.tostring(root, encoding="unicode")


class PyBulletSim(Simulator):
    """N Crazyflies in one PyBullet world.

    Args:
        n_drones: number of drones N ≥ 1.
        params: quadcopter parameters (default: the project's CF2X); the body's mass, inertia, collision
            cylinder and prop positions are these (see :func:`params_urdf`), not the packaged URDF's.
        aero: aerodynamic extras to switch on, any of ``AERO_EFFECTS``.
        damping: PyBullet's linear and angular damping coefficient (1/s); PyBullet's default 0.04
            slows a 1 s free fall by ~13 %. 0 makes the backend agree with the explicit physics.
        effects: the realistic effects (``quadmppi.sim.effects``; off by default); with a parameter
            spread each drone's body has its own mass and inertia (:func:`params_urdf` of its params).
        seed: seeds the effects' draws and noise (see :class:`~quadmppi.sim.base.Simulator`).
    """

    def __init__(
        self,
        n_drones: int,
        params: QuadParams | None = None,
        aero: tuple[str, ...] | list[str] = (),
        damping: float = PYBULLET_DEFAULT_DAMPING,
        effects: EffectsSpec = None,
        seed: int = 0,
        drone_ids: Sequence[int] | None = None,
    ) -> None:
        super().__init__(n_drones, params, effects, seed, drone_ids)
        if not isinstance(aero, tuple | list):
            raise ConfigError(f"aero={aero!r} must be a tuple or list of effect names (e.g. ('drag',)), "
                              f"each one of {AERO_EFFECTS}")
        bad = [a for a in aero if a not in AERO_EFFECTS]
        if bad:
            raise ConfigError(f"aero effect(s) {bad} unknown; allowed: {AERO_EFFECTS}")
        if (isinstance(damping, bool) or not isinstance(damping, int | float | np.integer | np.floating)
                or not np.isfinite(damping) or damping < 0):
            raise ConfigError(f"damping={damping!r} must be a finite number ≥ 0 (1/s)")
        self.aero = tuple(aero)
        self.damping = float(damping)
        self._urdf_text = params_urdf(self.params)
        self._client = p.connect(p.DIRECT)
        self._ids: list[int] = []
        self._cached: np.ndarray | None = None  # the last _read() while nothing has moved the bodies since
        self._build_world()

    def _build_world(self) -> None:
        c = self._client
        self._cached = None
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -self.params.gravity, physicsClientId=c)
        p.setTimeStep(self.dt, physicsClientId=c)
        plane = p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c), physicsClientId=c)
        p.setCollisionFilterGroupMask(plane, -1, 1, 2, physicsClientId=c)
        self._plane = plane
        self._ids = []
        # The body is built from self.params (mass, inertia, collision cylinder, prop positions), not
        # from the packaged URDF's numbers: PyBullet only loads files, so write one for these params.
        texts = ([self._urdf_text] * self.n_drones if self._fx is None or not self._fx.spread
                 else [params_urdf(prm) for prm in self._fx.drone_params])
        files: dict[str, str] = {}
        try:
            for text in texts:
                if text not in files:
                    fd, files[text] = tempfile.mkstemp(suffix=".urdf", prefix="quadmppi-")
                    with os.fdopen(fd, "w") as f:
                        f.write(text)
            bodies = [p.loadURDF(files[text], [0, 0, 1 + i], flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
                      for i, text in enumerate(texts)]
        finally:
            for urdf in files.values():
                os.unlink(urdf)
        for body in bodies:
            for link in range(-1, p.getNumJoints(body, physicsClientId=c)):
                p.changeDynamics(body, link, linearDamping=self.damping, angularDamping=self.damping, physicsClientId=c)
                p.setCollisionFilterGroupMask(body, link, 2, 1, physicsClientId=c)
            self._ids.append(body)

    def _rebuild(self) -> None:
        # A fresh world per episode makes reruns bit-identical (no solver warm start carried over).
        self._build_world()

    def close(self) -> None:
        """Disconnect from PyBullet (safe to call more than once)."""
        if self._client is not None and p.isConnected(self._client):
            p.disconnect(self._client)
        self._client = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    # -- hooks ------------------------------------------------------------------------------
    def _set_state(self, x: np.ndarray, mask: np.ndarray | None = None) -> None:
        c = self._client
        self._cached = None
        for i, body in enumerate(self._ids):
            if mask is not None and not mask[i]:
                continue
            q = x[i, 3:7]
            p.resetBasePositionAndOrientation(body, x[i, 0:3].tolist(), q.tolist(), physicsClientId=c)
            w_world = rotations.rotate(q, x[i, 10:13])
            p.resetBaseVelocity(body, x[i, 7:10].tolist(), w_world.tolist(), physicsClientId=c)

    def _read(self) -> np.ndarray:
        """Flat [pos, quat, vel, ang_vel(world)] (N, 13) from PyBullet, a fresh array.

        Read once per state: a step's substep state (an inner loop's) and the next substep's wrench, or a control
        step's end state and the next one's first wrench, share one read (until a step or a reset moves the bodies).
        """
        if self._cached is None:
            c = self._client
            out = np.empty((self.n_drones, 13))
            for i, body in enumerate(self._ids):
                pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=c)
                lin, ang = p.getBaseVelocity(body, physicsClientId=c)
                out[i] = (*pos, *orn, *lin, *ang)
            self._cached = out
        return self._cached.copy()

    def _get_state(self) -> np.ndarray:
        x = self._read()
        x[:, 10:13] = rotations.rotate_inverse(x[:, 3:7], x[:, 10:13])
        return x

    def _physics_step(self, rpm: np.ndarray) -> None:
        c, prm = self._client, self.params
        x = self._read()
        pos, q, vel = x[:, 0:3], x[:, 3:7], x[:, 7:10]
        rot = rotations.quat_to_matrix(q)
        fx = self._fx
        spread = fx is not None and fx.spread
        thrust, tau = motor_wrench(prm, rpm, fx.kf, fx.km) if spread else motor_wrench(prm, rpm)
        force_body = np.zeros((self.n_drones, 3))
        force_body[:, 2] = thrust
        if "ground_effect" in self.aero:
            prop_z = pos[:, None, 2] + np.einsum("nj,ij->ni", rot[:, 2, :], prm.motor_positions)
            upright = rotations.upright_parts(q[:, 0], q[:, 1])
            extra = aero.ground_effect(prm, rpm, prop_z, upright.astype(float))
            if spread:
                extra = extra * fx.kf_factor[:, None]  # ΔF ∝ kf·ω²
            force_body[:, 2] += extra.sum(axis=1)
            r = prm.motor_positions
            tau = tau + np.stack([extra @ r[:, 1], -(extra @ r[:, 0]), np.zeros(self.n_drones)], axis=-1)
        if "drag" in self.aero:
            vel_body = np.einsum("nji,nj->ni", rot, vel)
            drag = aero.drag_body(prm, rpm, vel_body)
            force_body += drag * fx.drag_factor[:, None] if spread else drag
        if fx is not None and fx.has_wind:
            force_body += wind_force_body(prm, rpm, rot, fx.wind)  # + drag above = drag of the airspeed v − w
        force = np.einsum("nij,nj->ni", rot, force_body)
        if "downwash" in self.aero and self.n_drones > 1:
            force[:, 2] += aero.downwash_z(prm, pos)
        torque = np.einsum("nij,nj->ni", rot, tau)
        for i, body in enumerate(self._ids):
            if self._crashed[i]:
                continue
            p.applyExternalForce(body, -1, force[i].tolist(), pos[i].tolist(), p.WORLD_FRAME, physicsClientId=c)
            p.applyExternalTorque(body, -1, torque[i].tolist(), p.WORLD_FRAME, physicsClientId=c)
        p.stepSimulation(physicsClientId=c)
        self._cached = None

    def _detect_crash(self, x: np.ndarray) -> np.ndarray:
        crashed = super()._detect_crash(x)
        for i, body in enumerate(self._ids):
            if p.getContactPoints(body, self._plane, physicsClientId=self._client):
                crashed[i] = True
        return crashed
