"""Are bfloat16 matrix products in the network a safe speed-up of the MPPI step?

Rejected; measured at commit beede2e (2026-12-21). The option (`LearnedModel.for_inference("bfloat16")`) has left
the library: rerun with `git checkout 669d9f0` (the last commit where it lived) and that commit's script
bf16_step.py (`git ls-files '*bf16_step.py'` finds it there): `OMP_WAIT_POLICY=ACTIVE python <it> timing`, then
`python <it> control MODELS DATA`. The code is kept here to read; it does not run against today's library.
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent


def run(args: argparse.Namespace) -> None:
    """Dispatch to the part named on the command line."""
    import statistics
    import sys
    import time
    from pathlib import Path

    import torch

    import quadmppi.evaluation.runner as R
    from quadmppi.bench.mppi import CRASH_COST, Q_PRESET, TERMINAL_WEIGHT, make_model, matmul_gflops, peer_mppi
    from quadmppi.control.mppi import MPPIConfig
    from quadmppi.control.quad import EXTENDED_MPPI, quad_mppi
    from quadmppi.core.params import cf2x
    from quadmppi.core.threads import configure_threads
    from quadmppi.data.dataset import load_dataset
    from quadmppi.evaluation.stats import paired_from_episodes
    from quadmppi.learning.checkpoints import load_model

    K, T, CHUNK, ROUNDS = 1024, 30, 10, 60

    def timing() -> None:
        """Part 1: our step in both formats beside the compiled peer."""
        configure_threads(reproducible=False)
        torch.set_flush_denormal(True)
        p = cf2x()
        base = make_model("mlp-paper", torch.device("cpu"))
        cfg = MPPIConfig(K=K, T=T, ess=None, lam=1.0, sigma=0.05)
        ctrls = {
            fmt: quad_mppi(
                base.for_inference(fmt),
                cfg,
                q=Q_PRESET,
                params=p,
                crash_cost=CRASH_COST,
                terminal_weight=TERMINAL_WEIGHT,
                n_episodes=1,
                device="cpu",
                compile=True,
                chunk=CHUNK,
            )
            for fmt in ("float32", "bfloat16")
        }
        x0 = torch.zeros(1, 13)
        x0[:, 2], x0[:, 6] = 1.0, 1.0
        ref = torch.tensor([0, 0, 1.0] + [0.0] * 9).expand(1, T, 12).contiguous()
        fast = base.for_inference()
        peer = peer_mppi(fast, K, T, 1, "cpu", compiled=True)
        with torch.inference_mode():
            calls = {
                "pytorch_mppi-compiled command": lambda: peer(x0),
                "our command, float32 products": lambda: ctrls["float32"].command(x0, ref),
                "our command, bfloat16 products": lambda: ctrls["bfloat16"].command(x0, ref),
            }
            for fn in calls.values():
                for _ in range(10):
                    fn()
            times: dict[str, list[float]] = {k: [] for k in calls}
            for _ in range(ROUNDS):
                for k, fn in calls.items():
                    t0 = time.perf_counter()
                    fn()
                    times[k].append(time.perf_counter() - t0)
        ms = {k: 1000 * statistics.median(v) for k, v in times.items()}
        for k, v in ms.items():
            print(f"{k:34s} {v:7.3f} ms")
        peer_ms = ms["pytorch_mppi-compiled command"]
        f32, b16 = ms["our command, float32 products"], ms["our command, bfloat16 products"]
        print(
            f"peer / ours: float32 {peer_ms / f32:.2f}, bfloat16 {peer_ms / b16:.2f}; float32 / "
            f"bfloat16 {f32 / b16:.2f} "
            f"(machine: float32 1024² product {matmul_gflops('cpu'):.0f} GFLOP/s)",
            flush=True,
        )

    def control(models_dir: Path, data_dir: Path) -> None:
        """Part 2: the trained pybullet-aero networks in both formats on the evaluation set, paired."""
        ph = "pybullet-aero"
        ds = load_dataset(data_dir / f"{ph}.parquet")
        nets = {m: load_model(models_dir / f"{ph}-{m}.pt", ds.hash) for m in ("mlp-residual", "mlp-paper")}

        def get(_ph: str, name: str) -> torch.nn.Module:
            m = name.removesuffix("-bf16")
            return nets[m].for_inference("bfloat16" if name.endswith("-bf16") else "float32")

        names = [n for m in nets for n in (m, f"{m}-bf16")]
        eps, _ = R.run_table(
            [R.Setup(ph, n, "mppi", "controlled") for n in names],
            get,
            100,
            EXTENDED_MPPI,
            seed=12345,
            compile=True,
            progress=False,
            executor="processes",
        )
        out = Path(args.out) / "bf16_step_episodes.csv"
        eps.to_csv(out, index=False)
        print(
            R.summarize(eps)[
                ["model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean", "crash_rate", "du_mean"]
            ]
            .round(5)
            .to_string()
        )
        rows = []
        for m in nets:
            for col in ("pos_err", "rot_err"):
                r = paired_from_episodes(eps, ph, m, f"{m}-bf16", metric=col, n_boot=5000)
                rows.append(
                    f"{m}: bfloat16 / float32 ({col}) {r.mean_b / r.mean_a:.4f} "
                    f"[{1 - r.rel_ci[1]:.4f}, {1 - r.rel_ci[0]:.4f}]"
                )
                print(rows[-1], flush=True)

    t0 = time.perf_counter()
    if args.part == "timing":
        timing()
    elif args.models and args.data:
        control(Path(args.models), Path(args.data))
    else:
        sys.exit("usage: bf16_step.py timing | control MODELS_DIR DATA_DIR")
    print(f"total {time.perf_counter() - t0:.0f} s")


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.bf16_products.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "part", choices=("timing", "control"), help="timing (part 1) or control (part 2, needs --models and --data)"
    )
    ap.add_argument(
        "--models",
        metavar="DIR",
        help="models folder of a report build (`make report`: its models/ and data/ folders) (part control)",
    )
    ap.add_argument(
        "--data",
        metavar="DIR",
        help="data folder of a report build (`make report`: its models/ and data/ folders) (part control)",
    )
    ap.add_argument(
        "--out", type=Path, default=HERE_DIR, metavar="DIR", help="where its outputs go (default: %(default)s)"
    )
    ap.set_defaults(func=run)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
