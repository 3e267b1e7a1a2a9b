"""Does MPPI with the physical model survive a motor lag it does not model, once the lag is identified?

For each lagged world (pybullet-lag, realistic, crazyflow): a PID dataset (or the pipeline's, with --data), the
actuator identification on it (quadmppi.learning.identify), then Table 1's 100 evaluation episodes flown by the PID,
MPPI with the nominal analytical model and MPPI with the identified one (notebook 03's MPPI, EXTENDED_MPPI).
Writes lag_survival.csv (one row per world × controller) and identified.csv (the fits) into --out.
"""

import argparse
from pathlib import Path

HERE = Path(__file__).parent
WORLDS = ("pybullet-lag", "realistic", "crazyflow")


def run(args: argparse.Namespace) -> None:
    """Identify each world's actuator and fly the three rows."""
    import time

    import pandas as pd

    import quadmppi.evaluation.runner as R
    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.core.io import atomic_write
    from quadmppi.core.threads import configure_threads
    from quadmppi.data.dataset import DatasetConfig, generate_dataset, load_dataset
    from quadmppi.evaluation.stats import bootstrap_ci
    from quadmppi.learning.identify import identified_model, identify_actuator
    from quadmppi.models.registry import physical_model
    from quadmppi.sim import get_physics

    configure_threads()
    t0 = time.perf_counter()
    work, out = Path(args.work), Path(args.out)
    (work / "data").mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    trajectories = [t.trajectory() for t in R.eval_tasks(args.episodes)]
    rows, fits = [], []
    for ph in args.worlds:
        params = get_physics(ph).params
        given = Path(args.data) / f"{ph}.parquet" if args.data else None
        path = given if given is not None and given.exists() else work / "data" / f"{ph}.parquet"
        if not path.exists():
            generate_dataset(DatasetConfig(ph, n_episodes=args.data_episodes), work / "data", progress=False)
        train = load_dataset(path).split("train")  # the fit sees training flights only
        train = train[train.episode.isin(sorted(train.episode.unique())[:args.data_episodes])]
        fit = identify_actuator(train, params)
        fits.append({"physics": ph, "tau_s": fit.tau_s, "latency_substeps": fit.latency_substeps,
                     "error": fit.error, "error_lag_free": fit.error_lag_free, "n_sequences": fit.n_sequences})
        print(f"[{time.perf_counter() - t0:5.0f} s] {ph}: τ_m {fit.tau_s * 1e3:.0f} ms, latency "
              f"{fit.latency_substeps} substeps (error {fit.error:.4f} against {fit.error_lag_free:.4f})", flush=True)
        for name, controller, model in (("pid", "pid", None),
                                        ("mppi-analytical", "mppi", physical_model("analytical", ph)),
                                        ("mppi-identified", "mppi", identified_model(fit, params))):
            res = R.evaluate(ph, controller, trajectories, model=model, mppi_cfg=EXTENDED_MPPI, progress=False,
                             compile=True)
            e = res.episodes
            lo, hi = bootstrap_ci(e.pos_err.to_numpy())
            rows.append({"physics": ph, "row": name, "n_episodes": len(e), "pos_err_mean": e.pos_err.mean(),
                         "pos_err_ci_lo": lo, "pos_err_ci_hi": hi, "crashes": int(e.crashed.sum()),
                         "du_mean": e.du_mean.mean(), "wall_s": res.wall_s})
            print(f"[{time.perf_counter() - t0:5.0f} s] {ph} {name}: {e.pos_err.mean():.4f} m [{lo:.4f}, {hi:.4f}], "
                  f"{int(e.crashed.sum())} crashed, |Δu| {e.du_mean.mean():.0f} RPM/step", flush=True)
            episodes = e.assign(physics=ph, row=name)
            atomic_write(work / f"{ph}-{name}.parquet", lambda p, d=episodes: d.to_parquet(p, index=False))
    atomic_write(out / "lag_survival.csv", lambda p: pd.DataFrame(rows).to_csv(p, index=False))
    atomic_write(out / "identified.csv", lambda p: pd.DataFrame(fits).to_csv(p, index=False))


def main() -> None:
    """Parse the arguments and run."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--work", required=True, help="folder for datasets and per-episode results (reused)")
    ap.add_argument("--out", default=str(HERE), help="where the two CSV files go (default: this folder)")
    ap.add_argument("--data", default=None, help="the pipeline's data folder, for the worlds it has datasets of")
    ap.add_argument("--worlds", nargs="+", default=list(WORLDS), help="worlds to fly (default: %(default)s)")
    ap.add_argument("--episodes", type=int, default=100, help="evaluation episodes (Table 1's 100)")
    ap.add_argument("--data-episodes", type=int, default=10, help="dataset episodes the fit uses (27 drones each)")
    run(ap.parse_args())


if __name__ == "__main__":
    main()
