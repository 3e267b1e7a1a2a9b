"""Does an ensemble of residual networks fly `realistic-random` better than one network?

Small scale: a 20 x 9-drone dataset, five mlp-residual networks with 4 past commands (seeds 0-4) and their mean
(this folder's `ensemble.py`), prediction error and the members' spread, 8 tasks of seed 777 with the PID and MPPI.
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent


def run(args: argparse.Namespace) -> None:
    """Build the small dataset, train the members, compare ensemble and member."""
    import time
    from dataclasses import replace

    import torch

    import quadmppi.evaluation.runner as R
    from experiments.realistic_ensemble.ensemble import ResidualEnsemble
    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.core.params import DT_CTRL
    from quadmppi.data.dataset import DatasetConfig, generate_dataset, load_dataset
    from quadmppi.learning.prediction import prediction_error
    from quadmppi.learning.training import TrainConfig, train_model, windows
    from quadmppi.models.learned import MLPConfig
    from quadmppi.models.registry import physical_model

    torch.set_num_threads(2)

    t0 = time.time()

    ph = "realistic-random"

    out = str(args.work)

    ds = load_dataset(
        generate_dataset(DatasetConfig(physics=ph, n_episodes=20, n_drones=9, seed=0), out, progress=False, workers=2)
    )

    print("dataset rows", len(ds.df), f"{time.time() - t0:.0f}s", flush=True)

    members = []

    for seed in range(5):
        m, _ = train_model(
            "mlp-residual",
            ds,
            replace(TrainConfig.default("mlp-residual"), seed=seed),
            MLPConfig(kind="mlp-residual", batch_norm=False, history=4),
            progress=False,
        )
        members.append(m)
        print(f"trained member {seed}", f"{time.time() - t0:.0f}s", flush=True)

    models = {"analytical": physical_model("analytical", ph)} | {f"member {i}": m for i, m in enumerate(members)}

    models["ensemble of 5"] = ResidualEnsemble(members)

    test = ds.split("test")

    for n, m in models.items():
        pe = prediction_error(m, test)
        print(
            "prediction pos err (m) by horizon", n, pe.set_index("horizon_s").pos_err_m.round(4).to_dict(), flush=True
        )

    # is the members' disagreement a sign of the ensemble's error? 0.5 s open-loop windows of the test split
    k = round(0.5 / DT_CTRL)

    xs, us = windows(test, k, stride=round(0.5 / DT_CTRL), model=members[0])

    with torch.no_grad():
        pos = torch.stack([m.rollout(xs[:, 0], us)[:, k, 0:3] for m in members])  # (5, windows, 3)

    spread = pos.std(0, correction=0).norm(dim=-1)

    err = (pos.mean(0) - xs[:, k, 0:3]).norm(dim=-1)

    rho = torch.corrcoef(torch.stack([a.argsort().argsort().double() for a in (spread, err)]))[0, 1].item()

    print(
        f"0.5 s windows {len(xs)}: members' spread {spread.mean():.4f} m vs the ensemble's error {err.mean():.4f} m "
        f"(ratio {spread.mean() / err.mean():.2f}); Spearman correlation spread–error {rho:.2f}",
        flush=True,
    )

    trajs = [t.trajectory() for t in R.eval_tasks(8, seed=777)]

    d = R.evaluate(ph, "pid", trajs, progress=False).episodes

    print(
        "eval pid",
        f"pos={d.pos_err.mean():.4f} rot={d.rot_err.mean():.4f} crash={d.crashed.mean():.2f} du={d.du_mean.mean():.1f}",
        flush=True,
    )

    per_episode = {}

    for n in ("analytical", "member 0", "ensemble of 5"):
        r = R.evaluate(
            ph,
            "mppi",
            trajs,
            model=models[n].for_inference() if n != "analytical" else models[n],
            mppi_cfg=EXTENDED_MPPI,
            progress=False,
        )
        d = r.episodes
        per_episode[n] = d.pos_err.to_numpy()
        print(
            "eval mppi",
            n,
            f"pos={d.pos_err.mean():.4f} rot={d.rot_err.mean():.4f} crash={d.crashed.mean():.2f} "
            f"du={d.du_mean.mean():.1f} wall={r.wall_s:.0f}",
            flush=True,
        )

    diff = per_episode["member 0"] - per_episode["ensemble of 5"]

    print("paired member 0 − ensemble per episode (m):", diff.round(4).tolist(), f"mean {diff.mean():.4f}")

    print("total", f"{time.time() - t0:.0f}s")


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.realistic_ensemble.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--work",
        required=True,
        type=Path,
        metavar="DIR",
        help="work folder for the dataset and models (created; reused when present)",
    )
    ap.set_defaults(func=run)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
