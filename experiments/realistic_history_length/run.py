"""How much of its recent past (commands, measured motions) should the residual network see on the realistic worlds?

`motions`: new 100 x 27-drone datasets of both worlds, `mlp-paper`, the residual with 4 past commands and with 4
commands + 4 motions trained on the noisy inputs, flown on the evaluation set (seed 12345, 100 episodes) and paired.
`motions8`: the residual with 4 commands + 8 motions on the same datasets and episodes. `motions12`: 4 commands + 12
motions on `realistic-random`, chosen against the 8-motion network on 32 episodes of seed 777, then the evaluation
set. `motions` and `motions8` write their tables into --out (by default this folder).
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent


def run_motions(args: argparse.Namespace) -> None:
    """Build (or reuse) the datasets and networks and fly their Table 1 rows, paired."""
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
    from quadmppi.sim.physics import get_physics

    PHYS = ("realistic", "realistic-random")

    work = Path(args.work)

    SMOKE = args.smoke  # tiny sizes, to check the script runs (outputs in work_dir)

    HERE = work if SMOKE else Path(args.out)

    N_DATA, N_DRONES, N_EVAL = (6, 4, 2) if SMOKE else (100, 27, 100)

    data, models = work / "data", work / "models"

    models.mkdir(parents=True, exist_ok=True)

    configure_threads()

    torch.set_flush_denormal(True)

    t0 = time.perf_counter()

    VARIANTS = {  # name: (kind, model config, training config)
        "mlp-paper": ("mlp-paper", MLPConfig.default("mlp-paper"), TrainConfig.default("mlp-paper")),
        "mlp-residual-commands": (
            "mlp-residual",
            MLPConfig(kind="mlp-residual", batch_norm=False, history=4),
            TrainConfig.default("mlp-residual"),
        ),
        "mlp-residual-motions": (
            "mlp-residual",
            MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=4),
            dataclasses.replace(TrainConfig.default("mlp-residual"), input_noise=True),
        ),
    }

    def log(msg: str) -> None:
        """Print msg with the seconds since the start."""
        print(f"[{time.perf_counter() - t0:6.0f} s] {msg}", flush=True)

    def tiny(cfg: TrainConfig) -> TrainConfig:
        """The training config, cut to one epoch and 3 fine-tuning steps in smoke mode."""
        return dataclasses.replace(cfg, epochs=1, rollout_iters=3 if cfg.rollout_steps else 0) if SMOKE else cfg

    pred_rows = []

    for ph in PHYS:
        path = data / f"{ph}.parquet"
        if not path.exists():
            generate_dataset(
                DatasetConfig(physics=ph, n_episodes=N_DATA, n_drones=N_DRONES, seed=0), data, progress=False, workers=2
            )
        ds = load_dataset(path)
        log(f"{ph}: dataset {len(ds.df)} rows")
        for name, (kind, mcfg, tcfg) in VARIANTS.items():
            ck = models / f"{ph}-{name}.pt"
            if not ck.exists():
                net, hist = train_model(kind, ds, tiny(tcfg), mcfg, progress=False)
                save_model(ck, net, ds, tiny(tcfg), hist)
                log(f"{ph}: trained {name} ({len(hist)} epochs / blocks)")
        test = ds.split("test")
        cand = {n: load_model(models / f"{ph}-{n}.pt", ds.hash) for n in VARIANTS}
        cand["analytical"] = physical_model("analytical", ph)
        if get_physics(ph).has_oracle:
            cand["oracle"] = physical_model("oracle", ph)
        for name, m in cand.items():
            pred_rows.append(prediction_error(m, test).assign(physics=ph, model=name))

    pred = pd.concat(pred_rows, ignore_index=True)

    atomic_write(HERE / "realistic_motion_prediction.csv", lambda t: pred.to_csv(t, index=False))

    log(
        "prediction error (m) at each horizon:\n"
        + pred.pivot_table(index=["physics", "model"], columns="horizon_s", values="pos_err_m").round(4).to_string()
    )

    def get(ph: str, name: str) -> torch.nn.Module:
        """A model of a world by setup name: the physical ones built, the learned ones from work_dir."""
        if name in ("analytical", "oracle"):
            return physical_model(name, ph)
        return load_model(models / f"{ph}-{name}.pt", load_dataset(data / f"{ph}.parquet").hash)

    setups = []

    for ph in PHYS:
        setups.append(R.Setup(ph, "none", "pid", "none"))
        names = ["analytical", *VARIANTS] + (["oracle"] if get_physics(ph).has_oracle else [])
        setups += [R.Setup(ph, n, "mppi", "controlled") for n in names]

    episodes, times = R.run_table(
        setups, get, N_EVAL, EXTENDED_MPPI, seed=12345, compile=True, progress=False, executor="processes"
    )

    atomic_write(work / "realistic_motion_episodes.parquet", episodes.to_parquet)

    table = R.summarize(episodes)

    atomic_write(HERE / "realistic_motion_table1.csv", lambda t: table.to_csv(t, index=False))

    log(
        "Table 1:\n"
        + table[
            [
                "physics",
                "model",
                "controller",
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
        pairs = [
            ("analytical", "mlp-residual-motions"),
            ("mlp-residual-commands", "mlp-residual-motions"),
            ("none", "mlp-residual-motions"),
        ] + ([("oracle", "mlp-residual-motions")] if ph == "realistic" else [])
        for a, b in pairs:
            for metric in ("pos_err", "rot_err"):
                r = paired_from_episodes(episodes, ph, a, b, metric=metric, n_boot=5000)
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
                        "diff_ci_lo": r.diff_ci[0],
                        "diff_ci_hi": r.diff_ci[1],
                    }
                )

    paired = pd.DataFrame(rows)

    atomic_write(HERE / "realistic_motion_paired.csv", lambda t: paired.to_csv(t, index=False))

    log("paired (b against a, bootstrap 5000):\n" + paired.round(4).to_string())


def run_motions8(args: argparse.Namespace) -> None:
    """Train (or reuse) the 8-motion network and fly it on the episodes of `motions`, paired."""
    import dataclasses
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
    from quadmppi.learning.training import TrainConfig, train_model
    from quadmppi.models.learned import MLPConfig

    PHYS = ("realistic", "realistic-random")

    NAME = "mlp-residual-motions8"

    work = Path(args.work)

    data, models = work / "data", work / "models"

    configure_threads()

    torch.set_flush_denormal(True)

    t0 = time.perf_counter()

    mcfg = MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=8)

    tcfg = dataclasses.replace(TrainConfig.default("mlp-residual"), input_noise=True)

    for ph in PHYS:
        ck = models / f"{ph}-{NAME}.pt"
        if not ck.exists():
            ds = load_dataset(data / f"{ph}.parquet")
            net, hist = train_model("mlp-residual", ds, tcfg, mcfg, progress=False)
            save_model(ck, net, ds, tcfg, hist)
            print(f"[{time.perf_counter() - t0:5.0f} s] {ph}: trained {NAME}", flush=True)

    setups = [R.Setup(ph, NAME, "mppi", "controlled") for ph in PHYS]

    def get(ph: str, name: str) -> torch.nn.Module:
        """The learned model of a world from the work folder, checked against its dataset."""
        return load_model(models / f"{ph}-{name}.pt", load_dataset(data / f"{ph}.parquet").hash)

    new, _ = R.run_table(
        setups, get, 100, EXTENDED_MPPI, seed=12345, compile=True, progress=False, executor="processes"
    )

    episodes = pd.concat([pd.read_parquet(work / "realistic_motion_episodes.parquet"), new], ignore_index=True)

    atomic_write(work / "realistic_motion8_episodes.parquet", episodes.to_parquet)

    table = R.summarize(new)

    atomic_write(Path(args.out) / "realistic_motion8_table1.csv", lambda t: table.to_csv(t, index=False))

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
        others = ("analytical", "mlp-residual-commands", "mlp-residual-motions", "none")
        for a in others + (("oracle",) if ph == "realistic" else ()):
            for metric in ("pos_err", "rot_err"):
                r = paired_from_episodes(episodes, ph, a, NAME, metric=metric, n_boot=5000)
                rows.append(
                    {
                        "physics": ph,
                        "a": a,
                        "b": NAME,
                        "metric": metric,
                        "mean_a": r.mean_a,
                        "mean_b": r.mean_b,
                        "ratio_b_over_a": r.mean_b / r.mean_a,
                        "ratio_ci_lo": 1 - r.rel_ci[1],
                        "ratio_ci_hi": 1 - r.rel_ci[0],
                    }
                )

    paired = pd.DataFrame(rows)

    atomic_write(Path(args.out) / "realistic_motion8_paired.csv", lambda t: paired.to_csv(t, index=False))

    print(paired.round(4).to_string())

    print(f"total {time.perf_counter() - t0:.0f} s")


def run_motions12(args: argparse.Namespace) -> None:
    """Train (or reuse) the 12-motion network, the selection against the 8-motion one, then the evaluation set."""
    import dataclasses
    import time
    from pathlib import Path

    import pandas as pd
    import torch

    import quadmppi.evaluation.runner as R
    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.core.threads import configure_threads
    from quadmppi.data.dataset import load_dataset
    from quadmppi.evaluation.stats import paired_from_episodes
    from quadmppi.learning.checkpoints import load_model, save_model
    from quadmppi.learning.prediction import prediction_error
    from quadmppi.learning.training import TrainConfig, train_model
    from quadmppi.models.learned import MLPConfig

    PH, NEW, OLD = "realistic-random", "motions12", "motions8"

    work = Path(args.work)

    configure_threads()

    torch.set_flush_denormal(True)

    t0 = time.perf_counter()

    ds = load_dataset(work / "data" / f"{PH}.parquet")

    ck = work / "models" / f"{PH}-{NEW}.pt"

    if not ck.exists():
        tcfg = dataclasses.replace(TrainConfig.default("mlp-residual"), input_noise=True)
        net, hist = train_model(
            "mlp-residual",
            ds,
            tcfg,
            MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=12),
            progress=False,
        )
        save_model(ck, net, ds, tcfg, hist)
        print(f"[{time.perf_counter() - t0:5.0f} s] trained {NEW}", flush=True)

    pe = prediction_error(load_model(ck, ds.hash), ds.split("test"))

    print(f"{NEW}: prediction pos err (m)", pe.set_index("horizon_s").pos_err_m.round(4).to_dict(), flush=True)

    def get(ph: str, name: str) -> torch.nn.Module:
        """A learned model of the world from the work folder."""
        return load_model(work / "models" / f"{ph}-{name}.pt", ds.hash)

    setups = [R.Setup(PH, m, "mppi", "controlled") for m in (OLD, NEW)]

    sel, _ = R.run_table(setups, get, 32, EXTENDED_MPPI, seed=777, compile=True, progress=False, executor="processes")

    mean = sel.groupby("model").pos_err.mean()

    print(
        f"[{time.perf_counter() - t0:5.0f} s] selection (32 episodes of seed 777):",
        sel.groupby("model")[["pos_err", "rot_err", "crashed"]].mean().round(4).to_dict("index"),
        flush=True,
    )

    if mean[NEW] < mean[OLD]:
        new, _ = R.run_table(
            setups[1:], get, 100, EXTENDED_MPPI, seed=12345, compile=True, progress=False, executor="processes"
        )
        eps = pd.concat([pd.read_parquet(work / "realistic_rows_episodes.parquet"), new], ignore_index=True)
        print(
            R.summarize(new)[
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
        print("crashed episodes:", new.episode[new.crashed].tolist())
        for a in (OLD, "analytical", "none"):
            r = paired_from_episodes(eps, PH, a, NEW, n_boot=5000)
            print(f"{NEW} / {a}: {r.mean_b / r.mean_a:.3f} [{1 - r.rel_ci[1]:.3f}, {1 - r.rel_ci[0]:.3f}]")
    else:
        print(f"{NEW} not better on the selection episodes: the evaluation set is not flown")

    print(f"total {time.perf_counter() - t0:.0f} s")


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.realistic_history_length.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = ap.add_subparsers(dest="part", required=True)
    p = sub.add_parser(
        "motions",
        help="datasets, the 4-command and 4-motion networks, their rows",
        description="datasets, the 4-command and 4-motion networks, their rows",
    )
    p.add_argument(
        "--work",
        required=True,
        type=Path,
        metavar="DIR",
        help="work folder for the datasets, models and episodes (created; reused when present)",
    )
    p.add_argument(
        "--smoke", action="store_true", help="tiny sizes, to check that the script runs (outputs into --work)"
    )
    p.add_argument(
        "--out", type=Path, default=HERE_DIR, metavar="DIR", help="where its outputs go (default: %(default)s)"
    )
    p.set_defaults(func=run_motions)
    p = sub.add_parser(
        "motions8",
        help="the 8-motion network on the episodes of `motions`",
        description="the 8-motion network on the episodes of `motions`",
    )
    p.add_argument(
        "--work",
        required=True,
        type=Path,
        metavar="DIR",
        help="work folder with the datasets, models and episodes of `experiments.realistic_history_length.run motions`",
    )
    p.add_argument(
        "--out", type=Path, default=HERE_DIR, metavar="DIR", help="where its outputs go (default: %(default)s)"
    )
    p.set_defaults(func=run_motions8)
    p = sub.add_parser(
        "motions12",
        help="the 12-motion network on realistic-random",
        description="the 12-motion network on realistic-random",
    )
    p.add_argument(
        "--work",
        required=True,
        type=Path,
        metavar="DIR",
        help="work folder with the datasets and 8-motion networks of `experiments.realistic_motor_estimates.run`",
    )
    p.set_defaults(func=run_motions12)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
