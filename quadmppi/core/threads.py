"""How many CPU threads torch uses: a fixed count for results, the available cores for speed.

The number of intra-op threads changes how torch's CPU kernels split their reductions, so it changes
results in the last bits — and a trained network far more (measured: 3 epochs of the mlp-paper net
with 1 vs 2 threads differ by up to 1e-3 in a weight). Stages whose numbers are reported (training,
evaluation) therefore use :data:`RESULT_THREADS` threads on every machine, however many cores it has:
the numbers are then the same on any machine. ``QUADMPPI_THREADS`` overrides it (results may then
differ in the last digits from the committed report). Speed-only work (benchmarks) uses the cores this
process may run on (``os.sched_getaffinity``).

A thread count above the free cores is harmless only when idle OpenMP workers sleep: a spinning
worker on a core that another process holds made a stage ~40× slower, so the Makefile exports
``OMP_WAIT_POLICY=PASSIVE``. That variable must be set before torch is imported (OpenMP reads it
once), so it cannot be set from here.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

from quadmppi.core.errors import ConfigError

ENV_VAR = "QUADMPPI_THREADS"
"""The environment variable that sets the thread count (an integer ≥ 1)."""
RESULT_THREADS = 2
"""Threads of every result-deciding stage unless ``QUADMPPI_THREADS`` is set (the reference machine's
two cores: the committed report was built with it)."""


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity; ``os.cpu_count()`` where that is unknown)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def thread_count(environ: Mapping[str, str] | None = None, reproducible: bool = True) -> int:
    """The thread count to use.

    ``QUADMPPI_THREADS`` if set (an integer ≥ 1, else ConfigError naming it); else
    :data:`RESULT_THREADS` when ``reproducible`` (results), or the available cores (speed only).
    """
    env = os.environ if environ is None else environ
    raw = env.get(ENV_VAR, "").strip()
    if not raw:
        return RESULT_THREADS if reproducible else available_cores()
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if n < 1:
        raise ConfigError(f"{ENV_VAR}={raw!r} is not allowed; it must be an integer ≥ 1 "
                          f"(or unset: {RESULT_THREADS} for results, the available cores for benchmarks)")
    return n


def configure_threads(environ: Mapping[str, str] | None = None, reproducible: bool = True) -> int:
    """Set torch's intra-op threads to :func:`thread_count` and return that number."""
    import torch

    n = thread_count(environ, reproducible)
    torch.set_num_threads(n)
    return n
