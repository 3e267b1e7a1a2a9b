"""Controllers: PID baseline and MPPI (``quad_mppi`` builds MPPI for the quadcopter)."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Callable

    from quadmppi.control.mppi import MPPI


def __getattr__(name: str) -> Callable[..., MPPI]:
    # lazy, so that importing the PID controller does not import torch
    if name == "quad_mppi":
        from quadmppi.control.quad import quad_mppi

        return quad_mppi
    raise AttributeError(f"module 'quadmppi.control' has no attribute {name!r}")


__all__ = ["quad_mppi"]
