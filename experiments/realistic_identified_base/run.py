"""Does a physics base of the estimated drone under the residual close the gap to the per-drone oracle?

`identified`: `MLPConfig(estimated_base=True)`, the residual's base is the analytical model of the drone the online
estimate describes (its lag, latency, mass, inertia, kf, wind), on the estimating network's recipe. A selection on
the 32 tasks of seed 777 on sim-seed-2 drones against the library estimate (rule fixed before: fewer crashes, then
position error), then, if it wins, the evaluation set on the drones of sim seeds 0 and 1, paired. `tables`: no
flights; one table of the told, estimated and identified networks beside the rows flown on the same drones (what the
report shows), written into --out. Both read the committed episodes of the experiments they pair with
(realistic_estimated_drone, realistic_family_oracle, realistic_told_drone, realistic_unseen_drones).
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent
EXPERIMENTS = HERE_DIR.parent
WORK_HELP = (
    "work folder of `experiments.realistic_estimated_drone.run` (dataset, twelve-motion network); "
    "the identified network and its flights are cached there"
)
NAME, PEER = "identified", "estimate"


def peers(seed: int) -> "object":
    """The committed evaluation rows on the drones of sim seed ``seed`` (a DataFrame)."""
    import pandas as pd

    est = pd.read_csv(EXPERIMENTS / "realistic_estimated_drone" / "realistic_estimate_library_episodes.csv")
    est = est[est.sim_seed == seed]
    if seed == 0:
        other = pd.read_csv(EXPERIMENTS / "realistic_family_oracle" / "realistic_random_oracle_episodes.csv")
    else:
        other = pd.read_csv(EXPERIMENTS / "realistic_unseen_drones" / "realistic_unseen_drones_episodes.csv")
    return pd.concat([other[other.physics == "realistic-random"], est], ignore_index=True)


def run_identified(args: argparse.Namespace) -> None:
    """Train (or load) the identified network, the selection and (if it wins) the evaluation."""
    import pandas as pd
    import torch

    import quadmppi.evaluation.runner as R
    from experiments import common
    from quadmppi.core.io import atomic_write
    from quadmppi.core.threads import configure_threads
    from quadmppi.data.dataset import load_dataset
    from quadmppi.learning.prediction import prediction_error

    work, ph, here = Path(args.work), common.PH, Path(args.out)
    configure_threads()
    torch.set_flush_denormal(True)
    ds = load_dataset(work / "data" / f"{ph}.parquet")
    common.log(f"dataset {len(ds.df)} rows, {ds.hash[:12]}")
    net, hist = common.train_or_load(work / "models" / f"{ph}-{NAME}.pt", ds, common.IDENTIFIED_CFG)
    if hist is not None:
        est = hist[hist.phase == "estimator"]
        common.log(
            f"trained ({len(hist)} rows; phi best validation NLL {est.val_loss.min():.4f}; network "
            f"{len(hist) - len(est)} epochs/blocks)"
        )
    common.estimate_quality(net, ds)
    pe = prediction_error(net, ds.split("test"))
    common.log(f"{NAME}: prediction pos err (m) {pe.set_index('horizon_s').pos_err_m.round(4).to_dict()}")

    new = common.fly_many(
        [
            (
                net,
                NAME,
                common.SELECT_N,
                common.SELECT_SEED,
                common.SELECT_SIM_SEED,
                work / "realistic_identified_select.parquet",
                False,
            )
        ]
    )[0]
    old = pd.read_csv(EXPERIMENTS / "realistic_estimated_drone" / "realistic_estimate_library_select.csv")
    sel = pd.concat([old[old.model.isin(["motions12", PEER])], new], ignore_index=True)
    s = sel.groupby("model")[["pos_err", "rot_err", "crashed", "ms_per_step"]].mean()
    common.log("selection:\n" + s.round(4).to_string())
    print(f"{NAME} / {PEER} on the selection: pos {common.ratio(sel, PEER, NAME)}")
    atomic_write(Path(args.out) / "realistic_identified_select.csv", lambda tmp: new.to_csv(tmp, index=False))
    if not (s.crashed[NAME], s.pos_err[NAME]) < (s.crashed[PEER], s.pos_err[PEER]):
        common.log(f"{NAME} does not win the selection: the evaluation set is not flown")
        return
    seeds = [int(a) for a in args.sim_seeds.split(",")]
    out = common.fly_many(
        [
            (net, NAME, common.N, R.EVAL_SEED, seed, work / f"realistic_identified_seed{seed}.parquet", False)
            for seed in seeds
        ]
    )
    cols = ["model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean", "crash_rate", "tilt_max"]
    for seed, rows in zip(seeds, out, strict=True):
        eps = pd.concat([peers(seed), rows], ignore_index=True)
        common.log(f"sim seed {seed}:\n" + R.summarize(eps)[cols].round(4).to_string())
        for a in ("oracle", PEER, "motions12", "analytical", "none"):
            if a in set(eps.model):
                print(f"{NAME} / {a}: pos {common.ratio(eps, a, NAME)}  rot {common.ratio(eps, a, NAME, 'rot_err')}")
    atomic_write(
        here / "realistic_identified_episodes.csv",
        lambda tmp: pd.concat([r.assign(sim_seed=seed) for seed, r in zip(seeds, out, strict=True)]).to_csv(
            tmp, index=False
        ),
    )
    common.log("done")


def run_tables(args: argparse.Namespace) -> None:
    """One table and the pairs of the told, estimated and identified networks beside the peers (no flights)."""
    import pandas as pd

    import quadmppi.evaluation.runner as R
    from quadmppi.core.io import atomic_write
    from quadmppi.evaluation.stats import paired_from_episodes

    ph, here = "realistic-random", Path(args.out)
    new_models = ("told", "estimated", "estimate", "estimate-clean", "identified")
    peer_models = ("motions12", "oracle", "analytical", "none")
    est = pd.concat(
        [
            pd.read_csv(p)
            for p in (
                EXPERIMENTS / "realistic_estimated_drone" / "realistic_estimated_drone_episodes.csv",
                EXPERIMENTS / "realistic_estimated_drone" / "realistic_estimate_library_episodes.csv",
                EXPERIMENTS / "realistic_estimated_drone" / "realistic_estimate_clean_episodes.csv",
                here / "realistic_identified_episodes.csv",
            )
        ],
        ignore_index=True,
    )
    told = {
        0: EXPERIMENTS / "realistic_told_drone" / "realistic_told_drone_seed0_episodes.csv",
        1: EXPERIMENTS / "realistic_told_drone" / "realistic_told_drone_seed1_episodes.csv",
    }
    seeds = {
        0: [pd.read_csv(EXPERIMENTS / "realistic_family_oracle" / "realistic_random_oracle_episodes.csv")],
        1: [pd.read_csv(EXPERIMENTS / "realistic_unseen_drones" / "realistic_unseen_drones_episodes.csv")],
    }
    tables, paired = [], []
    for seed, frames in seeds.items():
        frames += [pd.read_csv(told[seed]), est[est.sim_seed == seed]]
        eps = pd.concat(frames, ignore_index=True)
        eps = eps[(eps.physics == ph) & eps.model.isin(new_models + peer_models)]
        eps = eps.reindex(columns=[*eps.columns, *[c for c in ("ms_per_step", "pos_rmse", "pos_max") if c not in eps]])
        t = R.summarize(eps).assign(sim_seed=seed)
        tables.append(
            t[
                [
                    "sim_seed",
                    "model",
                    "n_episodes",
                    "pos_err_mean",
                    "pos_err_ci_lo",
                    "pos_err_ci_hi",
                    "rot_err_mean",
                    "crash_rate",
                    "tilt_max",
                ]
            ]
        )
        have = set(eps.model)
        for b in new_models:
            for a in (*peer_models, *new_models[: new_models.index(b)]):  # the peers, and each earlier network
                if a not in have or b not in have:
                    continue
                for metric in ("pos_err", "rot_err"):
                    r = paired_from_episodes(eps, ph, a, b, metric=metric, n_boot=5000)
                    paired.append(
                        {
                            "sim_seed": seed,
                            "model": b,
                            "reference": a,
                            "metric": metric,
                            "ratio": r.mean_b / r.mean_a,
                            "ratio_ci_lo": 1 - r.rel_ci[1],
                            "ratio_ci_hi": 1 - r.rel_ci[0],
                        }
                    )
    table, pairs = pd.concat(tables, ignore_index=True), pd.DataFrame(paired)
    atomic_write(here / "realistic_identify_table1.csv", lambda tmp: table.to_csv(tmp, index=False))
    atomic_write(here / "realistic_identify_paired.csv", lambda tmp: pairs.to_csv(tmp, index=False))
    print(table.round(4).to_string(index=False))
    print(pairs.round(3).to_string(index=False))


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.realistic_identified_base.run", description=__doc__.split("\n\n")[0]
    )
    sub = ap.add_subparsers(dest="part", required=True)
    p = sub.add_parser("identified", help="train, select and evaluate the identified network")
    p.add_argument("--work", required=True, type=Path, metavar="DIR", help=WORK_HELP)
    p.add_argument("--sim-seeds", default="0,1", help="drone sets of the evaluation (default: %(default)s)")
    p.add_argument("--out", type=Path, default=HERE_DIR, metavar="DIR",
                   help="selection table and episodes (default: %(default)s)")
    p.set_defaults(func=run_identified)
    p = sub.add_parser("tables", help="the table and pairs the report shows (no flights)")
    p.add_argument("--out", type=Path, default=HERE_DIR, metavar="DIR",
                   help="folder of the identified episodes and of the tables (default: %(default)s)")
    p.set_defaults(func=run_tables)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
