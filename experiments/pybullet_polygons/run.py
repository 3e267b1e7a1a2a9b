"""Is MPPI's model or its controller the limit on the `pybullet` polygons?

The generalisation set's polygons (12 per half): PID, MPPI with the analytical model, and MPPI with the analytical
model plus PyBullet's damping law. Needs no datasets or models.
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent


def run(args: argparse.Namespace) -> None:
    """Fly the polygons with the three controllers."""
    from dataclasses import replace

    import torch

    import quadmppi.evaluation.runner as R
    from quadmppi.control.mppi import MPPIConfig
    from quadmppi.core.params import cf2x
    from quadmppi.models.analytical import AnalyticalModel

    torch.set_num_threads(2)

    torch.set_flush_denormal(True)

    cfg = MPPIConfig(
        K=512, T=16, sigma=0.01, ess=20.0, nominal="feedforward", noise_rho=0.8, du_weight=2.4, error_gain=0.5
    )

    runs = {
        "analytical": (AnalyticalModel(cf2x()), cfg),
        "analytical, velocity slope": (AnalyticalModel(cf2x()), replace(cfg, error_slope=0.02)),
        "analytical+damping": (AnalyticalModel(cf2x(), effects=("damping",)), cfg),
    }

    for half in ("tune", "report"):
        trajs, cols = R.task_set_trajectories("gen-" + half, 50, 0, "pybullet")
        polygons = [tr for tr, task in zip(trajs, cols["task"], strict=True) if task == "polygon"]
        pid = R.evaluate("pybullet", "pid", polygons, progress=False).episodes
        line = [f"gen-{half}: {len(polygons)} polygons, PID {pid.pos_err.mean():.5f} m (rot {pid.rot_err.mean():.4f})"]
        for name, (model, c) in runs.items():
            e = R.evaluate("pybullet", "mppi", polygons, model=model, mppi_cfg=c, compile=True, progress=False).episodes
            line.append(f"MPPI {name} {e.pos_err.mean():.5f} m (rot {e.rot_err.mean():.4f})")
        print("; ".join(line), flush=True)


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.pybullet_polygons.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.set_defaults(func=run)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
