"""Do the `realistic-random` conclusions hold on drones no dataset drew (sim seed 1)?

Flies the PID, the analytical model and the twelve-motion network on the evaluation tasks on the drones of sim
seed 1, paired.
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent


def run(args: argparse.Namespace) -> None:
    """Fly the rows on the drones of sim seed 1."""
    import time
    from pathlib import Path

    import torch

    import quadmppi.evaluation.runner as R
    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.core.threads import configure_threads
    from quadmppi.data.dataset import load_dataset
    from quadmppi.evaluation.stats import paired_from_episodes
    from quadmppi.learning.checkpoints import load_model
    from quadmppi.models.registry import physical_model

    PH, NET, SIM_SEED = "realistic-random", "motions12", 1

    work = Path(args.work)

    configure_threads()

    torch.set_flush_denormal(True)

    t0 = time.perf_counter()

    ds = load_dataset(work / "data" / f"{PH}.parquet")

    net = load_model(work / "models" / f"{PH}-{NET}.pt", ds.hash)

    def get(ph: str, name: str) -> torch.nn.Module:
        """The network, or the analytical model."""
        return net if name == NET else physical_model(name, ph)

    setups = [
        R.Setup(PH, "none", "pid", "none"),
        R.Setup(PH, "analytical", "mppi", "controlled"),
        R.Setup(PH, NET, "mppi", "controlled"),
    ]

    eps, _ = R.run_table(
        setups,
        get,
        100,
        EXTENDED_MPPI,
        seed=12345,
        compile=True,
        progress=False,
        executor="processes",
        sim_seed=SIM_SEED,
    )

    eps.to_csv(Path(args.out) / "realistic_unseen_drones_episodes.csv", index=False)

    print(
        R.summarize(eps)[
            ["model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean", "crash_rate", "tilt_max"]
        ]
        .round(4)
        .to_string()
    )

    print("crashed episodes:", {m: g.episode[g.crashed].tolist() for m, g in eps.groupby("model")})

    for a in ("analytical", "none"):
        for col in ("pos_err", "rot_err"):
            r = paired_from_episodes(eps, PH, a, NET, metric=col, n_boot=5000)
            print(f"{NET} / {a} ({col}): {r.mean_b / r.mean_a:.3f} [{1 - r.rel_ci[1]:.3f}, {1 - r.rel_ci[0]:.3f}]")

    print(f"total {time.perf_counter() - t0:.0f} s")


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.realistic_unseen_drones.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--work",
        required=True,
        type=Path,
        metavar="DIR",
        help="work folder with the datasets and models of `experiments.realistic_motor_estimates.run "
             "networks` (twelve-motion network: `experiments.realistic_history_length.run motions12`)",
    )
    ap.add_argument(
        "--out", type=Path, default=HERE_DIR, metavar="DIR", help="where its outputs go (default: %(default)s)"
    )
    ap.set_defaults(func=run)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
