"""Does a network that estimates its drone online fly `realistic-random` as well as one told the drone?

The library's form (`MLPConfig(estimate_drone=True)`, `quadmppi.models.estimate`): a learned estimator of the
drone's eight draws fused by an information filter, updated once per measured control step and held within MPPI's
rollouts, on the twelve-motion recipe. A selection on 32 tasks of seed 777 on sim-seed-2 drones against the
twelve-motion network (rule fixed before: fewer crashes, then position error), then, if it wins, the evaluation set
on the drones of sim seeds 0 and 1, paired with the told network and the earlier script version. Writes
realistic_estimate_library_select.csv and realistic_estimate_library_episodes.csv into --out.
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent
WORK_HELP = (
    "work folder of `experiments.realistic_told_drone.run` (dataset, twelve-motion network, the told "
    "network's and the script estimate's flights); the estimating network and its flights are cached there"
)
NAME = "estimate"


def run(args: argparse.Namespace) -> None:
    """Train (or load) the library's estimating network, the selection and (if it wins) the evaluation."""
    import pandas as pd
    import torch

    from experiments import common
    from quadmppi.core.io import atomic_write
    from quadmppi.core.threads import configure_threads
    from quadmppi.data.dataset import load_dataset
    from quadmppi.evaluation.runner import EVAL_SEED
    from quadmppi.learning.checkpoints import load_model
    from quadmppi.learning.prediction import prediction_error

    work, ph = Path(args.work), common.PH
    configure_threads()
    torch.set_flush_denormal(True)
    ds = load_dataset(work / "data" / f"{ph}.parquet")
    net, hist = common.train_or_load(work / "models" / f"{ph}-{NAME}.pt", ds, common.ESTIMATE_CFG)
    if hist is not None:
        est = hist[hist.phase == "estimator"]
        common.log(
            f"trained ({len(hist)} rows; phi best validation NLL {est.val_loss.min():.4f}; network "
            f"{len(hist) - len(est)} epochs/blocks)"
        )
    common.estimate_quality(net, ds)
    pe = prediction_error(net, ds.split("test"))
    common.log(f"{NAME}: prediction pos err (m) {pe.set_index('horizon_s').pos_err_m.round(4).to_dict()}")

    m12 = load_model(work / "models" / f"{ph}-motions12.pt", ds.hash)
    sel = pd.concat(
        common.fly_many(
            [
                (
                    m,
                    name,
                    common.SELECT_N,
                    common.SELECT_SEED,
                    common.SELECT_SIM_SEED,
                    work / f"realistic_estimated_select_{name}.parquet",
                    False,
                )
                for m, name in ((m12, "motions12"), (net, NAME))
            ]
        ),
        ignore_index=True,
    )
    script = work / "realistic_estimated_select_estimated.parquet"
    if script.exists():
        sel = pd.concat([sel, pd.read_parquet(script)], ignore_index=True)
    s = sel.groupby("model")[["pos_err", "rot_err", "crashed", "ms_per_step"]].mean()
    common.log(
        f"selection ({common.SELECT_N} tasks of seed {common.SELECT_SEED}, drones of sim seed "
        f"{common.SELECT_SIM_SEED}):\n" + s.round(4).to_string()
    )
    print("selection crashes:", {m: g.episode[g.crashed].tolist() for m, g in sel.groupby("model")})
    atomic_write(Path(args.out) / "realistic_estimate_library_select.csv", lambda tmp: sel.to_csv(tmp, index=False))
    if not (s.crashed[NAME], s.pos_err[NAME]) < (s.crashed["motions12"], s.pos_err["motions12"]):
        common.log(f"{NAME} does not win the selection: the evaluation set is not flown")
        return
    out = common.fly_many(
        [
            (net, NAME, common.N, EVAL_SEED, seed, work / f"realistic_estimate_library_seed{seed}.parquet", False)
            for seed in (0, 1)
        ]
    )
    for seed, new in zip((0, 1), out, strict=True):
        peers = [
            pd.read_parquet(p)
            for p in (
                work / f"realistic_told_drone_seed{seed}.parquet",
                work / f"realistic_estimated_drone_seed{seed}.parquet",
            )
            if p.exists()
        ]
        common.report(NAME, pd.concat([new, *peers], ignore_index=True), seed, work)
        common.log(f"sim seed {seed}: median ms per MPPI step {new.ms_per_step.median():.1f}")
    rows = [new.assign(sim_seed=seed) for seed, new in zip((0, 1), out, strict=True)]
    atomic_write(
        Path(args.out) / "realistic_estimate_library_episodes.csv",
        lambda tmp: pd.concat(rows).to_csv(tmp, index=False),
    )
    common.log("done")


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.realistic_estimated_drone.run", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--work", required=True, type=Path, metavar="DIR", help=WORK_HELP)
    ap.add_argument(
        "--out",
        type=Path,
        default=HERE_DIR,
        metavar="DIR",
        help="where the selection table and the episodes go (default: %(default)s)",
    )
    run(ap.parse_args(argv))


if __name__ == "__main__":
    main()
