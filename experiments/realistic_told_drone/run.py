"""Is not knowing its drone what keeps the twelve-motion network 2.9x the per-drone oracle on `realistic-random`?

A diagnostic upper bound, not a deployable model: the twelve-motion recipe (4 commands + 12 motions, noise-trained,
`TrainConfig.default`, seed 0) with the drone's true draws (tau_m, latency, mass, Ixx = Iyy and Izz, kf factors,
steady wind x, y) as eight more inputs carried constant in its state (`experiments.common.ToldResidual`). Flies the
evaluation set (seed 12345, 100 episodes) on the default drones (sim seed 0) and on drones no dataset drew (sim seed
1), paired with the rows flown on the same drones. Writes the episodes of both seeds
(realistic_told_drone_seed{0,1}_episodes.csv) into --out.
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent
WORK_HELP = (
    "work folder with the `realistic-random` dataset of `experiments.realistic_motor_estimates.run networks` "
    "and the flights of the twelve-motion network (`experiments.realistic_history_length.run motions12`), "
    "the per-drone oracle and the rows; the told network's weights and flights are cached there"
)


def run(args: argparse.Namespace) -> None:
    """Train (or load) the told network and fly it on both drone sets."""
    import torch

    from experiments import common
    from quadmppi.core.io import atomic_write
    from quadmppi.core.threads import configure_threads
    from quadmppi.data.dataset import load_dataset
    from quadmppi.evaluation.runner import EVAL_SEED
    from quadmppi.learning.prediction import prediction_error
    from quadmppi.models.learned import MLPConfig

    work = Path(args.work)
    configure_threads()
    torch.set_flush_denormal(True)
    ds = load_dataset(work / "data" / f"{common.PH}.parquet")
    common.check_context()
    common.give_contexts(common.context_table(ds))
    common.log("context of the dataset's drones recomputed (matches the simulator's draws)")
    cfg = MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=12)
    ck = work / "models" / f"{common.PH}-{common.NAME}.pt"
    net = common.ToldResidual(cfg)
    if ck.exists():
        net.load_state_dict(torch.load(ck))
    else:
        net = common.train_with(common.ToldResidual, ds, cfg)
        atomic_write(ck, lambda tmp: torch.save(net.state_dict(), tmp))
    net.eval()
    pe = prediction_error(net, ds.split("test"))
    common.log(f"{common.NAME}: prediction pos err (m) {pe.set_index('horizon_s').pos_err_m.round(4).to_dict()}")
    runs = common.fly_many(
        [
            (net, common.NAME, common.N, EVAL_SEED, seed, work / f"realistic_told_drone_seed{seed}.parquet")
            for seed in (0, 1)
        ]
    )
    for seed, told in zip((0, 1), runs, strict=True):
        common.report(common.NAME, told, seed, work)
        rows = told.assign(sim_seed=seed)
        atomic_write(
            Path(args.out) / f"realistic_told_drone_seed{seed}_episodes.csv",
            lambda tmp, rows=rows: rows.to_csv(tmp, index=False),
        )
    common.log("done")


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.realistic_told_drone.run", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--work", required=True, type=Path, metavar="DIR", help=WORK_HELP)
    ap.add_argument(
        "--out",
        type=Path,
        default=HERE_DIR,
        metavar="DIR",
        help="where the episodes go (default: %(default)s)",
    )
    run(ap.parse_args(argv))


if __name__ == "__main__":
    main()
