"""Executor benchmark: the evaluation's wall time serial vs forked processes vs Ray, and Ray's overhead per task.

``python -m quadmppi.bench executor [--episodes 4] [--seconds 2] [--K 256] [--T 16] [--noop 40]``
runs one fixed small workload (explicit physics: the PID and MPPI with the analytical model under the
controlled, aggressive and hand-tuned Q presets, ``--episodes`` episodes each, ``--seconds`` long) with

- ``serial`` with 2 threads (one process, 1 × 2 threads) and with 1 thread;
- ``processes``: 2 forked workers × 1 thread (what ``make report`` uses);
- ``ray`` on a local Ray with 2 CPUs: 2 workers × 1 thread (one CPU per task) and 1 worker × 2 threads
  (two CPUs per task);

(Ray's start and its workers' first task, which imports torch, are timed apart: ``ray_start_s``,
``ray_warmup_s``), checks that each parallel table equals the serial table of the same thread count bit for
bit, and times no-op tasks on the warm Ray: one at a time (round trip) and all submitted at once
(per-task cost at throughput). On a shared machine the numbers carry the other processes' load: give
``--note`` to record it. Writes ``--out`` (CSV) when given.
"""

from __future__ import annotations

import argparse
import os
import time

import pandas as pd
import torch

from quadmppi.control.mppi import MPPIConfig
from quadmppi.core.errors import ConfigError
from quadmppi.core.executor import ProcessExecutor, RayExecutor, SerialExecutor
from quadmppi.evaluation.runner import Setup, run_table
from quadmppi.models.analytical import AnalyticalModel
from quadmppi.models.base import DynamicsModel

SETUPS = [Setup("explicit", "none", "pid", "none")] + [
    Setup("explicit", "analytical", "mppi", q) for q in ("controlled", "aggressive", "hand-tuned")]
"""The fixed workload: four setups of very different cost (the PID is ~10× cheaper than an MPPI setup)."""


def _load(physics: str, name: str) -> DynamicsModel:
    return AnalyticalModel()


def _noop(x: int) -> int:
    return x


def _results(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=["ms_per_step"])


def bench_executor(n_episodes: int = 4, seconds: float = 2.0, K: int = 256, T: int = 16, n_noop: int = 40,
                   note: str = "") -> pd.DataFrame:
    """Rows: (mode, workers, threads, wall_s, identical_to_serial) and Ray's start, warm-up and per-task overhead."""
    for what, v in (("n_episodes", n_episodes), ("K", K), ("T", T), ("n_noop", n_noop)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ConfigError(f"{what}={v!r} must be an integer ≥ 1")
    if not seconds > 0:
        raise ConfigError(f"seconds={seconds!r} must be > 0 (the episodes' length)")
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # for the Ray workers (this process: set it before)
    cfg = MPPIConfig(K=K, T=T)
    kw = {"n_episodes": n_episodes, "mppi_cfg": cfg, "progress": False, "max_duration_s": seconds}
    flush = torch.tensor([1e-37]).mul_(0.01).item() == 0.0
    rows: list[dict] = []
    serial = {}
    for threads in (2, 1):
        torch.set_num_threads(threads)
        t0 = time.perf_counter()
        serial[threads], _ = run_table(SETUPS, _load, executor=SerialExecutor(), **kw)
        rows.append({"mode": "serial", "workers": 1, "threads": threads, "wall_s": time.perf_counter() - t0,
                     "identical_to_serial": True})
        print(f"serial     1 × {threads} threads: {rows[-1]['wall_s']:7.2f} s", flush=True)
    torch.set_num_threads(2)
    t0 = time.perf_counter()
    table, _ = run_table(SETUPS, _load, executor=ProcessExecutor(2, threads_per_task=1), **kw)
    wall = time.perf_counter() - t0
    same = _results(table).equals(_results(serial[1]))
    rows.append({"mode": "processes", "workers": 2, "threads": 1, "wall_s": wall, "identical_to_serial": same})
    print(f"processes  2 × 1 threads: {wall:7.2f} s  (bit-identical to serial with 1 thread: {same})", flush=True)
    t0 = time.perf_counter()
    ex = RayExecutor(num_cpus=2)
    try:
        ex.start()
        start_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        RayExecutor(cpus_per_task=1, threads_per_task=1).map(_noop, list(range(2)))  # both workers import torch
        warm_s = time.perf_counter() - t0
        print(f"ray start {start_s:.1f} s, first tasks (workers start, import torch) {warm_s:.1f} s", flush=True)
        for workers, threads in ((2, 1), (1, 2)):
            torch.set_num_threads(threads)  # the tasks take this thread count, as serial's run
            ray_ex = RayExecutor(cpus_per_task=threads)
            t0 = time.perf_counter()
            table, _ = run_table(SETUPS, _load, executor=ray_ex, **kw)
            wall = time.perf_counter() - t0
            same = _results(table).equals(_results(serial[threads]))
            rows.append({"mode": "ray", "workers": workers, "threads": threads, "wall_s": wall,
                         "identical_to_serial": same})
            print(f"ray        {workers} × {threads} threads: {wall:7.2f} s  (bit-identical to serial with "
                  f"{threads} thread{'s' if threads > 1 else ''}: {same})", flush=True)
        torch.set_num_threads(1)
        noop = RayExecutor(cpus_per_task=1)
        t0 = time.perf_counter()
        for i in range(n_noop):
            noop.map(_noop, [i])
        round_trip_ms = (time.perf_counter() - t0) / n_noop * 1e3
        t0 = time.perf_counter()
        noop.map(_noop, list(range(n_noop)))
        batch_ms = (time.perf_counter() - t0) / n_noop * 1e3
        print(f"ray overhead per no-op task: {round_trip_ms:.1f} ms one at a time, {batch_ms:.1f} ms each with "
              f"{n_noop} submitted together", flush=True)
    finally:
        ex.close()
        torch.set_num_threads(2)
        torch.set_flush_denormal(flush)
    df = pd.DataFrame(rows)
    df["ray_start_s"], df["ray_warmup_s"] = start_s, warm_s
    df["ray_task_round_trip_ms"], df["ray_task_batched_ms"] = round_trip_ms, batch_ms
    df["setups"], df["episodes"], df["seconds"], df["K"], df["T"] = len(SETUPS), n_episodes, seconds, K, T
    df["cores"] = len(os.sched_getaffinity(0))
    df["load_avg_1min"] = os.getloadavg()[0]
    df["note"] = note
    return df


def main(argv: list[str] | None = None) -> int:
    """Command line (``argv`` default: ``sys.argv[1:]``): run, print the table, write --out when given."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--K", type=int, default=256)
    ap.add_argument("--T", type=int, default=16)
    ap.add_argument("--noop", type=int, default=40, help="no-op tasks for the overhead")
    ap.add_argument("--note", default="", help="e.g. 'machine shared with other jobs'")
    ap.add_argument("--out", default=None, help="CSV to write")
    args, _ = ap.parse_known_args(argv)
    df = bench_executor(args.episodes, args.seconds, args.K, args.T, args.noop, args.note)
    print(df[["mode", "workers", "threads", "wall_s", "identical_to_serial"]].to_string(index=False))
    print(f"load average at the end: {df.load_avg_1min.iloc[0]:.2f} on {df.cores.iloc[0]} cores")
    if args.out:
        from pathlib import Path

        from quadmppi.core.io import atomic_write

        atomic_write(Path(args.out), lambda t: df.to_csv(t, index=False))
    return 0
