"""Is rolling a network's samples out in blocks of 4096 faster than one batch, with the same bits?

Times the rows per block size in interleaved repeats and checks that the summed errors are equal to the bit.
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent


def run(args: argparse.Namespace) -> None:
    """Time the rollout block sizes, checking the errors' bits."""
    import statistics
    import time

    import torch

    from quadmppi.control.mppi import MPPIConfig
    from quadmppi.evaluation.runner import evaluate, task_set_trajectories
    from quadmppi.learning.checkpoints import get_model

    def main() -> None:
        """Parse the arguments, fly every block size ``--repeats`` times, print the medians and ratios."""
        a = args
        torch.set_num_threads(1)
        torch.set_flush_denormal(True)
        blocks = [int(b) for b in a.blocks.split(",")]
        cfg = MPPIConfig(
            K=512,
            T=16,
            sigma=0.0075,
            ess=20.0,
            nominal="feedforward",
            noise_rho=0.8,
            du_weight=6.0,
            error_gain=0.5,
            error_slope=0.02,
            seed=12345,
        )  # notebook 03's mppi_cfg
        trajs, _ = task_set_trajectories("eval", a.episodes, 12345, a.physics)
        model = get_model(a.physics, a.model, a.models, a.data)
        evaluate(
            a.physics, "mppi", trajs[:12], model=model, mppi_cfg=cfg, compile=True, progress=False, max_duration_s=0.3
        )  # compile (or load) the graph first
        walls: dict[int, list[float]] = {b: [] for b in blocks}
        bits: dict[int, tuple[str, str]] = {}
        for _ in range(a.repeats):
            for b in blocks:
                model.rollout_block = b
                t0 = time.perf_counter()
                ep = evaluate(
                    a.physics,
                    "mppi",
                    trajs,
                    model=model,
                    mppi_cfg=cfg,
                    compile=True,
                    progress=False,
                    max_duration_s=a.seconds,
                ).episodes
                walls[b].append(time.perf_counter() - t0)
                bits[b] = (ep.pos_err.to_numpy().sum().hex(), ep.du_mean.to_numpy().sum().hex())
        med = {b: statistics.median(w) for b, w in walls.items()}
        for b in blocks:
            print(
                f"{a.physics} {a.model} block {b}: median {med[b]:.2f} s {[round(w, 1) for w in walls[b]]} "
                f"pos/du bits {bits[b]}"
            )
        print("ratio against the first:", [round(med[blocks[0]] / med[b], 3) for b in blocks])

    main()


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.rollout_blocks.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("physics")
    ap.add_argument("model")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seconds", type=float, default=0.5)
    ap.add_argument("--blocks", default="0,4096,8192")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--models",
        required=True,
        metavar="DIR",
        help="models folder of a report build (`make report`: its models/ and data/ folders)",
    )
    ap.add_argument(
        "--data",
        required=True,
        metavar="DIR",
        help="data folder of a report build (`make report`: its models/ and data/ folders)",
    )
    ap.set_defaults(func=run)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
