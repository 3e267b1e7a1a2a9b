"""Is the exact model of each drone of `realistic-random` flyable as one batched, compiled flight?

Flies the 100 evaluation episodes with the registry's oracle of the family (`models.history.DroneBatchOracle`) on
the drones of sim seeds 0 and 1 and pairs it with the per-drone eager oracle's episodes
(realistic_random_oracle_episodes.csv here) and the identified network's (experiments/realistic_identified_base/).
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent
EXPERIMENTS = HERE_DIR.parent


def run(args: argparse.Namespace) -> None:
    """Fly the batched oracle on both drone sets and pair it."""
    import time
    from pathlib import Path

    import pandas as pd
    import torch

    import quadmppi.evaluation.runner as R
    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.core.io import atomic_write
    from quadmppi.core.threads import configure_threads
    from quadmppi.evaluation.stats import paired_from_episodes
    from quadmppi.models.registry import physical_model

    PH, N = "realistic-random", 100

    HERE = Path(args.out)

    configure_threads()

    torch.set_flush_denormal(True)

    old = pd.read_csv(HERE_DIR / "realistic_random_oracle_episodes.csv")

    old = old[old.model.isin(["oracle", "analytical"])].assign(model=lambda d: d.model.replace("oracle", "oracle-each"))

    ident = pd.read_csv(EXPERIMENTS / "realistic_identified_base" / "realistic_identified_episodes.csv")

    flown = []

    for sim_seed in (0, 1):
        t0 = time.perf_counter()
        eps, times = R.run_table(
            [R.Setup(PH, "oracle", "mppi", "controlled")],
            lambda ph, name: physical_model(name, ph),
            N,
            EXTENDED_MPPI,
            seed=R.EVAL_SEED,
            compile=True,
            progress=False,
            executor="serial",
            sim_seed=sim_seed,
        )
        eps = eps.assign(sim_seed=sim_seed)
        flown.append(eps)
        print(
            f"sim seed {sim_seed}: batched oracle {time.perf_counter() - t0:.0f} s in all, "
            f"{times.wall_s.iloc[0]:.0f} s "
            f"of flight, {eps.ms_per_step.iloc[0]:.3f} ms per episode and control step (E = {N}, compiled, "
            f"{torch.get_num_threads()} threads); crashes: {list(eps.episode[eps.crashed])}"
        )
        peers = [ident[(ident.sim_seed == sim_seed) & (ident.model == "identified")]] + ([old] if sim_seed == 0 else [])
        every = pd.concat([eps, *peers], ignore_index=True)  # a committed file's missing columns: NaN
        print(
            R.summarize(every)[
                ["model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean", "crash_rate"]
            ]
            .round(4)
            .to_string()
        )
        for b in ("oracle-each", "identified", "analytical"):
            for metric in ("pos_err", "rot_err"):
                if b in set(every.model):
                    r = paired_from_episodes(every, PH, "oracle", b, metric=metric, n_boot=5000)
                    print(
                        f"  {b:12s} / batched oracle {metric}: {r.mean_b:.4f} / {r.mean_a:.4f} = "
                        f"{r.mean_b / r.mean_a:.3f} [{1 - r.rel_ci[1]:.3f}, {1 - r.rel_ci[0]:.3f}]"
                    )

    atomic_write(
        HERE / "realistic_batched_oracle_episodes.csv",
        lambda t: pd.concat(flown, ignore_index=True).to_csv(t, index=False),
    )


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.realistic_family_oracle.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--out", type=Path, default=HERE_DIR, metavar="DIR", help="where its outputs go (default: %(default)s)"
    )
    ap.set_defaults(func=run)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
