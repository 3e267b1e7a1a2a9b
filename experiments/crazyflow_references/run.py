"""MPPI against crazyflow's own controller on references of the kind crazyflow's examples fly.

A 1 m/s circle of radius 1 m, a figure-8 (1:2 Lissajous, 1 m × 0.5 m) whose speed peaks near 2 m/s, and a 1 m
rest-to-rest step in 1.5 s, each at 1 m height, flown in the crazyflow world by our PID (240 Hz attitude loop), MPPI
with the identified actuator (EXTENDED_MPPI; three MPPI seeds, each its own episode) and crazyflow's own Mellinger
position controller. The actuator is fitted as in experiments/lag_survival (its dataset in --work is reused).
Writes references.csv into --out.
"""

from __future__ import annotations

import argparse
from pathlib import Path

HERE = Path(__file__).parent


def references() -> dict[str, object]:
    """The three references by name."""
    import numpy as np

    from quadmppi.tasks.trajectories import Line, SineCurve

    start = (0.0, 0.0, 1.0)
    return {
        "circle 1 m/s": SineCurve(start, ((1.0, 1.0, 0.0),), (1.0,), ((np.pi / 2, 0.0, 0.0),), speed=1.0, laps=1.0),
        "figure-8 to 2 m/s": SineCurve(start, ((1.0, 0.0, 0.0), (0.0, 0.5, 0.0)), (1.0, 2.0),
                                       ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), speed=1.3, laps=1.0),
        "step 1 m": Line(start, (1.0, 0.0, 1.0), speed=1.0 / 1.5, hold=1.0),
    }


def run(args: argparse.Namespace) -> None:
    """Fit the actuator, fly every reference with every controller, write the table."""
    from dataclasses import replace

    import numpy as np
    import pandas as pd

    import quadmppi.evaluation.runner as R
    from experiments.lag_survival.run import own_controller_episodes
    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.core.io import atomic_write
    from quadmppi.core.params import DT_CTRL
    from quadmppi.core.threads import configure_threads
    from quadmppi.data.dataset import DatasetConfig, generate_dataset, load_dataset
    from quadmppi.learning.identify import identified_model, identify_actuator
    from quadmppi.sim import get_physics
    from quadmppi.sim.crazyflow import fly_own_controller
    from quadmppi.tasks.trajectories import stack_samples

    configure_threads()
    ph, work, out = "crazyflow", Path(args.work), Path(args.out)
    path = work / "data" / f"{ph}.parquet"
    if not path.exists():
        generate_dataset(DatasetConfig(ph, n_episodes=10), work / "data", progress=False)
    train = load_dataset(path).split("train")
    fit = identify_actuator(train[train.episode.isin(sorted(train.episode.unique())[:10])], get_physics(ph).params)
    model = identified_model(fit, get_physics(ph).params)
    rows = []
    for name, tr in references().items():
        peak = float(np.linalg.norm(stack_samples([tr], np.arange(0, tr.duration, DT_CTRL)).vel, axis=-1).max())
        flown = [("PID", R.evaluate(ph, "pid", [tr], progress=False).episodes)]
        flown += [(f"MPPI · identified, seed {s}", R.evaluate(ph, "mppi", [tr], model=model, progress=False,
                                                               mppi_cfg=replace(EXTENDED_MPPI, seed=s),
                                                               compile=True).episodes) for s in range(3)]
        flown.append(("crazyflow's Mellinger", own_controller_episodes([tr], fly_own_controller)))
        for who, e in flown:
            rows.append({"reference": name, "peak speed (m/s)": peak, "controller": who,
                         "position error (m)": float(e.pos_err.iloc[0]), "crashed": bool(e.crashed.iloc[0])})
            print(f"{name}: {who}: {rows[-1]['position error (m)']:.4f} m"
                  + (" (crashed)" if rows[-1]["crashed"] else ""), flush=True)
    table = pd.DataFrame(rows)
    atomic_write(out / "references.csv", lambda p: table.to_csv(p, index=False))


def main() -> None:
    """Parse the arguments and run."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--work", required=True, help="folder for crazyflow's dataset (lag_survival's is reused)")
    ap.add_argument("--out", default=str(HERE), help="where references.csv goes (default: this folder)")
    run(ap.parse_args())


if __name__ == "__main__":
    main()
