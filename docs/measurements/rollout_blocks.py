"""MPPI rollouts in blocks of episodes vs one batch: wall time of the same flights, and their errors' bits.

    MALLOC_MMAP_THRESHOLD_=4294967296 MALLOC_TRIM_THRESHOLD_=17179869184 MALLOC_TOP_PAD_=268435456 \
    OMP_WAIT_POLICY=PASSIVE .venv/bin/python docs/measurements/rollout_blocks.py PHYSICS MODEL \
    [--episodes 100] [--seconds 0.5] [--blocks 0,4096,8192] [--repeats 5] [--models models] [--data data]

Flies Table 1's first ``--episodes`` tasks of PHYSICS for ``--seconds`` with MODEL's compiled MPPI (notebook 03's
settings, one thread), once per block size (``rollout_block`` samples; 0: the whole batch) and round, the sizes
interleaved within a round so that a shared host's changing speed reaches them alike; prints each size's median
wall time, its runs, the hex of the summed position errors and |Δu| (equal bits: the same flights), and the
ratios against the first size. The environment variables are the Makefile's (``ENVVARS``).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from quadmppi.control.mppi import MPPIConfig
from quadmppi.evaluation.runner import _task_set, evaluate
from quadmppi.learning.checkpoints import get_model


def main() -> None:
    """Parse the arguments, fly every block size ``--repeats`` times, print the medians and ratios."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("physics")
    ap.add_argument("model")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seconds", type=float, default=0.5)
    ap.add_argument("--blocks", default="0,4096,8192")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--models", default="models")
    ap.add_argument("--data", default="data")
    a = ap.parse_args()
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    blocks = [int(b) for b in a.blocks.split(",")]
    cfg = MPPIConfig(K=512, T=16, sigma=0.0075, ess=20.0, nominal="feedforward", noise_rho=0.8, du_weight=6.0,
                     observer_gain=0.5, observer_slope=0.02, seed=12345)  # notebook 03's mppi_cfg
    trajs, _ = _task_set("eval", a.episodes, 12345, a.physics)
    model = get_model(a.physics, a.model, a.models, a.data)
    evaluate(a.physics, "mppi", trajs[:12], model=model, mppi_cfg=cfg, compile=True, progress=False,
             max_duration_s=0.3)  # compile (or load) the graph first
    walls: dict[int, list[float]] = {b: [] for b in blocks}
    bits: dict[int, tuple[str, str]] = {}
    for _ in range(a.repeats):
        for b in blocks:
            model.rollout_block = b
            t0 = time.perf_counter()
            ep = evaluate(a.physics, "mppi", trajs, model=model, mppi_cfg=cfg, compile=True, progress=False,
                          max_duration_s=a.seconds).episodes
            walls[b].append(time.perf_counter() - t0)
            bits[b] = (ep.pos_err.to_numpy().sum().hex(), ep.du_mean.to_numpy().sum().hex())
    med = {b: statistics.median(w) for b, w in walls.items()}
    for b in blocks:
        print(f"{a.physics} {a.model} block {b}: median {med[b]:.2f} s {[round(w, 1) for w in walls[b]]} "
              f"pos/du bits {bits[b]}")
    print("ratio against the first:", [round(med[blocks[0]] / med[b], 3) for b in blocks])


if __name__ == "__main__":
    main()
