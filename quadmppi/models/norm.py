"""Per-channel normalisation fitted on training data and stored with a network's weights."""

from __future__ import annotations

import torch
from torch import nn

from quadmppi.core.errors import ConfigError


class Affine(nn.Module):
    """y = (x − shift) / scale per channel; fitted on the training split, stored with the weights."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("shift", torch.zeros(dim))
        self.register_buffer("scale", torch.ones(dim))

    def fit(self, x: torch.Tensor, mode: str) -> Affine:
        """'minmax' maps the data range to [−1, 1]; 'standard' to zero mean, unit variance."""
        x = x.reshape(-1, x.shape[-1]).double()
        if mode == "minmax":
            lo, hi = x.min(0).values, x.max(0).values
            shift, scale = (hi + lo) / 2, (hi - lo) / 2
        elif mode == "standard":
            shift, scale = x.mean(0), x.std(0)
        else:
            raise ConfigError(f"normalisation mode={mode!r} unknown; allowed: ('minmax', 'standard')")
        self.shift.copy_(shift.float())
        self.scale.copy_(torch.clamp(scale, min=1e-6).float())
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised x: (x − shift) / scale."""
        return (x - self.shift) / self.scale

    def inverse(self, y: torch.Tensor) -> torch.Tensor:
        """De-normalised y: y · scale + shift."""
        return y * self.scale + self.shift
