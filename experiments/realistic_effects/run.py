"""How far are the learned models from the exact model on the realistic worlds; which effect costs most?

Datasets of 100 episodes x 27 drones of `realistic` and `realistic-random`, `mlp-paper` and `mlp-residual` with 4 past
commands trained by `TrainConfig.default`, MPPI with notebook 03's defaults on the evaluation set (seed 12345, 100
episodes), then ablations on `realistic` (20 episodes): the residual without history, and the analytical model on
PyBullet + aero with one effect at a time. Writes realistic_table1.csv and realistic_prediction.csv into --out and
realistic_ablation.csv into --recorded (the report reads it); datasets and models go into --work and are reused.
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent
RECORDED = HERE_DIR.parent / "recorded"


def run(args: argparse.Namespace) -> None:
    """Build (or reuse) the datasets and models, fly the rows and the ablations."""
    import dataclasses
    import time
    from pathlib import Path

    import pandas as pd
    import torch

    import quadmppi.evaluation.runner as R
    from quadmppi.control.mppi import MPPIConfig
    from quadmppi.core.io import atomic_write
    from quadmppi.core.threads import configure_threads
    from quadmppi.data.dataset import DatasetConfig, generate_dataset, load_dataset
    from quadmppi.learning.checkpoints import (
        get_model,
        load_model,  # noqa: E402
        save_model,
    )
    from quadmppi.learning.prediction import prediction_error
    from quadmppi.learning.training import TrainConfig, train_model
    from quadmppi.models.learned import MLPConfig
    from quadmppi.models.registry import physical_model
    from quadmppi.sim.effects import Battery, Effects, EstimateNoise, Latency, MotorLag, Wind
    from quadmppi.sim.physics import get_physics

    PHYS = ("realistic", "realistic-random")

    HISTORY = 4

    work = Path(args.work)

    SMOKE = args.smoke  # tiny sizes, to check the script runs (outputs in work_dir)

    HERE = work if SMOKE else Path(args.out)
    REC = work if SMOKE else Path(args.recorded)

    N_DATA, N_DRONES, N_EVAL, N_ABL = (10, 4, 2, 2) if SMOKE else (100, 27, 100, 20)

    data, models = work / "data", work / "models"

    models.mkdir(parents=True, exist_ok=True)

    configure_threads()

    torch.set_flush_denormal(True)

    t0 = time.perf_counter()

    def log(msg: str) -> None:
        """Print msg with the seconds since the start."""
        print(f"[{time.perf_counter() - t0:6.0f} s] {msg}", flush=True)

    def train_cfg(kind: str) -> TrainConfig:
        """Notebook 02's training settings (tiny in smoke mode)."""
        cfg = TrainConfig.default(kind)
        return dataclasses.replace(cfg, epochs=1, rollout_iters=3 if cfg.rollout_steps else 0) if SMOKE else cfg

    def model_cfg(kind: str, history: int = HISTORY) -> MLPConfig:
        """The model's default config; mlp-residual with ``history`` past commands."""
        base = MLPConfig.default(kind)
        return dataclasses.replace(base, history=history) if kind == "mlp-residual" else base

    pred_rows = []

    for ph in PHYS:
        path = data / f"{ph}.parquet"
        if not path.exists():
            generate_dataset(
                DatasetConfig(physics=ph, n_episodes=N_DATA, n_drones=N_DRONES, seed=0), data, progress=False, workers=2
            )
        ds = load_dataset(path)
        log(f"{ph}: dataset {len(ds.df)} rows")
        for kind in ("mlp-paper", "mlp-residual"):
            ck = models / f"{ph}-{kind}.pt"
            if not ck.exists():
                cfg = train_cfg(kind)
                net, hist = train_model(kind, ds, cfg, model_cfg(kind), progress=False)
                save_model(ck, net, ds, cfg, hist)
                log(f"{ph}: trained {kind}")
        test = ds.split("test")
        cand = {k: get_model(ph, k, models, data) for k in ("mlp-paper", "mlp-residual")}
        cand["analytical"] = physical_model("analytical", ph)
        if get_physics(ph).has_oracle:
            cand["oracle"] = physical_model("oracle", ph)
        for name, m in cand.items():
            pred_rows.append(prediction_error(m, test).assign(physics=ph, model=name))

    pred = pd.concat(pred_rows, ignore_index=True)

    atomic_write(HERE / "realistic_prediction.csv", lambda t: pred.to_csv(t, index=False))

    log(
        "prediction error (m) at each horizon:\n"
        + pred.pivot_table(index=["physics", "model"], columns="horizon_s", values="pos_err_m").round(4).to_string()
    )

    # notebook 03's defaults when measured (the 2026-12-14 run; before the slope of docs/decisions.md,
    # "The estimate's velocity slope")
    cfg = MPPIConfig(
        K=512, T=16, sigma=0.01, ess=20.0, nominal="feedforward", noise_rho=0.8, du_weight=2.4, error_gain=0.5
    )

    setups = R.table_setups(PHYS, ["controlled"])

    episodes, times = R.run_table(
        setups,
        lambda ph, name: get_model(ph, name, models, data),
        N_EVAL,
        cfg,
        seed=12345,
        compile=True,
        progress=False,
    )

    table = R.summarize(episodes)

    atomic_write(HERE / "realistic_table1.csv", lambda t: table.to_csv(t, index=False))

    atomic_write(work / "realistic_episodes.parquet", episodes.to_parquet)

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

    # ablations on `realistic`, 20 episodes of the same set
    trajs, _ = R.task_set_trajectories("eval", N_ABL, 12345, "realistic")

    rows = []

    ph = get_physics("realistic")

    ds = load_dataset(data / "realistic.parquet")

    h0 = models / "realistic-mlp-residual-h0.pt"

    if not h0.exists():
        net, hist = train_model(
            "mlp-residual", ds, train_cfg("mlp-residual"), model_cfg("mlp-residual", 0), progress=False
        )
        save_model(h0, net, ds, train_cfg("mlp-residual"), hist)

    for name, m in {
        "mlp-residual (4 commands)": get_model("realistic", "mlp-residual", models, data),
        "mlp-residual (no history)": load_model(h0),
        "analytical": physical_model("analytical", ph),
    }.items():
        d = R.evaluate(ph, "mppi", trajs, model=m, mppi_cfg=cfg, progress=False, compile=True).episodes
        rows.append({"world": "realistic", "model": name, **d[["pos_err", "rot_err", "crashed", "du_mean"]].mean()})
        log(f"ablation {rows[-1]}")

    one = {
        "motor lag": Effects(motor=MotorLag()),
        "latency": Effects(latency=Latency()),
        "battery sag": Effects(battery=Battery()),
        "wind": Effects(wind=Wind()),
        "estimate noise": Effects(estimate=EstimateNoise()),
    }

    for name, fx in one.items():
        world = dataclasses.replace(ph, name=f"realistic-only-{name.replace(' ', '-')}", effects=fx)
        for ctrl in ("pid", "mppi"):
            d = R.evaluate(
                world,
                ctrl,
                trajs,
                model=physical_model("analytical", ph) if ctrl == "mppi" else None,
                mppi_cfg=cfg,
                progress=False,
                compile=True,
            ).episodes
            rows.append(
                {
                    "world": f"PyBullet + aero + {name} only",
                    "model": "analytical" if ctrl == "mppi" else "PID",
                    **d[["pos_err", "rot_err", "crashed", "du_mean"]].mean(),
                }
            )
            log(f"ablation {rows[-1]}")

    atomic_write(REC / "realistic_ablation.csv", lambda t: pd.DataFrame(rows).to_csv(t, index=False))

    log("done")


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.realistic_effects.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--work",
        required=True,
        type=Path,
        metavar="DIR",
        help="work folder for the datasets, models and episodes (created; reused when present)",
    )
    ap.add_argument(
        "--smoke", action="store_true", help="tiny sizes, to check that the script runs (outputs into --work)"
    )
    ap.add_argument(
        "--out", type=Path, default=HERE_DIR, metavar="DIR", help="where its outputs go (default: %(default)s)"
    )
    ap.add_argument(
        "--recorded",
        type=Path,
        default=RECORDED,
        metavar="DIR",
        help="where the files the report reads go (default: %(default)s)",
    )
    ap.set_defaults(func=run)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
