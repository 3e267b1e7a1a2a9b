"""Controllers: PID baseline and MPPI.

``PIDTracker`` and ``MPPITracker`` (``control.tracker``) are the controllers a user flies in any loop
(``reset`` / ``command``); ``quad_mppi`` builds the bare MPPI optimiser for the quadcopter.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Callable

    from quadmppi.control.mppi import MPPI


def __getattr__(name: str) -> Callable[..., MPPI] | type:
    # lazy, so that importing the PID controller does not import torch
    if name == "quad_mppi":
        from quadmppi.control.quad import quad_mppi

        return quad_mppi
    if name in ("Controller", "MPPITracker", "PIDTracker", "make_controller"):
        from quadmppi.control import tracker

        return getattr(tracker, name)
    raise AttributeError(f"module 'quadmppi.control' has no attribute {name!r}")


__all__ = ["Controller", "MPPITracker", "PIDTracker", "make_controller", "quad_mppi"]
