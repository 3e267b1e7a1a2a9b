"""MPPI benchmark: quadmppi's MPPI vs pytorch_mppi (``MPPI``, ``MPPI_Batched``), same dynamics and cost.

``python -m quadmppi.bench mppi [--quick] [--device cuda]`` prints ms per control step, ms per
episode, the ratio peer/ours — against the *faster* of pytorch_mppi eager and pytorch_mppi compiled with
its own ``MPPI.compile()`` (``peer_over_ours``; which one in ``faster_peer``) — and the fraction of the
20.8 ms real-time budget at 48 Hz, and writes
``results/bench_mppi.csv``. Both run float32 under ``torch.inference_mode()`` with
the threads of ``configure_threads(reproducible=False)`` (the available cores, or ``QUADMPPI_THREADS``;
recorded in the ``threads`` column); each figure is the median of ``repeats`` calls after warm-up, and the
implementations of a row are timed side by side, one call of each per round, so that a shared machine's
changing speed reaches all of them alike (their ratio is what the row measures). Our compiled MPPI for one
episode on CPU fuses up to 10 horizon steps per compiled call (:func:`ours_chunk`; ``chunk`` column). The
peer gets our model's ``step`` on (K, 13) states as its dynamics and our eq. (3) cost as its running
cost (crash term included) plus the same terminal cost φ = TERMINAL_WEIGHT·q(x_T), added at the last
horizon step through pytorch_mppi's step-dependent cost (``MPPI_Batched`` 0.9.1 has no
``terminal_state_cost``; a per-step factor 1, …, 1, 1 + TERMINAL_WEIGHT indexed by t, so that its
compiled form needs no Python branch), for ``MPPI`` (E = 1) and ``MPPI_Batched`` (E > 1) alike, eager
(``pytorch_mppi``) and compiled (``pytorch_mppi-compiled``) — the same cost in every row and the same
work per sample.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from quadmppi.control.cost import CRASH_COST, Q_PRESETS, crashed, quadratic_cost, state_error
from quadmppi.control.mppi import MPPIConfig
from quadmppi.control.quad import quad_mppi
from quadmppi.core.io import atomic_write
from quadmppi.core.params import DT_CTRL, cf2x
from quadmppi.core.threads import configure_threads
from quadmppi.models import AnalyticalModel, DynamicsModel
from quadmppi.models.learned import LearnedModel, MLPConfig, build_learned

BUDGET_MS = 1000 * DT_CTRL
MLP_FLOP_PER_SAMPLE_STEP = 2 * (16 * 64 + 64 * 64 + 64 * 6)
PEERS = ("pytorch_mppi", "pytorch_mppi-compiled")
"""pytorch_mppi run eagerly and with its own ``MPPI.compile()``; ratios are taken against the faster one."""
GRIDS: dict[str, tuple[tuple[tuple[int, int], ...], tuple[int, ...], str, int]] = {
    "cuda": (tuple((k, t) for t in (30, 50) for k in (1024, 4096, 16384, 65536)), (1, 100),
             "K 1k/4k/16k/65k × T 30/50, E 1 and 100 (the GPU benchmark, `make bench-cuda`)", 1 << 22),
}
"""Named grids of ``--grid``: (K×T pairs, episode counts, description, E·K above which the eager rows are skipped)."""
Q_PRESET = "controlled"
"""The Q of both controllers' cost."""
TERMINAL_WEIGHT = 1.0
"""Weight of both controllers' terminal cost φ = TERMINAL_WEIGHT·q(x_T) (q with its crash term)."""


def make_model(name: str, device: str | torch.device) -> AnalyticalModel | LearnedModel:
    """The benchmarked model on ``device``: 'analytical', or an untrained 'mlp-paper' (any other name) in eval mode."""
    if name == "analytical":
        return AnalyticalModel(device=device)
    m = build_learned("mlp-paper", MLPConfig.default("mlp-paper"))
    return m.eval().to(device)


def _inference(fn: Callable[[], object]) -> object:
    with torch.inference_mode():
        return fn()


def _time_side_by_side(calls: dict[str, Callable[[], object]], repeats: int, warmup: int = 3,
                       budget_s: float = 120.0, device: torch.device | None = None) -> dict[str, tuple[float, int]]:
    """Median ms and count of each call, timed in interleaved rounds (each round calls each one once, in turn).

    Stops after ``repeats`` rounds, or after ``budget_s`` once 5 rounds are done. On CUDA each call waits
    for the GPU inside its timing.
    """
    sync = device is not None and device.type == "cuda"
    for fn in calls.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {k: [] for k in calls}
    t_end = time.perf_counter() + budget_s
    for r in range(repeats):
        for k, fn in calls.items():
            t0 = time.perf_counter()
            fn()
            if sync:
                torch.cuda.synchronize(device)
            times[k].append(time.perf_counter() - t0)
        if time.perf_counter() > t_end and r + 1 >= 5:
            break
    return {k: (1000 * statistics.median(v), len(v)) for k, v in times.items()}


LATENCY_CHUNK = 10
"""Horizon steps per compiled call of our CPU MPPI for a single episode (E = 1) in the benchmark."""


def ours_chunk(device: torch.device, T: int, E: int, chunk: int | None) -> int | None:
    """The horizon steps per compiled call the benchmark gives our compiled MPPI (None: the library's default).

    ``chunk`` given: that. Otherwise on CPU with E = 1 (one drone's controller, where the per-call
    overhead of a compiled call, ≈ 0.1 ms, is a third of a 1024-sample step) the largest divisor of T
    up to :data:`LATENCY_CHUNK`, so that the rollout is a few calls of one graph; its longer compile shows in
    ``first_call_s``. Batches (E > 1) and CUDA keep the library's default (``control.mppi.compile_options``).
    """
    if chunk is not None:
        return chunk
    if device.type != "cpu" or E != 1:
        return None
    return max(c for c in range(1, min(T, LATENCY_CHUNK) + 1) if T % c == 0)


def matmul_gflops(device: str | torch.device, n: int = 1024) -> float:
    """The machine's float32 matrix-product rate (GFLOP/s): the median time of an n×n ``torch.mm`` on ``device``."""
    a = torch.randn(n, n, device=device)
    b = torch.randn(n, n, device=device)
    ms, _ = _time_side_by_side({"mm": lambda: torch.mm(a, b)}, 20, device=torch.device(device))["mm"]
    return 2 * n**3 / (ms / 1000) / 1e9


def bench(models: tuple[str, ...] = ("analytical", "mlp-paper"),
          kt: tuple[tuple[int, int], ...] = ((1024, 30), (4096, 50)),
          episodes: tuple[int, ...] = (1, 8, 32, 100),
          repeats: int = 20, device: str = "cpu", compile_ours: bool = True, out: str | Path | None = None,
          max_samples: int = 1 << 17, peers: tuple[str, ...] = PEERS, chunk: int | None = None) -> pd.DataFrame:
    """Run the grid (skipping the eager rows where E·K > ``max_samples``).

    ``peers``: which of :data:`PEERS` to time (default both: every ratio is against the faster one).
    ``chunk``: horizon steps per compiled call of our compiled MPPI (default :func:`ours_chunk`).
    The implementations of one grid row are timed side by side in interleaved rounds.
    """
    from quadmppi.core.errors import ConfigError

    if not peers or any(x not in PEERS for x in peers):
        raise ConfigError(f"peers={peers!r} must be a non-empty subset of {PEERS}")
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1):
        raise ConfigError(f"chunk={chunk!r} must be None or an integer ≥ 1 (horizon steps per compiled call)")
    threads = configure_threads(reproducible=False)
    torch.set_flush_denormal(True)
    dev = torch.device(device)
    p = cf2x()
    ref12 = torch.tensor([0, 0, 1.0] + [0.0] * 9, device=dev)
    rows = []
    gpu = torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu"
    for mname in models:
        model = make_model(mname, dev).for_inference()  # the peer rolls out the same folded network
        for K, T in kt:
            for E in episodes:
                x0 = torch.zeros(E, 13, device=dev)
                x0[:, 2], x0[:, 6] = 1.0, 1.0
                ref = ref12.expand(E, T, 12).contiguous()
                cfg = MPPIConfig(K=K, T=T, ess=None, lam=1.0, sigma=0.05)
                big = E * K > max_samples
                calls: dict[str, Callable[[], object]] = {}  # impl → one control step, timed side by side below
                firsts: dict[str, float] = {}
                chunks: dict[str, int] = {}  # horizon steps per compiled call of our compiled row
                impls = {"quadmppi": False} | ({"quadmppi-compiled": True} if compile_ours else {})
                for impl, comp in impls.items():
                    step_chunk = ours_chunk(dev, T, E, chunk) if comp else None
                    ctrl = quad_mppi(model, cfg, q=Q_PRESET, params=p, crash_cost=CRASH_COST,
                                     terminal_weight=TERMINAL_WEIGHT, n_episodes=E, device=dev, compile=comp,
                                     chunk=step_chunk)
                    t0 = time.perf_counter()
                    ctrl.command(x0, ref)
                    firsts[impl] = time.perf_counter() - t0
                    if big and not comp:
                        rows.append(_row(impl, mname, K, T, E, gpu, float("nan"), 0, firsts[impl], "skipped: too slow"))
                        continue
                    calls[impl] = lambda c=ctrl, x0=x0, ref=ref: c.command(x0, ref)
                    if comp:
                        chunks[impl] = ctrl.chunk
                for impl in peers:
                    if big:
                        rows.append(_row(impl, mname, K, T, E, gpu, float("nan"), 0, 0.0, "skipped: too slow"))
                        continue
                    with torch.inference_mode():
                        peer = peer_mppi(model, K, T, E, dev, compiled=impl == "pytorch_mppi-compiled")
                        t0 = time.perf_counter()
                        peer(x0)
                        firsts[impl] = time.perf_counter() - t0
                    calls[impl] = lambda peer=peer, x0=x0: _inference(lambda: peer(x0))
                # every implementation of this row is timed in the same rounds, so that a change of the
                # machine's speed during the row (a shared VM's) reaches all of them alike
                timed = _time_side_by_side(calls, repeats, device=dev)
                for impl, (ms, n) in timed.items():
                    rows.append(_row(impl, mname, K, T, E, gpu, ms, n, firsts[impl], chunk=chunks.get(impl)))
                    print(_fmt(rows[-1]), flush=True)
    df = pd.DataFrame(rows)
    best = faster_peer(df)
    ours = [impl not in PEERS for impl in df.impl]
    keys = list(zip(df.model, df.K, df["T"], df.episodes, strict=True))
    df["peer_over_ours"] = [best[k][1] / ms if o and k in best else np.nan
                            for k, ms, o in zip(keys, df.ms_per_step, ours, strict=True)]
    df["faster_peer"] = [best[k][0] if o and k in best else "" for k, o in zip(keys, ours, strict=True)]
    mlp = df.model == "mlp-paper"
    flop = df["K"] * df["T"] * df["episodes"] * MLP_FLOP_PER_SAMPLE_STEP
    df["mlp_gflops"] = np.where(mlp, flop / (df.ms_per_step / 1e3) / 1e9, np.nan)
    df["machine_matmul_gflops"] = matmul_gflops(dev)
    df["threads"] = threads
    if out is not None:
        atomic_write(Path(out), lambda t: df.to_csv(t, index=False))
    return df


def peer_mppi(model: DynamicsModel, K: int, T: int, E: int, device: str | torch.device, compiled: bool
              ) -> Callable[[torch.Tensor], torch.Tensor]:
    """pytorch_mppi 0.9.1 as the benchmark times it: its command for start states x0 (E, 13), hovering at 1 m.

    ``MPPI`` for E = 1, ``MPPI_Batched`` for E > 1; our model's ``step`` as its dynamics, our eq. (3) cost with
    the crash term as its running cost and φ = TERMINAL_WEIGHT·q(x_T) through its step-dependent cost (a per-step
    factor indexed by t: no Python branch, so its compiled form keeps one graph); ``compiled``: with its own
    ``MPPI.compile()``. Build and call it under ``torch.inference_mode()``.
    """
    from pytorch_mppi import MPPI as PeerMPPI
    from pytorch_mppi import MPPI_Batched as PeerBatched

    dev, p = torch.device(device), cf2x()
    q = torch.as_tensor(np.diag(Q_PRESETS[Q_PRESET]), dtype=torch.float32, device=dev)
    ref12 = torch.tensor([0, 0, 1.0] + [0.0] * 9, device=dev)
    half_h = 0.5 * p.collision_height
    factor = torch.ones(T, device=dev)
    factor[-1] += TERMINAL_WEIGHT

    def dynamics(x: torch.Tensor, u: torch.Tensor, t: int) -> torch.Tensor:
        return model.step(x, u)

    def cost(x: torch.Tensor, u: torch.Tensor, t: int) -> torch.Tensor:
        return (quadratic_cost(state_error(x, ref12), q) + CRASH_COST * crashed(x, half_h).float()) * factor[t]

    sigma = torch.eye(4, device=dev) * (0.05 * p.hover_rpm) ** 2
    kw = {"horizon": T, "device": dev, "lambda_": 1.0, "u_min": torch.zeros(4, device=dev),
          "u_max": torch.full((4,), p.max_rpm, device=dev), "u_init": torch.full((4,), p.hover_rpm, device=dev),
          "step_dependent_dynamics": True}
    if E == 1:
        peer = PeerMPPI(dynamics, cost, 13, sigma, num_samples=K, **kw)
    else:
        peer = PeerBatched(dynamics, cost, 13, sigma, num_envs=E, num_samples=K, **kw)
    if compiled:
        peer.compile()  # pytorch_mppi's own: torch.compile of its dynamics and cost calls
    return (lambda x0: peer.command(x0[0])) if E == 1 else peer.command


def faster_peer(df: pd.DataFrame) -> dict[tuple[str, int, int, int], tuple[str, float]]:
    """(model, K, T, episodes) → (the faster peer's impl, its ms/step), over the rows that were timed."""
    best: dict[tuple[str, int, int, int], tuple[str, float]] = {}
    for r in df[df.impl.isin(PEERS)].itertuples():
        k = (r.model, int(r.K), int(r.T), int(r.episodes))
        if np.isfinite(r.ms_per_step) and (k not in best or r.ms_per_step < best[k][1]):
            best[k] = (str(r.impl), float(r.ms_per_step))
    return best


def _row(impl: str, model: str, K: int, T: int, E: int, device: str, ms: float, n: int, first_s: float,
         note: str = "", chunk: int | None = None) -> dict[str, str | int | float]:
    return {"impl": impl, "model": model, "K": K, "T": T, "episodes": E, "device": device, "ms_per_step": ms,
            "ms_per_episode": ms / E, "budget_fraction": ms / BUDGET_MS, "calls": n, "first_call_s": first_s,
            "chunk": chunk if chunk is not None else np.nan, "note": note}


def _fmt(r: dict[str, str | int | float]) -> str:
    return (f"{r['impl']:18s} {r['model']:10s} K={r['K']:5d} T={r['T']:3d} E={r['episodes']:4d}: "
            f"{r['ms_per_step']:9.2f} ms/step {r['ms_per_episode']:8.2f} ms/episode "
            f"({100 * r['budget_fraction']:.0f} % of 20.8 ms; first call {r['first_call_s']:.1f} s)")


def main(argv: list[str] | None = None) -> int:
    """Command line of the MPPI benchmark (``argv`` default: ``sys.argv[1:]``): run, write --out, print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="K=1024/T=30, episodes 1 and 32 only")
    ap.add_argument("--grid", choices=tuple(GRIDS), default=None,
                    help="a named grid instead of --kt/--episodes: "
                         + "; ".join(f"{k}: {v[2]}" for k, v in GRIDS.items()))
    ap.add_argument("--max-samples", type=int, default=None,
                    help="E·K above which the eager rows are skipped (default 131072; with --grid, the grid's)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--out", default="results/bench_mppi.csv")
    ap.add_argument("--kt", default="1024x30,4096x50", help="comma-separated KxT pairs")
    ap.add_argument("--episodes", default="1,8,32,100", help="comma-separated episode counts")
    ap.add_argument("--models", default="analytical,mlp-paper")
    ap.add_argument("--append", action="store_true", help="add the rows to an existing --out file")
    ap.add_argument("--chunk", type=int, default=None,
                    help=f"horizon steps per compiled call of ours (default: up to {LATENCY_CHUNK} for E = 1 on CPU, "
                         "else the library's)")
    args, _ = ap.parse_known_args(argv)
    kw = {"kt": tuple(tuple(int(v) for v in p.split("x")) for p in args.kt.split(",")),
          "episodes": tuple(int(v) for v in args.episodes.split(",")), "models": tuple(args.models.split(","))}
    if args.quick:
        kw.update(kt=((1024, 30),), episodes=(1, 32))
    if args.grid:
        kt, episodes, _, max_samples = GRIDS[args.grid]
        kw.update(kt=kt, episodes=episodes, max_samples=max_samples)
    if args.max_samples is not None:
        kw["max_samples"] = args.max_samples
    df = bench(repeats=args.repeats, device=args.device, chunk=args.chunk, **kw)
    if args.append and Path(args.out).exists():
        df = pd.concat([pd.read_csv(args.out), df], ignore_index=True)
    atomic_write(Path(args.out), lambda t: df.to_csv(t, index=False))
    show = df[["impl", "model", "K", "T", "episodes", "chunk", "ms_per_step", "ms_per_episode", "peer_over_ours",
               "faster_peer", "budget_fraction", "mlp_gflops"]]
    print(show.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    print(f"machine matmul rate: {df.machine_matmul_gflops.iloc[0]:.1f} GFLOP/s")
    return 0
