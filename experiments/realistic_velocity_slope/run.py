"""Does the model-error estimate's velocity slope help on the realistic worlds?

The MPPI rows of `realistic` and `realistic-random` (analytical, mlp-residual with 4 commands, oracle; 100 episodes,
seed 12345) flown with the velocity slope.
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent


def run(args: argparse.Namespace) -> None:
    """Fly the realistic MPPI rows with the velocity slope."""
    from pathlib import Path

    import torch

    import quadmppi.evaluation.runner as R
    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.core.io import atomic_write
    from quadmppi.core.threads import configure_threads
    from quadmppi.learning.checkpoints import get_model

    work = Path(args.work)

    configure_threads()

    torch.set_flush_denormal(True)

    setups = [
        s
        for s in R.table_setups(("realistic", "realistic-random"), ["controlled"])
        if s.model in ("analytical", "mlp-residual", "oracle")
    ]

    episodes, _ = R.run_table(
        setups,
        lambda ph, name: get_model(ph, name, work / "models", work / "data"),
        100,
        EXTENDED_MPPI,
        seed=12345,
        compile=True,
        progress=False,
        executor="processes",
    )

    table = R.summarize(episodes)

    atomic_write(Path(args.out) / "realistic_slope.csv", lambda t: table.to_csv(t, index=False))

    atomic_write(work / "realistic_slope_episodes.parquet", episodes.to_parquet)

    print(
        table[
            [
                "physics",
                "model",
                "pos_err_mean",
                "pos_err_ci_lo",
                "pos_err_ci_hi",
                "rot_err_mean",
                "crash_rate",
                "du_mean",
            ]
        ]
        .round(4)
        .to_string()
    )


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.realistic_velocity_slope.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--work",
        required=True,
        type=Path,
        metavar="DIR",
        help="work folder with the datasets and models of `experiments.realistic_effects.run`",
    )
    ap.add_argument(
        "--out", type=Path, default=HERE_DIR, metavar="DIR", help="where its outputs go (default: %(default)s)"
    )
    ap.set_defaults(func=run)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
