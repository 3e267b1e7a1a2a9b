"""The inference form of a trained network: batch norm and normalisers folded into its linear layers.

:func:`fold_mlp` turns out_norm⁻¹ ∘ net ∘ in_norm into Linear → tanh layers only (:class:`FoldedMLP`), the same
function to float32 rounding and several times faster on CPU; ``LearnedModel.for_inference`` uses it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import nn

from quadmppi.core.errors import ConfigError

if TYPE_CHECKING:
    from quadmppi.models.norm import Affine


class IdentityNorm(nn.Module):
    """The normaliser of a folded model: y = x both ways (its factors live in the folded layers)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Returns x unchanged."""
        return x

    def inverse(self, y: torch.Tensor) -> torch.Tensor:
        """Returns y unchanged."""
        return y


class FoldedMLP(nn.Module):
    """Linear → tanh layers from (W (out, in), b (out,)) pairs; the inference form of a trained net.

    On CPU under ``torch.compile`` tanh is computed as sign(x)·(1 − e)/(1 + e) with e = exp(−2|x|)
    (within 1e-7 of tanh), which Inductor vectorises about 3× faster than its own tanh.
    """

    def __init__(self, layers: list[tuple[torch.Tensor, torch.Tensor]]) -> None:
        super().__init__()
        self.n = len(layers)
        for i, (W, b) in enumerate(layers):
            self.register_buffer(f"w{i}", W.T.contiguous())
            self.register_buffer(f"b{i}", b.contiguous())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The network output (B, n_out) for inputs x (B, n_in)."""
        fused = x.device.type == "cpu" and torch.compiler.is_compiling()
        for i in range(self.n):
            w, b = getattr(self, f"w{i}"), getattr(self, f"b{i}")
            x = torch.addmm(b, x, w)
            if i < self.n - 1:
                x = _tanh(x, fused)
        return x

    def forward_fm(self, x: torch.Tensor) -> torch.Tensor:
        """The network output (n_out, B) for feature-major inputs x (n_in, B) (MPPI's layout).

        W·x products without a bias (a bias-initialised product copies the bias into every column
        first); the bias is applied in the element-wise pass that also applies tanh, which
        ``torch.compile`` fuses into one kernel. It is subtracted as −b (exactly x + b): Inductor turns
        ``mm + b`` back into a bias-initialised product on CPU. The same function as ``forward`` to
        float32 rounding.
        """
        fused = x.device.type == "cpu" and torch.compiler.is_compiling()
        for i in range(self.n):
            w, b = getattr(self, f"w{i}"), getattr(self, f"b{i}")
            x = torch.mm(w.T, x) - (-b)[:, None]
            if i < self.n - 1:
                x = _tanh(x, fused)
        return x


def _tanh(x: torch.Tensor, fused: bool) -> torch.Tensor:
    """tanh; with ``fused`` as sign(x)·(1 − e)/(1 + e), e = exp(−2|x|) (vectorised by Inductor on CPU)."""
    if not fused:
        return torch.tanh(x)
    e = torch.exp(-2.0 * x.abs())
    return torch.sign(x) * (1.0 - e) / (1.0 + e)


@torch.no_grad()
def fold_mlp(net: nn.Sequential, in_norm: Affine, out_norm: Affine) -> FoldedMLP:
    """The same function as out_norm⁻¹ ∘ net ∘ in_norm (net in eval mode) as Linear → tanh layers only.

    Each batch norm's running statistics and affine factors go into the linear layer before it, the
    input normalisation into the first layer and the output de-normalisation into the last. Weights
    below 1e-30 in magnitude become 0: float32 subnormals (left by units that died in training) slow
    CPU matrix products by an order of magnitude.
    """
    layers: list[list[torch.Tensor]] = []  # [W (out, in), b (out,)] per Linear
    for mod in net:
        if isinstance(mod, nn.Linear):
            layers.append([mod.weight.detach().double().clone(), mod.bias.detach().double().clone()])
        elif isinstance(mod, nn.BatchNorm1d):
            g = mod.weight.double() / torch.sqrt(mod.running_var.double() + mod.eps)
            W, b = layers[-1]
            layers[-1] = [W * g[:, None], (b - mod.running_mean.double()) * g + mod.bias.double()]
        elif not isinstance(mod, nn.Tanh):
            raise ConfigError(f"cannot fold a {type(mod).__name__} layer; only Linear, BatchNorm1d, Tanh")
    W, b = layers[0]
    shift, scale = in_norm.shift.double(), in_norm.scale.double()
    layers[0] = [W / scale, b - (W / scale) @ shift]
    W, b = layers[-1]
    layers[-1] = [W * out_norm.scale.double()[:, None], b * out_norm.scale.double() + out_norm.shift.double()]

    def clean(t: torch.Tensor) -> torch.Tensor:
        return torch.where(t.abs() < 1e-30, 0.0, t).float().to(net[0].weight.device)

    return FoldedMLP([(clean(W), clean(b)) for W, b in layers]).eval()
