"""Do motor-speed estimates (first-order filters of the commands) close the gap to the exact model?

Default part: new 100 x 27-drone datasets of both worlds (per-drone streams), the 8-motion residual with and without
a bank of motor-speed estimates (tau 30 / 60 / 120 ms), prediction error, a selection on 32 episodes of seed 777,
then analytical, both networks and (on `realistic`) the oracle on the evaluation set, paired. `rows`: the 240 Hz PID
and `mlp-paper` on the same datasets and episodes, one table of every realistic row. Both write their tables into
--out (by default this folder).
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent


def run_networks(args: argparse.Namespace) -> None:
    """Build (or reuse) the datasets and networks, select per world, fly the evaluation set."""
    import dataclasses
    import time
    from pathlib import Path

    import pandas as pd
    import torch

    import quadmppi.evaluation.runner as R
    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.core.io import atomic_write
    from quadmppi.core.threads import configure_threads
    from quadmppi.data.dataset import DatasetConfig, generate_dataset, load_dataset
    from quadmppi.evaluation.stats import paired_from_episodes
    from quadmppi.learning.checkpoints import load_model, save_model
    from quadmppi.learning.prediction import prediction_error
    from quadmppi.learning.training import TrainConfig, train_model
    from quadmppi.models.learned import MLPConfig
    from quadmppi.models.registry import physical_model

    PHYS = ("realistic", "realistic-random")

    NETS = {
        "motions8": MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=8),
        "motions8-motors": MLPConfig(
            kind="mlp-residual", batch_norm=False, history=4, state_history=8, motor_taus=(0.03, 0.06, 0.12)
        ),
    }

    HERE = Path(args.out)

    work = Path(args.work)

    configure_threads()

    torch.set_flush_denormal(True)

    t0 = time.perf_counter()

    def log(msg: str) -> None:
        """Print msg after the seconds since the start."""
        print(f"[{time.perf_counter() - t0:5.0f} s] {msg}", flush=True)

    tcfg = dataclasses.replace(TrainConfig.default("mlp-residual"), input_noise=True)

    pred = []

    for ph in PHYS:
        path = work / "data" / f"{ph}.parquet"
        if not path.exists():
            generate_dataset(
                DatasetConfig(physics=ph, n_episodes=100, n_drones=27, seed=0), work / "data", progress=False, workers=2
            )
        ds = load_dataset(path)
        log(f"{ph}: dataset {len(ds.df)} rows, {ds.hash[:12]}")
        for name, mcfg in NETS.items():
            ck = work / "models" / f"{ph}-{name}.pt"
            if not ck.exists():
                net, hist = train_model("mlp-residual", ds, tcfg, mcfg, progress=False)
                save_model(ck, net, ds, tcfg, hist)
                log(f"{ph}: trained {name}")
        test = ds.split("test")
        for name in ("analytical", *NETS, *(("oracle",) if ph == "realistic" else ())):
            m = (
                physical_model(name, ph)
                if name in ("analytical", "oracle")
                else load_model(work / "models" / f"{ph}-{name}.pt", ds.hash)
            )
            pred.append(prediction_error(m, test).assign(physics=ph, model=name))

    pred = pd.concat(pred, ignore_index=True)

    atomic_write(HERE / "realistic_motor_estimates_prediction.csv", lambda t: pred.to_csv(t, index=False))

    print(pred.pivot_table(index=["physics", "model"], columns="horizon_s", values="pos_err_m").round(4).to_string())

    def get(ph: str, name: str) -> torch.nn.Module:
        """The analytical / oracle model of a world, or a learned model from the work folder."""
        if name in ("analytical", "oracle"):
            return physical_model(name, ph)
        return load_model(work / "models" / f"{ph}-{name}.pt", load_dataset(work / "data" / f"{ph}.parquet").hash)

    sel_setups = [R.Setup(ph, m, "mppi", "controlled") for ph in PHYS for m in NETS]

    sel, _ = R.run_table(
        sel_setups, get, 32, EXTENDED_MPPI, seed=777, compile=True, progress=False, executor="processes"
    )

    sel_table = R.summarize(sel)

    atomic_write(HERE / "realistic_motor_estimates_select.csv", lambda t: sel_table.to_csv(t, index=False))

    chosen = {ph: min(NETS, key=lambda n: sel[(sel.physics == ph) & (sel.model == n)].pos_err.mean()) for ph in PHYS}

    log(f"selection (32 episodes of seed 777): {chosen}")

    print(sel_table[["physics", "model", "pos_err_mean", "rot_err_mean", "crash_rate", "du_mean"]].round(4).to_string())

    setups = [
        R.Setup(ph, m, "mppi", "controlled")
        for ph in PHYS
        for m in ("analytical", *NETS, *(("oracle",) if ph == "realistic" else ()))
    ]

    eps, _ = R.run_table(
        setups, get, 100, EXTENDED_MPPI, seed=12345, compile=True, progress=False, executor="processes"
    )

    atomic_write(work / "realistic_motor_estimates_episodes.parquet", eps.to_parquet)

    table = R.summarize(eps)

    atomic_write(HERE / "realistic_motor_estimates_table1.csv", lambda t: table.to_csv(t, index=False))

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

    rows = []

    for ph in PHYS:
        for a, b in [("motions8", "motions8-motors"), ("analytical", chosen[ph])] + (
            [("oracle", chosen[ph])] if ph == "realistic" else []
        ):
            for metric in ("pos_err", "rot_err"):
                r = paired_from_episodes(eps, ph, a, b, metric=metric, n_boot=5000)
                rows.append(
                    {
                        "physics": ph,
                        "a": a,
                        "b": b,
                        "metric": metric,
                        "mean_a": r.mean_a,
                        "mean_b": r.mean_b,
                        "ratio_b_over_a": r.mean_b / r.mean_a,
                        "ratio_ci_lo": 1 - r.rel_ci[1],
                        "ratio_ci_hi": 1 - r.rel_ci[0],
                        "chosen": chosen[ph],
                    }
                )

    paired = pd.DataFrame(rows)

    atomic_write(HERE / "realistic_motor_estimates_paired.csv", lambda t: paired.to_csv(t, index=False))

    print(paired.round(4).to_string())

    log("done")


def run_rows(args: argparse.Namespace) -> None:
    """Train (or reuse) mlp-paper, fly the PID and mlp-paper rows, one table of every realistic row."""
    import time
    from pathlib import Path

    import pandas as pd
    import torch

    import quadmppi.evaluation.runner as R
    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.core.io import atomic_write
    from quadmppi.core.threads import configure_threads
    from quadmppi.data.dataset import load_dataset
    from quadmppi.evaluation.stats import paired_from_episodes
    from quadmppi.learning.checkpoints import load_model, save_model
    from quadmppi.learning.prediction import prediction_error
    from quadmppi.learning.training import TrainConfig, train_model
    from quadmppi.models.learned import MLPConfig

    PHYS = ("realistic", "realistic-random")

    HERE = Path(args.out)

    work = Path(args.work)

    configure_threads()

    torch.set_flush_denormal(True)

    t0 = time.perf_counter()

    pred = [pd.read_csv(HERE / "realistic_motor_estimates_prediction.csv")]

    for ph in PHYS:
        ds = load_dataset(work / "data" / f"{ph}.parquet")
        ck = work / "models" / f"{ph}-mlp-paper.pt"
        if not ck.exists():
            tcfg = TrainConfig.default("mlp-paper")
            net, hist = train_model("mlp-paper", ds, tcfg, MLPConfig.default("mlp-paper"), progress=False)
            save_model(ck, net, ds, tcfg, hist)
            print(f"[{time.perf_counter() - t0:5.0f} s] {ph}: trained mlp-paper", flush=True)
        pred.append(prediction_error(load_model(ck, ds.hash), ds.split("test")).assign(physics=ph, model="mlp-paper"))

    pred = pd.concat(pred, ignore_index=True)

    atomic_write(HERE / "realistic_rows_prediction.csv", lambda t: pred.to_csv(t, index=False))

    print(pred.pivot_table(index=["physics", "model"], columns="horizon_s", values="pos_err_m").round(4).to_string())

    def get(ph: str, name: str) -> torch.nn.Module:
        """The paper's network of a world from the work folder."""
        return load_model(work / "models" / f"{ph}-{name}.pt", load_dataset(work / "data" / f"{ph}.parquet").hash)

    setups = [
        s for ph in PHYS for s in (R.Setup(ph, "none", "pid", "none"), R.Setup(ph, "mlp-paper", "mppi", "controlled"))
    ]

    new, _ = R.run_table(
        setups, get, 100, EXTENDED_MPPI, seed=12345, compile=True, progress=False, executor="processes"
    )

    eps = pd.concat([pd.read_parquet(work / "realistic_motor_estimates_episodes.parquet"), new], ignore_index=True)

    atomic_write(work / "realistic_rows_episodes.parquet", eps.to_parquet)

    order = {"none": 0, "analytical": 1, "mlp-paper": 2, "motions8": 3, "motions8-motors": 4, "oracle": 5}

    table = R.summarize(eps)

    table = table.sort_values(["physics", "model"], key=lambda c: c.map(order) if c.name == "model" else c)

    atomic_write(HERE / "realistic_rows_table1.csv", lambda t: table.to_csv(t, index=False))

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

    chosen = pd.read_csv(HERE / "realistic_motor_estimates_paired.csv").groupby("physics").chosen.first().to_dict()

    rows = []

    for ph in PHYS:
        for metric in ("pos_err", "rot_err"):
            r = paired_from_episodes(eps, ph, "none", chosen[ph], metric=metric, n_boot=5000)
            rows.append(
                {
                    "physics": ph,
                    "a": "none",
                    "b": chosen[ph],
                    "metric": metric,
                    "mean_a": r.mean_a,
                    "mean_b": r.mean_b,
                    "ratio_b_over_a": r.mean_b / r.mean_a,
                    "ratio_ci_lo": 1 - r.rel_ci[1],
                    "ratio_ci_hi": 1 - r.rel_ci[0],
                }
            )

    paired = pd.DataFrame(rows)

    atomic_write(HERE / "realistic_rows_paired.csv", lambda t: paired.to_csv(t, index=False))

    print(paired.round(4).to_string())

    print(f"total {time.perf_counter() - t0:.0f} s")


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.realistic_motor_estimates.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = ap.add_subparsers(dest="part", required=True)
    p = sub.add_parser(
        "networks",
        help="datasets, both networks per world, selection and evaluation",
        description="datasets, both networks per world, selection and evaluation",
    )
    p.add_argument(
        "--work",
        required=True,
        type=Path,
        metavar="DIR",
        help="work folder for the datasets, models and episodes (created; reused when present); later "
             "realistic experiments read it",
    )
    p.add_argument(
        "--out", type=Path, default=HERE_DIR, metavar="DIR", help="where its outputs go (default: %(default)s)"
    )
    p.set_defaults(func=run_networks)
    p = sub.add_parser(
        "rows",
        help="the PID and mlp-paper rows on the same episodes",
        description="the PID and mlp-paper rows on the same episodes",
    )
    p.add_argument(
        "--work",
        required=True,
        type=Path,
        metavar="DIR",
        help="work folder with the datasets, models and episodes of "
             "`experiments.realistic_motor_estimates.run networks`",
    )
    p.add_argument(
        "--out", type=Path, default=HERE_DIR, metavar="DIR", help="where its outputs go (default: %(default)s)"
    )
    p.set_defaults(func=run_rows)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
