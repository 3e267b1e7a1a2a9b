"""An ensemble of residual networks: one analytical step with the members' mean residual (the realistic-gap issue)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from quadmppi.core.errors import ConfigError
from quadmppi.models.learned import MLPResidual


class ResidualEnsemble(MLPResidual):
    """``mlp-residual`` networks trained alike (other seeds) that share one analytical base and history.

    The ensemble's residual accelerations (…, 6) are the mean of its members' (the members' spread is
    their standard deviation, :meth:`spread`); everything else — features, the carried past commands,
    the integration inside the analytical substeps — is the members' own, so a one-member ensemble
    steps exactly like its member, and MPPI rolls it out like any residual model (``step_soa``).
    """

    def __init__(self, members: Sequence[MLPResidual]) -> None:
        members = list(members)
        if not members:
            raise ConfigError("ResidualEnsemble needs at least one member; got none")
        for i, m in enumerate(members):
            if not isinstance(m, MLPResidual) or isinstance(m, ResidualEnsemble):
                raise ConfigError(f"ResidualEnsemble member {i} is a {type(m).__name__}; allowed: MLPResidual")
            mine, first = ((c.history, c.state_history, c.substeps, c.motor_taus) for c in (m.cfg, members[0].cfg))
            if mine != first:
                raise ConfigError(f"ResidualEnsemble member {i} has history, state_history, substeps, "
                                  f"motor_taus={mine}; member 0 has {first} (the members must carry the same state)")
            if m.params != members[0].params:
                raise ConfigError(f"ResidualEnsemble member {i} has other QuadParams than member 0 (one "
                                  "analytical base for all)")
        super().__init__(members[0].cfg, members[0].params)
        del self.net, self.in_norm, self.out_norm  # the members hold the networks
        self.members = nn.ModuleList(members)
        self.name = f"mlp-residual×{len(members)}"
        self.frozen = all(getattr(m, "frozen", False) for m in members)

    def _outputs(self, x: torch.Tensor, rpm: torch.Tensor) -> torch.Tensor:
        return torch.stack([m.predict(x, rpm) for m in self.members])

    def predict(self, x: torch.Tensor, rpm: torch.Tensor) -> torch.Tensor:
        """The members' mean residual accelerations (…, 6)."""
        return self._outputs(x, rpm).mean(0)

    def spread(self, x: torch.Tensor, rpm: torch.Tensor) -> torch.Tensor:
        """The members' standard deviation of the residual accelerations (…, 6) (0 for one member)."""
        return self._outputs(x, rpm).std(0, correction=0)

    def predict_soa(self, f: list[torch.Tensor]) -> list[torch.Tensor]:
        """The mean over the members of their outputs (6 tensors) for the feature components ``f``."""
        outs = [m.predict_soa(f) for m in self.members]
        inv = 1.0 / len(outs)
        return [sum(parts[1:], parts[0]) * inv for parts in zip(*outs, strict=True)]

    def for_inference(self) -> ResidualEnsemble:
        """The ensemble of the members' frozen copies (``LearnedModel.for_inference``)."""
        if self.frozen:
            return self
        return ResidualEnsemble([m.for_inference() for m in self.members]).eval().requires_grad_(False)

    def fit_normalisers(self, x: torch.Tensor, rpm: torch.Tensor, x_next: torch.Tensor,
                        x_in: torch.Tensor | None = None) -> None:
        """Refused: train the members one by one, then ensemble them."""
        raise ConfigError("a ResidualEnsemble is not trained as a whole; train its members and ensemble them")
