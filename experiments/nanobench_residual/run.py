"""MPPI with the residual network trained on the calibrated world's simulated flights, on the held-out real streams.

The pipeline's recipe for a world it stages (``make report STAGED=1``: notebooks 01 and 02 for ``nanobench``): a
dataset of the ``nanobench`` world (``DatasetConfig``'s defaults, the pipeline's 100 episodes × 27 drones), the
mlp-residual trained on it (``learning.training.recipe``, the pipeline's epochs and 400 rollout steps); then notebook
06's MPPI (``evaluation.closed_loop.mppi_controller``, K 512) with that network on the held-out setpoint streams in
the calibrated world as notebook 06 refits it (its ``calibration.csv``), each flight with its battery
(``real.calibrate.nanobench_effects``), beside the firmware PID on the same flights in the same batch, paired as
notebook 06 pairs (``evaluation.closed_loop.paired_with_pid``). Writes ``metrics.csv`` (one row per flight and
controller, notebook 06's ``mppi_metrics`` columns) and ``paired.csv`` (its ``mppi_paired`` columns)
into --out.
"""

from __future__ import annotations

import argparse
from pathlib import Path

HERE = Path(__file__).parent
ROW = "mppi-sim-residual"


def run(args: argparse.Namespace) -> None:
    """Dataset, training, the flights; each step is skipped where its output is already in --work."""
    import time
    from dataclasses import replace

    import pandas as pd

    import quadmppi.evaluation.closed_loop as C
    from quadmppi.core.io import atomic_write
    from quadmppi.core.params import cf2x
    from quadmppi.core.threads import configure_threads
    from quadmppi.data.dataset import DatasetConfig, generate_dataset, load_dataset
    from quadmppi.learning.checkpoints import load_model, save_model
    from quadmppi.learning.training import recipe, train_model
    from quadmppi.real import flights as flight_data
    from quadmppi.real.calibrate import nanobench_effects, world_values
    from quadmppi.real.replay import MARGIN_S, replay
    from quadmppi.sim.nanobench import CALIBRATED

    configure_threads()
    t0 = time.perf_counter()
    work, out = Path(args.work), Path(args.out)
    (work / "data").mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    data = work / "data" / f"{C.WORLD}.parquet"
    if not data.exists():
        generate_dataset(DatasetConfig(C.WORLD, n_episodes=args.data_episodes), work / "data")
    print(f"[{time.perf_counter() - t0:5.0f} s] dataset {data}", flush=True)
    ckpt = work / f"{C.WORLD}-mlp-residual.pt"
    if not ckpt.exists():
        ds = load_dataset(data)
        base, net_cfg = recipe("mlp-residual", C.WORLD)
        cfg = replace(base, epochs=args.epochs or base.epochs, rollout_iters=args.rollout_iters if base.rollout_steps
                      else 0, max_seconds=3600.0)
        net, history = train_model("mlp-residual", ds, cfg, net_cfg)
        save_model(ckpt, net, ds, cfg, history)
    net = load_model(ckpt)
    print(f"[{time.perf_counter() - t0:5.0f} s] trained {ckpt}", flush=True)

    cat = flight_data.catalogue().set_index("flight")
    names = [n for n in flight_data.select("test") if cat.loc[n, "controller"] == C.FLOWN_BY]
    test = flight_data.flights(names[:args.flights] if args.flights else names)
    # notebook 06's world: its refit of the calibration (results/closed_loop/calibration.csv), else the registry's
    calibration = Path(args.calibration)
    values = world_values(pd.read_csv(calibration)) if calibration.exists() else dict(CALIBRATED)
    print(f"[{time.perf_counter() - t0:5.0f} s] world values from "
          f"{calibration if calibration.exists() else 'the registry (sim.nanobench.CALIBRATED)'}", flush=True)
    effects = [nanobench_effects(values, f, MARGIN_S) for f in test]
    pid = C.flight_rows(replay(test, C.WORLD, effects=effects, seed=0), "firmware-pid", "test", cat)
    tracks = replay(test, C.WORLD, controller=C.mppi_controller(net, cf2x(), args.K, False, 0), effects=effects,
                    seed=0)
    rows = pd.concat([pid, C.flight_rows(tracks, ROW, "test", cat)], ignore_index=True)
    paired = C.paired_with_pid(rows, [ROW], seed=0)
    print(f"[{time.perf_counter() - t0:5.0f} s] flown {len(test)} held-out streams", flush=True)
    print(paired.to_string(index=False), flush=True)
    atomic_write(out / "metrics.csv", lambda p: rows.to_csv(p, index=False))
    atomic_write(out / "paired.csv", lambda p: paired.to_csv(p, index=False))


def main() -> None:
    """Command line (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", required=True, help="folder for the dataset and the checkpoint (reused)")
    ap.add_argument("--out", default=str(HERE), help="where the two CSV files go (default: this folder)")
    ap.add_argument("--data-episodes", type=int, default=100, help="dataset episodes (27 drones each; the pipeline's)")
    ap.add_argument("--epochs", type=int, default=0, help="one-step epochs (0: the recipe's)")
    ap.add_argument("--rollout-iters", type=int, default=400, help="rollout fine-tuning steps (the pipeline's 400)")
    ap.add_argument("--flights", type=int, default=0, help="held-out flights flown (0: all)")
    ap.add_argument("--K", type=int, default=512, help="MPPI's samples (notebook 06's 512)")
    ap.add_argument("--calibration", default="results/closed_loop/calibration.csv",
                    help="notebook 06's calibration table, whose world it flies (missing: the registry's values)")
    run(ap.parse_args())


if __name__ == "__main__":
    main()
