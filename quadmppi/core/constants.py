"""Physical and unit-conversion facts, each defined once with its unit.

Vehicle parameters (mass, kf, km, …) are not here: they come from the URDF (``core/params.py``).
"""

from __future__ import annotations

import math

GRAVITY: float = 9.8
"""Gravitational acceleration g (m/s²). The URDF's ``gravity`` property holds the same value
(``cf2x().gravity``; a test checks they agree); this is the default where no QuadParams is at hand."""

RPM_TO_RAD_S: float = 2.0 * math.pi / 60.0
"""Motor speed conversion (rad/s per RPM)."""

PYBULLET_DEFAULT_DAMPING: float = 0.04
"""PyBullet's default linear and angular damping coefficient d of every body (1/s): each step it
applies a = −d·v·(1 + |v|) to v and ω (the aero oracle models the same law)."""

LOW_ALTITUDE_M: float = 0.35
"""Start heights below this are low-altitude tasks (m): the dataset stacks their formation layers
8 cm apart instead of 20 cm. It lies between the low-altitude task heights (5–30 cm) and the
normal ones (0.5–1.5 m) of ``tasks/families.py``."""
