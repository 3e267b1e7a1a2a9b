"""The one place a user's device name ('cpu', 'cuda', 'cuda:N') becomes a ``torch.device``."""

from __future__ import annotations

import torch

from quadmppi.core.errors import ConfigError

__all__ = ["available_devices", "resolve_device"]

ALLOWED = "'cpu', 'cuda', 'cuda:N'"
"""The device names the project accepts, in words."""


def available_devices() -> list[str]:
    """The device names that work on this machine: 'cpu', and 'cuda', 'cuda:0', … where a GPU is present."""
    n = torch.cuda.device_count() if torch.cuda.is_available() else 0
    return ["cpu", *(["cuda"] if n else []), *(f"cuda:{i}" for i in range(n))]


def resolve_device(device: str | torch.device) -> torch.device:
    """``device`` as a ``torch.device``; ConfigError for an unknown name or a GPU that is not there.

    Accepts a ``torch.device`` or a string 'cpu', 'cuda' or 'cuda:N'. 'cuda' / 'cuda:N' need that CUDA
    device to be present (torch would otherwise accept the name and fail at the first tensor).
    """
    if isinstance(device, torch.device):
        dev = device
    elif isinstance(device, str):
        try:
            dev = torch.device(device)
        except RuntimeError:
            dev = None
    else:
        dev = None
    if dev is None or dev.type not in ("cpu", "cuda"):
        raise ConfigError(f"device={device!r} is unknown; allowed: {ALLOWED} (available here: {available_devices()})")
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"device={device!r} needs a GPU, but no CUDA device is available (torch "
                              f"{torch.__version__}, torch.cuda.is_available() is False); use device='cpu'")
        n = torch.cuda.device_count()
        if dev.index is not None and dev.index >= n:
            raise ConfigError(f"device={device!r}: this machine has {n} CUDA device(s); "
                              f"available: {available_devices()}")
    return dev
