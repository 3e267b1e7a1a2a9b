"""Can `make report` finish in 40 minutes on two cores, and where does notebook 03's time go?

`arithmetic`: the floor of notebook 03's network rows (sample-steps, products, tanh) at the host's measured rates.
`profile`: torch's profiler over a network row with Inductor's kernels named.
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent


def run_arithmetic(args: argparse.Namespace) -> None:
    """Count and time notebook 03's network arithmetic."""
    import math
    import statistics
    import time
    from collections import defaultdict
    from collections.abc import Callable
    from pathlib import Path

    import torch

    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.core.params import DT_CTRL
    from quadmppi.evaluation.runner import (
        SEARCHED,
        Setup,
        generalisation_setups,
        search_bases,
        searched_settings,
        table_setups,
        task_set_trajectories,
    )
    from quadmppi.learning.checkpoints import get_model
    from quadmppi.models.folded import FoldedMLP, _tanh
    from quadmppi.models.learned import LEARNED_MODELS
    from quadmppi.sim import PHYSICS_NAMES

    TAIL_S = 0.5

    """The metrics' window after a trajectory's end (``evaluate``'s tail_s)."""

    BLOCK = 4096

    """Samples per timed product (``LearnedModel.rollout_block``)."""

    CRASHING = {
        ("realistic", "mlp-paper", "controlled"),
        ("realistic-random", "mlp-paper", "controlled"),
        ("realistic", "mlp-residual", "aggressive"),
        ("realistic-random", "mlp-residual", "aggressive"),
    }

    """Rows whose crash rate in the 2026-12-22 run's build was ≥ 0.75 (``build_rows.txt``): MPPI drops a crashed episode
    from its
    batch, so these do a fraction of their count; the floor is printed with and without them."""

    def groups(searched_dir: str) -> list[tuple[str, list[Setup], int, str]]:
        """Notebook 03's network setups: (group, setups, episodes, task set), with its default parameters."""
        presets = ["controlled", "aggressive", "hand-tuned"]
        setups = table_setups(PHYSICS_NAMES, presets, preset_models=["analytical", "mlp-residual", "oracle"])
        main = [s for s in setups if s.q_preset in ("none", presets[0])]
        searched = [
            Setup(s.physics, s.model, "mppi", SEARCHED)
            for s in main
            if s.controller == "mppi" and (Path(searched_dir) / f"{s.physics}-{s.model}.json").is_file()
        ]
        peers = [s for s in search_bases(searched, searched_dir) if s not in main]
        extra = [s for s in setups if s not in main and s not in peers]
        plain = [
            s
            for s in main
            if s.model in ("analytical", "mlp-residual") and s.physics in ("explicit", "pybullet", "pybullet-aero")
        ]
        gen = generalisation_setups(main, ["analytical", "mlp-residual", "oracle"])
        out = [
            ("main + peers", main + peers, 100, "eval"),
            ("presets", extra, 20, "eval"),
            ("plain", plain, 20, "eval"),
            ("searched", searched, 100, "eval"),
            ("generalisation", gen, 50, "gen-report"),
        ]
        return [(g, [s for s in ss if s.model in LEARNED_MODELS], n, ts) for g, ss, n, ts in out]

    def mean_time(fn: Callable[[], object], calls: int) -> float:
        """Seconds per call of ``fn``, the mean over ``calls`` calls (one sample of a round)."""
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        return (time.perf_counter() - t0) / calls

    def main() -> None:
        """Count the work, time the kernels, print the floor."""
        a = args
        torch.set_num_threads(1)
        base = EXTENDED_MPPI  # notebook 03's mppi_cfg, the searched settings' base
        nets: dict[tuple[str, str], list[tuple[int, int]]] = {}
        flops: dict[tuple[int, int], float] = defaultdict(float)  # per layer shape (n_out, n_in): product FLOPs
        tanh_elems = 0.0
        sample_steps = dropped_steps = 0
        dropped_flops: dict[tuple[int, int], float] = defaultdict(float)
        dropped_tanh = 0.0
        print(
            f"{'group':15s} {'physics':17s} {'model':13s} {'preset':10s} {'eps':>4s} {'K':>4s} {'T':>3s} "
            f"{'sample-steps':>13s} {'GFLOP':>8s}  layers"
        )
        for group, setups, n, task_set in groups(a.searched_dir):
            for s in setups:
                key = (s.physics, s.model)
                if key not in nets:
                    net = get_model(s.physics, s.model, a.models, a.data).for_inference().net
                    if not isinstance(net, FoldedMLP):
                        raise SystemExit(f"{key}: no folded network ({type(net).__name__})")
                    nets[key] = [tuple(getattr(net, f"w{i}").T.shape) for i in range(net.n)]
                K, T = base.K, base.T
                if s.q_preset == SEARCHED:
                    cfg, _ = searched_settings(
                        Path(a.searched_dir) / f"{s.physics}-{s.model}.json", base, s.physics, s.model
                    )
                    K, T = cfg.K, cfg.T
                trajs, _ = task_set_trajectories(task_set, n, 12345, s.physics)
                # evaluate() plans step k for an episode while its window reaches t_{k+1}: ⌊(duration + tail) /
                # Δt⌋ steps
                steps = sum(math.floor((tr.duration + TAIL_S) / DT_CTRL + 1e-9) for tr in trajs)
                samples = steps * K * T
                layers = nets[key]
                row = sum(2.0 * o * i for o, i in layers) * samples
                for o, i in layers:
                    flops[(o, i)] += 2.0 * o * i * samples
                tanh_elems += sum(o for o, _ in layers[:-1]) * samples
                sample_steps += samples
                if (s.physics, s.model, s.q_preset) in CRASHING:
                    dropped_steps += samples
                    for o, i in layers:
                        dropped_flops[(o, i)] += 2.0 * o * i * samples
                    dropped_tanh += sum(o for o, _ in layers[:-1]) * samples
                print(
                    f"{group:15s} {s.physics:17s} {s.model:13s} {s.q_preset:10s} {n:4d} {K:4d} {T:3d} {samples:13.3e} "
                    f"{row / 1e9:8.0f}  {' → '.join([str(layers[0][1])] + [str(o) for o, _ in layers])}"
                )
        total = sum(flops.values())
        print(
            f"\nnetwork rows: {sample_steps:.3e} sample-steps ({sample_steps - dropped_steps:.3e} without the crashing "
            f"rows), {total / 1e12:.2f} TFLOP in products, {tanh_elems / 1e9:.1f} G tanh"
        )

        # the host's rates, interleaved
        shapes = sorted(flops)
        # W as forward_fm multiplies it: the transposed view of a contiguous (n_in, n_out) buffer
        mats = {
            sh: (torch.randn(sh[1], sh[0]).T, torch.randn(sh[1], BLOCK), torch.empty(sh[0], BLOCK)) for sh in shapes
        }
        big = (torch.randn(1024, 1024), torch.randn(1024, 1024), torch.empty(1024, 1024))
        act = torch.compile(lambda x, b: _tanh(x - (-b)[:, None], True), dynamic=False)
        xa, ba = torch.randn(64, BLOCK) * 2, torch.randn(64) * 0.1
        act(xa, ba)
        times: dict[str, list[float]] = defaultdict(list)
        for _ in range(a.rounds):
            for sh, (w, x, o) in mats.items():
                times[str(sh)].append(mean_time(lambda w=w, x=x, o=o: torch.mm(w, x, out=o), 40))
            times["1024²"].append(mean_time(lambda: torch.mm(big[0], big[1], out=big[2]), 3))
            times["tanh"].append(mean_time(lambda: act(xa, ba), 40))
        med = {k: statistics.median(v) for k, v in times.items()}
        print(f"\none thread, {a.rounds} interleaved rounds (median):")
        print(f"  1024² product: {2 * 1024**3 / med['1024²'] / 1e9:.1f} GFLOP/s")
        secs = secs_kept = 0.0
        for sh in shapes:
            rate = 2.0 * sh[0] * sh[1] * BLOCK / med[str(sh)]
            secs += flops[sh] / rate
            secs_kept += (flops[sh] - dropped_flops[sh]) / rate
            print(
                f"  ({sh[0]}, {sh[1]}) @ ({sh[1]}, {BLOCK}): {rate / 1e9:.1f} GFLOP/s; {flops[sh] / 1e12:.2f} TFLOP of "
                f"the rows: {flops[sh] / rate:.0f} s"
            )
        tanh_ns = med["tanh"] / (64 * BLOCK) * 1e9
        print(f"  tanh pass (bias + tanh, compiled): {tanh_ns:.2f} ns per element: {tanh_elems * tanh_ns / 1e9:.0f} s")
        floor = (secs + tanh_elems * tanh_ns / 1e9) / 2
        at_peak = total / (2 * 1024**3 / med["1024²"]) / 2
        print(
            f"\nfloor on two cores: products {secs / 2:.0f} s + tanh {tanh_elems * tanh_ns / 1e9 / 2:.0f} s = "
            f"{floor:.0f} s ({floor / 60:.1f} min); the products at the 1024² rate alone: {at_peak:.0f} s "
            f"({at_peak / 60:.1f} min)"
        )
        kept = (secs_kept + (tanh_elems - dropped_tanh) * tanh_ns / 1e9) / 2
        kept_peak = (total - sum(dropped_flops.values())) / (2 * 1024**3 / med["1024²"]) / 2
        print(
            f"without the {len(CRASHING)} crashing rows ({sum(dropped_flops.values()) / 1e12:.2f} TFLOP, "
            f"{dropped_tanh / 1e9:.0f} G tanh): products {secs_kept / 2:.0f} s + tanh "
            f"{(tanh_elems - dropped_tanh) * tanh_ns / 1e9 / 2:.0f} s = {kept:.0f} s ({kept / 60:.1f} min); "
            f"the products at the 1024² rate alone {kept_peak:.0f} s ({kept_peak / 60:.1f} min)"
        )

    main()


def run_profile(args: argparse.Namespace) -> None:
    """Profile one network row."""
    import time
    from dataclasses import replace

    import torch
    import torch._inductor.config as inductor_config
    from torch.profiler import ProfilerActivity, profile

    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.evaluation.runner import evaluate, task_set_trajectories
    from quadmppi.learning.checkpoints import get_model

    def main() -> None:
        """Compile, fly under the profiler, print the table."""
        a = args
        inductor_config.cpp.enable_kernel_profile = True
        torch.set_num_threads(1)
        torch.set_flush_denormal(True)
        cfg = replace(EXTENDED_MPPI, seed=12345)  # notebook 03's mppi_cfg
        trajs, _ = task_set_trajectories("eval", 100, 12345, a.physics)
        model = get_model(a.physics, a.model, a.models, a.data)
        evaluate(
            a.physics, "mppi", trajs[:12], model=model, mppi_cfg=cfg, compile=True, progress=False, max_duration_s=0.3
        )
        t0 = time.perf_counter()
        with profile(activities=[ProfilerActivity.CPU]) as p:
            evaluate(
                a.physics,
                "mppi",
                trajs,
                model=model,
                mppi_cfg=cfg,
                compile=True,
                progress=False,
                max_duration_s=a.seconds,
            )
        print(f"{a.physics} {a.model}: 100 episodes × {a.seconds} s, wall {time.perf_counter() - t0:.1f} s (profiled)")
        print(p.key_averages().table(sort_by="self_cpu_time_total", row_limit=25, max_name_column_width=70))

    main()


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.build_budget.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = ap.add_subparsers(dest="part", required=True)
    p = sub.add_parser(
        "arithmetic",
        help="the arithmetic floor of notebook 03's network rows",
        description="the arithmetic floor of notebook 03's network rows",
    )
    p.add_argument(
        "--models",
        required=True,
        metavar="DIR",
        help="models folder of a report build (`make report`: its models/ and data/ folders)",
    )
    p.add_argument(
        "--data",
        required=True,
        metavar="DIR",
        help="data folder of a report build (`make report`: its models/ and data/ folders)",
    )
    p.add_argument("--searched-dir", default="experiments/recorded/searched")
    p.add_argument("--rounds", type=int, default=15)
    p.set_defaults(func=run_arithmetic)
    p = sub.add_parser("profile", help="a profile of one network row", description="a profile of one network row")
    p.add_argument("physics")
    p.add_argument("model")
    p.add_argument(
        "--models",
        required=True,
        metavar="DIR",
        help="models folder of a report build (`make report`: its models/ and data/ folders)",
    )
    p.add_argument(
        "--data",
        required=True,
        metavar="DIR",
        help="data folder of a report build (`make report`: its models/ and data/ folders)",
    )
    p.add_argument("--seconds", type=float, default=0.25)
    p.set_defaults(func=run_profile)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
