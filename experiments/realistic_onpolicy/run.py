"""Does data from MPPI's own flights (on-policy aggregation) teach one network the drones of `realistic-random`?

Two rounds of 300 MPPI flights with the twelve-motion network on drones of their own (seed 4711/4712), the network
retrained on the union, a selection on 32 episodes of seed 777, then the evaluation set, paired with the twelve-motion
network and the per-drone oracle. The aggregation code is this folder's `onpolicy.py`.
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent


def run(args: argparse.Namespace) -> None:
    """Aggregate on-policy data, retrain, select and evaluate."""
    import dataclasses
    import time
    from pathlib import Path

    import pandas as pd
    import torch

    import quadmppi.evaluation.runner as R
    from experiments.realistic_onpolicy.onpolicy import ONPOLICY_SEED, OnPolicyConfig, aggregate, fly_onpolicy
    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.core.threads import configure_threads
    from quadmppi.data.dataset import load_dataset
    from quadmppi.evaluation.stats import paired_from_episodes
    from quadmppi.learning.checkpoints import load_model, save_model
    from quadmppi.learning.prediction import prediction_error
    from quadmppi.learning.training import TrainConfig, train_model
    from quadmppi.models.learned import MLPConfig

    PH, BASE_NET, ROUNDS, N_FLIGHTS = "realistic-random", "motions12", 2, 300

    base = Path(args.base)

    work = Path(args.work)

    (work / "data").mkdir(parents=True, exist_ok=True)

    (work / "models").mkdir(parents=True, exist_ok=True)

    configure_threads()

    torch.set_flush_denormal(True)

    t0 = time.perf_counter()

    def log(*a: object) -> None:
        """Print with the elapsed time."""
        print(f"[{time.perf_counter() - t0:5.0f} s]", *a, flush=True)

    ds0 = load_dataset(base / "data" / f"{PH}.parquet")

    tcfg = dataclasses.replace(TrainConfig.default("mlp-residual"), input_noise=True)

    mcfg = MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=12)

    nets = {BASE_NET: (load_model(base / "models" / f"{PH}-{BASE_NET}.pt", ds0.hash), ds0)}

    ds, net, flights = ds0, nets[BASE_NET][0], []

    for r in range(1, ROUNDS + 1):
        name, path = f"onpolicy{r}", work / "data" / f"{PH}-onpolicy{r}.parquet"
        if not path.exists():
            cfg = OnPolicyConfig(n_episodes=N_FLIGHTS, seed=ONPOLICY_SEED + r - 1, chunk=50)
            rows, eps = fly_onpolicy(
                PH,
                net,
                cfg,
                EXTENDED_MPPI,
                first_episode=int(ds.df.episode.max()) + 1,
                compile=True,
                executor="processes",
                progress=False,
            )
            flights.append(eps.assign(round=r))
            log(
                f"round {r}: {len(eps)} on-policy flights, {len(rows)} rows, pos {eps.pos_err.mean():.4f} m, "
                f"crashed {eps.crashed.mean():.3f}, peak tilt {eps.tilt_max.max():.2f} rad"
            )
            aggregate(
                ds,
                rows,
                path,
                {"model": BASE_NET if r == 1 else f"onpolicy{r - 1}", "config": cfg, "mppi": "EXTENDED_MPPI"},
            )
        ds = load_dataset(path)
        ck = work / "models" / f"{PH}-{name}.pt"
        if not ck.exists():
            net, hist = train_model("mlp-residual", ds, tcfg, mcfg, progress=False)
            save_model(ck, net, ds, tcfg, hist)
            log(f"trained {name} on {len(ds.df)} rows ({len(ds.split('train'))} train)")
        net = load_model(ck, ds.hash)
        nets[name] = (net, ds)

    if flights:
        pd.concat(flights).to_csv(work / "onpolicy_flights.csv", index=False)

    test0 = ds0.split("test")  # the bootstrap test episodes: comparable across the rounds

    for name, (m, d) in nets.items():
        pe = prediction_error(m, test0).set_index("horizon_s").pos_err_m.round(4).to_dict()
        pe_on = {}
        if "onpolicy" in d.meta:
            test = d.split("test")
            on_test = test[test.episode.isin(d.meta["onpolicy"]["episodes"])]
            pe_on = (
                prediction_error(m, on_test).set_index("horizon_s").pos_err_m.round(4).to_dict() if len(on_test) else {}
            )
        log(f"{name}: prediction pos err (m), bootstrap test {pe}; its own on-policy test {pe_on}")

    def get(ph: str, name: str) -> torch.nn.Module:
        """The networks of this run by name."""
        return nets[name][0]

    setups = [R.Setup(PH, m, "mppi", "controlled") for m in nets]

    sel, _ = R.run_table(setups, get, 32, EXTENDED_MPPI, seed=777, compile=True, progress=False, executor="processes")

    summary = sel.groupby("model")[["pos_err", "rot_err", "crashed"]].mean()

    log("selection (32 episodes of seed 777):\n" + summary.round(4).to_string())

    sel.to_csv(Path(args.out).joinpath("realistic_onpolicy_select.csv"), index=False)

    best = min((m for m in nets if m != BASE_NET), key=lambda m: (summary.crashed[m], summary.pos_err[m]))

    if (summary.crashed[best], summary.pos_err[best]) < (summary.crashed[BASE_NET], summary.pos_err[BASE_NET]):
        new, _ = R.run_table(
            setups[list(nets).index(best) :][:1],
            get,
            100,
            EXTENDED_MPPI,
            seed=12345,
            compile=True,
            progress=False,
            executor="processes",
        )
        new.to_parquet(work / "realistic_onpolicy_episodes.parquet")
        old = [
            pd.read_parquet(base / f)
            for f in (
                "realistic_rows_episodes.parquet",
                "realistic_motions12_episodes.parquet",
                "realistic_random_oracle_episodes.parquet",
            )
        ]
        eps = pd.concat([*old, new], ignore_index=True)
        tab = R.summarize(new)[
            [
                "physics",
                "model",
                "pos_err_mean",
                "pos_err_ci_lo",
                "pos_err_ci_hi",
                "rot_err_mean",
                "crash_rate",
                "du_mean",
                "tilt_max",
            ]
        ]
        print(tab.round(4).to_string())
        tab.to_csv(Path(args.out).joinpath("realistic_onpolicy_table1.csv"), index=False)
        print("crashed episodes:", new.episode[new.crashed].tolist())
        rows = []
        for a in ("oracle", BASE_NET, "motions8", "analytical", "none"):
            for col in ("pos_err", "rot_err"):
                p = paired_from_episodes(eps, PH, a, best, n_boot=5000, metric=col)
                rows.append(
                    {
                        "reference": a,
                        "metric": col,
                        "ratio": p.mean_b / p.mean_a,
                        "ci_lo": 1 - p.rel_ci[1],
                        "ci_hi": 1 - p.rel_ci[0],
                    }
                )
                print(
                    f"{best} / {a} ({col}): {rows[-1]['ratio']:.3f} [{rows[-1]['ci_lo']:.3f}, {rows[-1]['ci_hi']:.3f}]"
                )
        pd.DataFrame(rows).to_csv(Path(args.out).joinpath("realistic_onpolicy_paired.csv"), index=False)
    else:
        print(f"no on-policy round beats {BASE_NET} on the selection episodes: the evaluation set is not flown")

    print(f"total {time.perf_counter() - t0:.0f} s")


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.realistic_onpolicy.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--base",
        required=True,
        type=Path,
        metavar="DIR",
        help="work folder with the datasets and models of `experiments.realistic_motor_estimates.run "
             "networks` (twelve-motion network: `experiments.realistic_history_length.run motions12`)",
    )
    ap.add_argument(
        "--work",
        required=True,
        type=Path,
        metavar="DIR",
        help="work folder for the on-policy datasets, models and episodes (created)",
    )
    ap.add_argument(
        "--out", type=Path, default=HERE_DIR, metavar="DIR", help="where its outputs go (default: %(default)s)"
    )
    ap.set_defaults(func=run)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
