"""The SIMD instruction set of the result stages: AVX2 on every x86-64 machine, so numbers do not depend on the CPU.

NumPy, ATen (torch's kernels and the C++ that torch.compile generates), MKL and oneDNN each pick their kernels
for the CPU they run on, and an AVX-512 kernel rounds differently from an AVX2 one (a 16-lane sum is not an
8-lane sum; NumPy's AVX-512 ``sin``/``exp`` differ in the last bit). Measured: the datasets built on an AVX-512
machine had other hashes than the same code's on an AVX2 machine; with NumPy's AVX-512 kernels turned off
(:data:`PINS`) the explicit, PyBullet and realistic-random datasets' hashes equal the AVX2 machine's
(docs/decisions.md"SIMD kernels"). The stage runner (:func:`quadmppi.pipeline.runner.run_stage`) starts every notebook
kernel with :data:`PINS` set, unless a variable is already set in the environment (that value wins; the
numbers may then differ from the committed report's). Each variable must be set before its library loads, so
none can be set from inside a running kernel. A CPU without AVX2 runs older kernels and is not covered; on a CPU
other than x86-64 nothing is set.
"""

from __future__ import annotations

import platform
from collections.abc import Mapping

PINS: Mapping[str, str] = {
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
    "ATEN_CPU_CAPABILITY": "avx2",
    "MKL_ENABLE_INSTRUCTIONS": "AVX2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
}
"""Environment variables → values: NumPy's AVX-512 dispatch groups off (NumPy 2.4's names; a name the CPU
lacks is ignored), ATen and torch.compile at AVX2, MKL and oneDNN at most AVX2."""

X86_64: tuple[str, ...] = ("x86_64", "amd64")
"""``platform.machine()`` names (lower case) of the CPUs the pins are for."""


def pinned(environ: Mapping[str, str], machine: str | None = None) -> dict[str, str]:
    """``environ`` with every :data:`PINS` variable it does not set added (a set one keeps its value).

    ``machine`` (default ``platform.machine()``) other than x86-64: ``environ`` unchanged, since the pins name x86
    instruction sets (on an ARM CPU torch would warn of an invalid ``ATEN_CPU_CAPABILITY`` in every stage).
    """
    arch = platform.machine() if machine is None else machine
    if arch.lower() not in X86_64:
        return dict(environ)
    return {**PINS, **environ}


def in_use() -> dict[str, str]:
    """The SIMD level this process's NumPy and torch dispatch to (for the report's provenance).

    ``numpy``: the highest of NumPy's x86 dispatch groups it found and did not disable (``X86_V4`` is AVX-512,
    ``X86_V3`` AVX2), or 'unknown'; ``torch``: ATen's CPU capability ('AVX2', 'AVX512', 'DEFAULT', …).
    """
    import torch

    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:  # pragma: no cover - another NumPy layout
        features = {}
    groups = [g for g in ("X86_V4", "X86_V3", "X86_V2") if features.get(g)]
    return {"numpy": groups[0] if groups else "unknown", "torch": torch.backends.cpu.get_cpu_capability()}


def main(argv: list[str] | None = None) -> int:
    """``python -m quadmppi.core.isa COMMAND [ARG ...]``: run COMMAND with the pins (the Makefile's tune and lab)."""
    import os
    import sys

    args = sys.argv[1:] if argv is None else argv
    if not args:
        print("usage: python -m quadmppi.core.isa COMMAND [ARG ...]  (runs COMMAND with the SIMD pins set)",
              file=sys.stderr)
        return 2
    os.execvpe(args[0], args, pinned(os.environ))
    return 0  # pragma: no cover - execvpe does not return


if __name__ == "__main__":
    raise SystemExit(main())
