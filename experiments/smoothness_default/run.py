"""Which MPPI setting makes the commands smoother (|du| <= 2x the PID's) at the least cost in error?

Flies one MPPI setting per variant (`name:field=value,...`) on Table 1's tuning set or the generalisation tune half.
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent


def run(args: argparse.Namespace) -> None:
    """Fly each variant on the chosen task set."""
    from dataclasses import replace

    import pandas as pd
    import torch

    import quadmppi.evaluation.runner as R
    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.learning.checkpoints import get_model

    torch.set_num_threads(2)

    torch.set_flush_denormal(True)

    models_dir, data_dir, task_set, n = args.models, args.data, args.task_set, args.n

    physics, names = args.physics.split(","), args.names.split(",")

    variants = {"base": {}}

    for arg in args.variants:
        label, kv = arg.split(":")
        variants[label] = {k: int(v) if v.isdigit() else float(v) for k, v in (p.split("=") for p in kv.split(";"))}

    for ph in physics:
        trajs, cols = R.task_set_trajectories(task_set, n, 54321, ph)
        fam = pd.Series(cols["task"])
        pid = R.evaluate(ph, "pid", trajs, progress=False).episodes
        gp = pid.pos_err.groupby(fam).mean()
        print(
            f"{ph} PID err {pid.pos_err.mean():.5f} du {pid.du_mean.mean():.1f} crash {pid.crashed.mean():.2f} | "
            + " ".join(f"{k}:{v:.4f}" for k, v in gp.items()),
            flush=True,
        )
        for name in names:
            model = get_model(ph, name, models_dir, data_dir)
            for label, kw in variants.items():
                e = R.evaluate(
                    ph, "mppi", trajs, model=model, mppi_cfg=replace(EXTENDED_MPPI, **kw), compile=True, progress=False
                ).episodes
                ok = ~(e.crashed.to_numpy() | pid.crashed.to_numpy())
                g = e.pos_err.groupby(fam).mean()
                print(
                    f"  {ph} {name} {label}: err {e.pos_err.mean():.5f} rot {e.rot_err.mean():.4f} "
                    f"du {e.du_mean.mean():.1f} ratio {e.du_mean.mean() / pid.du_mean.mean():.3f} "
                    f"ok-ratio {e.du_mean[ok].mean() / pid.du_mean[ok].mean():.3f} crash {e.crashed.mean():.2f} | "
                    + " ".join(f"{k}:{v:.4f}{'*' if v > gp[k] else ''}" for k, v in g.items()),
                    flush=True,
                )


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.smoothness_default.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--models",
        required=True,
        metavar="DIR",
        help="models folder of a report build (`make report`: its models/ and data/ folders)",
    )
    ap.add_argument(
        "--data",
        required=True,
        metavar="DIR",
        help="data folder of a report build (`make report`: its models/ and data/ folders)",
    )
    ap.add_argument(
        "task_set", choices=("eval", "gen-tune"), help="Table 1's tuning set or the generalisation tune half"
    )
    ap.add_argument("n", type=int, help="episodes")
    ap.add_argument("physics", help="comma-separated physics")
    ap.add_argument("names", help="comma-separated models")
    ap.add_argument("variants", nargs="*", help="name:field=value,... (MPPIConfig fields)")
    ap.set_defaults(func=run)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
