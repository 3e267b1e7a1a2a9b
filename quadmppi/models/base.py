"""The one interface every dynamics model implements (torch, batched over any leading axes)."""

from __future__ import annotations

import torch
from torch import nn

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL

Components = list
"""A structure-of-arrays state: 13 tensors of shape (N,) in the order of the flat state."""


def check_inputs(x: torch.Tensor, rpm: torch.Tensor, width: int = 13) -> None:
    """Raise ConfigError for states (…, width) / RPM (…, 4) of the wrong shape or with NaN/inf."""
    if x.shape[-1] != width or rpm.shape[-1] != 4 or x.shape[:-1] != rpm.shape[:-1]:
        raise ConfigError(f"states {tuple(x.shape)} and rpm {tuple(rpm.shape)} must be (..., {width}) and (..., 4)")
    if not (torch.isfinite(x).all() and torch.isfinite(rpm).all()):
        raise ConfigError("states or rpm contain NaN or inf; every input to a dynamics model must be finite")


class DynamicsModel(nn.Module):
    """x_{t+1} = f(x_t, u_t) for one 48 Hz control step.

    States are flat (…, 13) = [pos (world, m), quat (x, y, z, w), vel (world, m/s),
    ang_vel (body, rad/s)]; controls are motor speeds (…, 4) in RPM. Leading axes are free.
    """

    name: str = "model"
    dt: float = DT_CTRL
    extra_dim: int = 0
    """Components the model's state holds after the 13 kinematic values (motor speeds, past commands, …);
    0: a Markov model. ``step`` / ``step_soa`` then take and return (…, 13 + extra_dim) states, and the
    extra part is carried by the model itself (``models.history``: from a log, and inside MPPI)."""

    rollout_block: int = 0
    """Rollout samples per block on CPU: MPPI rolls out a batch's episodes in blocks of about this many samples,
    each block's whole horizon before the next, so that a network's hidden activations stay in the cache
    (0: the whole batch at once; the numbers are the same either way, ``control.mppi.MPPI.rollout_costs``)."""

    observes: bool = False
    """Whether :meth:`observe` changes the carried state (an online estimate, ``models.estimate``)."""

    @property
    def state_dim(self) -> int:
        """Width of the state the model steps: 13 + ``extra_dim``."""
        return 13 + self.extra_dim

    def initial_extra(self, x: torch.Tensor) -> torch.Tensor:
        """The extra state (…, extra_dim) of a drone at rest in hover at kinematic states x (…, 13)."""
        return x.new_zeros((*x.shape[:-1], self.extra_dim))

    def held_extra(self, extra: Components, u: list[torch.Tensor]) -> Components:
        """The extra state (``extra_dim`` tensors) after the commands u (4 tensors) had been held for long.

        Motor speeds settled at u, every past command u (what the model's transient is measured from: see
        ``control.error_estimate.ReferencePlusTransient``); a component that does not depend on the commands keeps
        its value.
        """
        return list(extra)

    def observe(self, x: torch.Tensor, rpm: torch.Tensor, extra: torch.Tensor) -> torch.Tensor:
        """The carried extra state (…, extra_dim) after a *measured* step from x (…, state_dim) under rpm (…, 4).

        ``extra`` is the extra part of ``step(x, rpm)``; a model that estimates something from what it measures
        (``observes``) updates it here, once per real step, while its rollouts hold the estimate. The default:
        ``extra`` unchanged. Called by ``models.history.augmented_states`` (a log) and by MPPI (online) alike.
        """
        return extra

    def step(self, x: torch.Tensor, rpm: torch.Tensor) -> torch.Tensor:
        """Next state (…, 13); no input checks (the MPPI hot path)."""
        raise NotImplementedError

    def step_soa(self, s: Components, u: list[torch.Tensor]) -> Components:
        """Next state as 13 tensors (N,) from 13 state and 4 RPM tensors (N,) (MPPI's layout)."""
        return list(self.step(torch.stack(s, -1), torch.stack(u, -1)).unbind(-1))

    def for_drones(self, drones: list) -> DynamicsModel:
        """The model to fly the simulated drones ``drones`` with (``Simulator.drone_effects``, in batch order).

        Itself; a model of each drone (``models.history.DroneBatchOracle``) binds to them.
        """
        return self

    def for_inference(self) -> DynamicsModel:
        """The model MPPI rolls out: itself, or a faster frozen equivalent (learned models)."""
        return self

    def forward(self, x: torch.Tensor, rpm: torch.Tensor) -> torch.Tensor:
        """Next state (…, state_dim) after checking shapes and finiteness."""
        check_inputs(x, rpm, self.state_dim)
        return self.step(x, rpm)

    def accelerations(self, x: torch.Tensor, rpm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The paper's eq. (2) labels as this model predicts them.

        Returns:
            (v_{t+1} − v_t)/Δt (world, m/s²) and (ω_{t+1} − ω_t)/Δt (body, rad/s²).
        """
        nxt = self.forward(x, rpm)
        return (nxt[..., 7:10] - x[..., 7:10]) / self.dt, (nxt[..., 10:13] - x[..., 10:13]) / self.dt

    def rollout(self, x0: torch.Tensor, rpm_seq: torch.Tensor) -> torch.Tensor:
        """Open-loop states (…, T+1, state_dim) from x0 (…, state_dim) under RPM (…, T, 4)."""
        check_inputs(x0, rpm_seq[..., 0, :], self.state_dim)
        xs = [x0]
        for k in range(rpm_seq.shape[-2]):
            xs.append(self.step(xs[-1], rpm_seq[..., k, :]))
        return torch.stack(xs, dim=-2)
