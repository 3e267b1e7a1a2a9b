"""Where one network row's time goes: torch's profiler over a short flight of Table 1's row, Inductor's kernels named.

    MALLOC_MMAP_THRESHOLD_=4294967296 MALLOC_TRIM_THRESHOLD_=17179869184 MALLOC_TOP_PAD_=268435456 \
    OMP_WAIT_POLICY=PASSIVE TORCHINDUCTOR_CACHE_DIR=<a fresh folder> .venv/bin/python -m quadmppi.core.isa \
    .venv/bin/python docs/measurements/row_profile.py PHYSICS MODEL [--models models] [--data data] [--seconds 0.25]

Flies PHYSICS's first 100 evaluation tasks with MODEL's compiled MPPI (notebook 03's settings, one thread, a worker's)
for ``--seconds`` after a short flight that compiles, under ``torch.profiler`` with Inductor's per-kernel records on
(``cpp.enable_kernel_profile``; a fresh compile cache, so that the kernels are compiled with them), and prints the
25 operations with the most self time.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import torch
import torch._inductor.config as inductor_config
from torch.profiler import ProfilerActivity, profile

from quadmppi.control.quad import OURS
from quadmppi.evaluation.runner import _task_set, evaluate
from quadmppi.learning.checkpoints import get_model


def main() -> None:
    """Compile, fly under the profiler, print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("physics")
    ap.add_argument("model")
    ap.add_argument("--models", default="models")
    ap.add_argument("--data", default="data")
    ap.add_argument("--seconds", type=float, default=0.25)
    a = ap.parse_args()
    inductor_config.cpp.enable_kernel_profile = True
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    cfg = replace(OURS, seed=12345)  # notebook 03's mppi_cfg
    trajs, _ = _task_set("eval", 100, 12345, a.physics)
    model = get_model(a.physics, a.model, a.models, a.data)
    evaluate(a.physics, "mppi", trajs[:12], model=model, mppi_cfg=cfg, compile=True, progress=False,
             max_duration_s=0.3)
    t0 = time.perf_counter()
    with profile(activities=[ProfilerActivity.CPU]) as p:
        evaluate(a.physics, "mppi", trajs, model=model, mppi_cfg=cfg, compile=True, progress=False,
                 max_duration_s=a.seconds)
    print(f"{a.physics} {a.model}: 100 episodes × {a.seconds} s, wall {time.perf_counter() - t0:.1f} s (profiled)")
    print(p.key_averages().table(sort_by="self_cpu_time_total", row_limit=25, max_name_column_width=70))


if __name__ == "__main__":
    main()
