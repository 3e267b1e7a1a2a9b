"""The paper's MPPI cost, eq. (3): (x − x_d)ᵀ Q (x − x_d) + 10000·C per time step.

:class:`RolloutCost` is what :class:`~quadmppi.control.mppi.MPPI` asks of any cost;
:class:`TrackingCost` (settings in :class:`TrackingCostConfig`) is the paper's quadratic
tracking cost with the crash term, one implementation of it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import torch

from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.core.state import crash_flags
from quadmppi.core.validation import check_fields

Q_PRESETS: dict[str, tuple[float, ...]] = {
    "controlled": (125, 125, 1000, 50, 50, 50, 5, 5, 5, 0, 0, 0),
    "aggressive": (25, 25, 25, 0, 0, 0, 0, 0, 0, 0, 0, 0),
    # Ours: tight position weights, a little attitude and yaw, velocity damping and a small body-rate
    # weight (an unpenalised yaw spins up; see docs/decisions.md).
    "hand-tuned": (400, 400, 800, 20, 20, 20, 20, 20, 20, 0.5, 0.5, 0.5),
}
"""Diagonals of Q over the 12-vector [pos (m), rpy (rad), vel (m/s), body rates (rad/s)]."""
CRASH_COST = 10000.0
"""The paper's crash penalty per time step once a sample has crashed."""


def resolve_q(q: str | Sequence[float] | Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
    """A preset name or a 12-vector / 12×12 matrix → a validated PSD 12×12 matrix."""
    if isinstance(q, str):
        if q not in Q_PRESETS:
            raise ConfigError(f"q_preset={q!r} unknown; allowed: {tuple(Q_PRESETS)}")
        return np.diag(np.asarray(Q_PRESETS[q], dtype=float))
    arr = np.asarray(q, dtype=float)
    if arr.shape == (12,):
        arr = np.diag(arr)
    if arr.shape != (12, 12):
        raise ConfigError(f"Q has shape {arr.shape}; it must be 12×12 (or its 12-vector diagonal)")
    if not np.isfinite(arr).all() or not np.allclose(arr, arr.T):
        raise ConfigError("Q must be finite and symmetric")
    if np.linalg.eigvalsh(arr).min() < -1e-9:
        raise ConfigError(f"Q must be positive semi-definite; its smallest eigenvalue is "
                          f"{np.linalg.eigvalsh(arr).min():.3g}")
    return arr


def state_error(x: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """12-vector error (…, 12) of flat states (…, 13) against references (…, 12); angles wrapped."""
    rpy = rotations.quat_to_rpy(x[..., 3:7])
    return torch.cat(
        [x[..., 0:3] - ref[..., 0:3], rotations.wrap_angle(rpy - ref[..., 3:6]),
         x[..., 7:10] - ref[..., 6:9], x[..., 10:13] - ref[..., 9:12]], -1)


def quadratic_cost(err: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """eᵀQe (…,) for errors (…, 12); ``q`` is the diagonal (12,) or the full matrix (12, 12)."""
    if q.ndim == 1:
        return (err * err) @ q
    return ((err @ q) * err).sum(-1)


def crashed(x: torch.Tensor, collision_half_height: float) -> torch.Tensor:
    """Crash indicator C (…,) of flat states (…, 13).

    ``state.crash_flags``: on/under the ground, flipped, or non-finite.
    """
    return crash_flags(x[..., 2], x[..., 3], x[..., 4], torch.isfinite(x).all(-1), collision_half_height)


def soa_error(s: list, ref: list, need: list[bool]) -> list:
    """The 12 error components (angles wrapped) of a structure-of-arrays state ``s`` (13 tensors).

    The errors are against 12 reference tensors (broadcastable); entries not in ``need`` are None.
    """
    out: list = [None] * 12
    for i, j in ((0, 0), (1, 1), (2, 2), (6, 7), (7, 8), (8, 9), (9, 10), (10, 11), (11, 12)):
        if need[i]:
            out[i] = s[j] - ref[i]
    if any(need[3:6]):
        for i, a in enumerate(rotations.quat_to_rpy_parts(s[3], s[4], s[5], s[6])):
            if need[3 + i]:
                out[3 + i] = rotations.wrap_angle(a - ref[3 + i])
    return out


def soa_cost(s: list, ref: list, q_diag: torch.Tensor) -> torch.Tensor:
    """Σ_i Q_ii·e_i² for a diagonal Q given as a (12,) tensor.

    The diagonal is an input of the compiled MPPI step, so one graph serves every Q.
    """
    err = soa_error(s, ref, [True] * 12)
    total = q_diag[0] * err[0] * err[0]
    for i in range(1, 12):
        total = total + q_diag[i] * err[i] * err[i]
    return total


def soa_crashed(s: list, collision_half_height: float) -> torch.Tensor:
    """Crash indicator C of a structure-of-arrays state: ``state.crash_flags``.

    The finite check is done cheaply on the sum of the 13 components (NaN or inf in any makes it
    non-finite).
    """
    total = s[0]
    for c in s[1:]:
        total = total + c
    return crash_flags(s[2], s[3], s[4], torch.isfinite(total), collision_half_height)


# -- the cost MPPI rolls out -----------------------------------------------------------------------
@runtime_checkable
class RolloutCost(Protocol):
    """The cost protocol of :class:`~quadmppi.control.mppi.MPPI` (structure-of-arrays layout).

    MPPI keeps every rollout state as a list of ``n_x`` tensors of shape (E, K) (E episodes × K
    samples) and the reference of each horizon step as a list of ``n_ref`` tensors of shape (E, 1).
    Per horizon step t = 1…T it calls :meth:`step` on the state *after* the step and adds the
    returned step cost to the sample's total; after the last step it adds :meth:`terminal`. Both are
    traced by ``torch.compile`` when MPPI compiles (``step``) or run eagerly (``terminal``), so
    keep data-dependent Python control flow out of ``step``; tensors held as attributes (e.g. a
    weight vector) become inputs of the compiled graph, Python floats become constants of it.

    Optional attributes ``state_dim`` / ``ref_dim`` (ints): when present MPPI checks the width of
    the states and references given to ``command`` against them.
    """

    def step(self, s: list[torch.Tensor], ref: list[torch.Tensor], dead: torch.Tensor
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One horizon step.

        Args:
            s: the next state's components (each (E, K)).
            ref: this step's reference components (each broadcastable, (E, 1)).
            dead: the running boolean flags (E, K) (False at the start of every rollout; a cost
                without such a notion returns them unchanged).

        Returns:
            (step cost (E, K) — everything this step adds, e.g. the crash term —, the new flags
            (E, K), the terminal candidate (E, K): what :meth:`terminal` receives after the last
            step, e.g. the running cost of the final state).
        """
        ...

    def terminal(self, last: torch.Tensor, dead: torch.Tensor) -> torch.Tensor | None:
        """The terminal cost φ (E, K) from the last step's terminal candidate and the final flags.

        None: no terminal cost (nothing is added).
        """
        ...


@dataclass(frozen=True)
class TrackingCostConfig:
    """Settings of :class:`TrackingCost`, the paper's eq. (3)."""

    q: str | tuple[float, ...] | tuple[tuple[float, ...], ...] = "controlled"
    """Q preset name ('controlled', 'aggressive', 'hand-tuned'), a 12-vector diagonal or a 12×12 matrix."""
    crash_cost: float = CRASH_COST
    """Cost added at every step from a sample's first crash on (and once more in φ)."""
    terminal_weight: float = 1.0
    """Weight of the terminal cost φ(x_T) = q(x_T) + crash term (the paper: the running cost again);
    0: no terminal cost."""

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("crash_cost", "terminal_weight"):
            if getattr(self, name) < 0:
                raise ConfigError(f"TrackingCostConfig.{name}={getattr(self, name)!r} must be ≥ 0")
        if not isinstance(self.q, str):  # as hashable tuples of the shape given (validated below)
            arr = np.asarray(self.q, dtype=float)
            object.__setattr__(self, "q", tuple(arr.tolist()) if arr.ndim == 1 else tuple(map(tuple, arr.tolist())))
        resolve_q(self.q if isinstance(self.q, str) else list(self.q))


class TrackingCost:
    """The paper's eq. (3) as a :class:`RolloutCost`.

    Per step q(x) = (x − x_d)ᵀQ(x − x_d) + crash_cost·C, C = 1 from the sample's first crash (on/under the
    ground, flipped or non-finite) on; terminal cost φ = terminal_weight·(q(x_T) + crash_cost·C_T).

    A diagonal Q is kept as its (12,) diagonal tensor ``q_diag``, an *input* of MPPI's compiled
    step, so one compiled graph serves every Q preset; a full Q (``q_diag`` None) goes through the
    matrix form. ``collision_half_height`` (m; default: the CF2X's) is the height of the body's
    centre when it touches the ground.
    """

    state_dim = 13
    ref_dim = 12

    def __init__(self, q: str | Sequence[float] | Sequence[Sequence[float]] | np.ndarray = "controlled",
                 crash_cost: float = CRASH_COST, terminal_weight: float = 1.0,
                 collision_half_height: float | None = None, device: str | torch.device = "cpu",
                 dtype: torch.dtype = torch.float32) -> None:
        self.cfg = TrackingCostConfig(q, crash_cost, terminal_weight)
        if collision_half_height is None:
            from quadmppi.core.params import cf2x

            collision_half_height = 0.5 * cf2x().collision_height
        if isinstance(collision_half_height, bool) or not (isinstance(collision_half_height, int | float)
                                                          and np.isfinite(collision_half_height)):
            raise ConfigError(f"collision_half_height={collision_half_height!r} must be a finite number (m)")
        self.crash_cost = float(self.cfg.crash_cost)
        self.terminal_weight = float(self.cfg.terminal_weight)
        self.collision_half_height = float(collision_half_height)
        qm = resolve_q(self.cfg.q if isinstance(self.cfg.q, str) else list(self.cfg.q))
        self.q_full = torch.as_tensor(qm.copy(), dtype=dtype, device=device)
        self.q_diag = torch.as_tensor(np.diag(qm).copy(), dtype=dtype, device=device) \
            if np.allclose(qm, np.diag(np.diag(qm))) else None

    @classmethod
    def from_config(
        cls, cfg: TrackingCostConfig, **kw: float | str | torch.device | torch.dtype | None
    ) -> TrackingCost:
        """The cost of a :class:`TrackingCostConfig` (``kw``: collision_half_height, device, dtype)."""
        return cls(cfg.q, cfg.crash_cost, cfg.terminal_weight, **kw)

    def step(self, s: list, ref: list, dead: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(q(x) + crash term, crash flags so far, q(x)) of the next state ``s``."""
        if self.q_diag is not None:
            c = soa_cost(s, ref, self.q_diag)
        else:
            err = soa_error(s, ref, [True] * 12)
            c = quadratic_cost(torch.stack(err, -1), self.q_full)
        dead = dead | soa_crashed(s, self.collision_half_height)
        return c + self.crash_cost * dead.to(c.dtype), dead, c

    def terminal(self, last: torch.Tensor, dead: torch.Tensor) -> torch.Tensor | None:
        """terminal_weight·(q(x_T) + crash_cost·C_T); None when terminal_weight is 0."""
        if not self.terminal_weight:
            return None
        return self.terminal_weight * (last + self.crash_cost * dead.to(last.dtype))
