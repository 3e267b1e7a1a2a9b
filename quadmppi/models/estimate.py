"""An online estimate of which drone of a randomised family is flying (``MLPConfig.estimate_drone``).

On ``realistic-random`` every drone draws its motor lag, latency, mass, inertia, kf and steady wind, and a network
that is not told which drone it flies predicts the family's average drone. :class:`DroneEstimator` (φ) maps one
control step's network inputs (the measured state, its history and the command) to a Gaussian over the drone's
draws :data:`DRAWS`; the model's state carries an information filter of φ's outputs, updated at every *measured*
step (``DynamicsModel.observe``: from a log by ``models.history.augmented_states``, online by MPPI) and held
constant within a rollout (the drone does not change while MPPI looks ahead):

    P ← λ·P + 1/σ²,   ĉ ← ĉ + (μ − ĉ) / (σ²·P),   λ = exp(−Δt / FORGET_S),

from the family's prior (mean, variance of the training drones' draws) at a start. The residual network gets ĉ and
log P as inputs, so it learns how far to trust the estimate. The shape of Kumar et al. 2021's adaptation module,
with an explicit estimate and a Bayesian fusion instead of a learned latent (docs/design.md).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from quadmppi.core.params import DT_CTRL
from quadmppi.models.norm import Affine

DRAWS = ("tau_m_s", "latency_substeps", "mass_factor", "ixx_factor", "izz_factor", "kf_factor", "wind_x", "wind_y")
"""The draws estimated, as ``sim.effects.describe`` names them: τ_m (s), latency (240 Hz substeps), mass, Ixx = Iyy,
Izz and kf factors (1 = nominal), steady wind x, y (world, m/s)."""
FORGET_S = 2.0
"""Forgetting time of the filter (s): evidence older than this counts e⁻¹ as much."""
HIDDEN = 64
"""Units in each of φ's two tanh layers."""


class DroneEstimator(nn.Module):
    """φ: a step's network inputs (…, n_in) → mean (…, 8) and variance (…, 8) of the drone's :data:`DRAWS`.

    Holds the family's prior (``prior_mean``, ``prior_logp`` = −log variance, per draw, in the draws' units) that a
    flight's estimate starts from; :meth:`fit_prior` sets it, training (``learning.training``) fits the rest.
    """

    def __init__(self, n_in: int) -> None:
        super().__init__()
        c = len(DRAWS)
        self.in_norm, self.out_norm = Affine(n_in), Affine(c)
        self.net = nn.Sequential(nn.Linear(n_in, HIDDEN), nn.Tanh(), nn.Linear(HIDDEN, HIDDEN), nn.Tanh(),
                                 nn.Linear(HIDDEN, 2 * c))
        self.register_buffer("prior_mean", torch.zeros(c))
        self.register_buffer("prior_logp", torch.zeros(c))
        self.decay = math.exp(-DT_CTRL / FORGET_S)
        """λ of one control step."""

    def fit_prior(self, draws: torch.Tensor) -> None:
        """The prior from the draws (D, 8) of the training drones: their mean and variance (floored at 1e-8)."""
        d = draws.double()
        self.prior_mean.copy_(d.mean(0).float())
        self.prior_logp.copy_(-torch.log(d.var(0).clamp(min=1e-8)).float())

    def _raw(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Standardised mean and log variance (…, 8) of the network's output."""
        out = self.net(self.in_norm(z))
        c = len(DRAWS)
        return out[..., :c], out[..., c:].clamp(-12.0, 6.0)

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(μ, σ²) (…, 8) in the draws' units."""
        mean, logvar = self._raw(z)
        s = self.out_norm.scale
        return self.out_norm.inverse(mean), torch.exp(logvar) * s * s

    def nll(self, z: torch.Tensor, draws: torch.Tensor) -> torch.Tensor:
        """Mean Gaussian negative log-likelihood of the true draws (…, 8), standardised (the prior's is 0.5)."""
        mean, logvar = self._raw(z)
        return 0.5 * (logvar + (self.out_norm(draws) - mean) ** 2 * torch.exp(-logvar)).mean()

    def update(self, c_hat: torch.Tensor, logp: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The filter's step: (ĉ, log P) (…, 8) after a measured step whose network inputs are z (…, n_in)."""
        mu, var = self(z)
        p = self.decay * torch.exp(logp) + 1.0 / var
        return c_hat + (mu - c_hat) / (var * p), torch.log(p)
