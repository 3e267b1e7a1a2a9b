"""Does MPPI with the physical model survive a motor lag it does not model, once the lag is identified?

For each lagged world (pybullet-lag, realistic, crazyflow): a PID dataset (or the pipeline's, with --data), the
actuator identification on it (quadmppi.learning.identify), then Table 1's 100 evaluation episodes flown by the PID,
MPPI with the nominal analytical model and MPPI with the identified one (notebook 03's MPPI, EXTENDED_MPPI). On
crazyflow also its own Mellinger position controller and MPPI with mlp-residual trained on that dataset by the
pipeline's recipe (learning.training.recipe, train_model). Writes lag_survival.csv (one row per world × controller)
and identified.csv (the fits) into --out.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pandas as pd

HERE = Path(__file__).parent
WORLDS = ("pybullet-lag", "realistic", "crazyflow")


def run(args: argparse.Namespace) -> None:
    """Identify each world's actuator and fly the three rows."""
    import dataclasses
    import time

    import pandas as pd

    import quadmppi.evaluation.runner as R
    import quadmppi.learning.training as training
    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.core.io import atomic_write
    from quadmppi.core.threads import configure_threads
    from quadmppi.data.dataset import DatasetConfig, generate_dataset, load_dataset
    from quadmppi.learning.identify import identified_model, identify_actuator
    from quadmppi.models.registry import physical_model
    from quadmppi.sim import get_physics

    configure_threads()
    t0 = time.perf_counter()
    work, out = Path(args.work), Path(args.out)
    (work / "data").mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    trajectories = [t.trajectory() for t in R.eval_tasks(args.episodes)]
    rows, fits, flown_episodes = [], [], {}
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
        flown = [("pid", "pid", None), ("mppi-analytical", "mppi", physical_model("analytical", ph)),
                 ("mppi-identified", "mppi", identified_model(fit, params))]
        if ph == "crazyflow" and args.residual_epochs:
            base, net_cfg = training.recipe("mlp-residual", ph)
            cfg = dataclasses.replace(base, epochs=args.residual_epochs, rollout_iters=0)
            net, _ = training.train_model("mlp-residual", load_dataset(path), cfg, net_cfg, progress=False)
            flown.append(("mppi-mlp-residual", "mppi", net))
        for name, controller, model in flown:
            res = R.evaluate(ph, controller, trajectories, model=model, mppi_cfg=EXTENDED_MPPI, progress=False,
                             compile=True)
            rows.append(_row(ph, name, res.episodes, res.wall_s))
            flown_episodes[ph, name] = res.episodes
            _log(t0, rows[-1])
            kept = res.episodes.assign(physics=ph, row=name)
            atomic_write(work / f"{ph}-{name}.parquet", lambda p, d=kept: d.to_parquet(p, index=False))
        if ph == "crazyflow":  # its own position controller on the same references
            from quadmppi.sim.crazyflow import fly_own_controller

            t1 = time.perf_counter()
            e = own_controller_episodes(trajectories, fly_own_controller)
            # its commands stay inside crazyflow (our |Δu| is of commands): no chatter figure for this row
            rows.append({**_row(ph, "crazyflow-mellinger", e, time.perf_counter() - t1), "du_mean": float("nan")})
            flown_episodes[ph, "crazyflow-mellinger"] = e
            _log(t0, rows[-1])
        for r in rows:  # each MPPI row paired with the world's feedback controller (crazyflow: its own)
            if r["physics"] == ph and r["row"].startswith("mppi"):
                r |= _paired(flown_episodes, ph, r["row"])
    table, fitted = pd.DataFrame(rows), pd.DataFrame(fits)
    if args.merge:  # the other worlds' rows of the files already in --out stay
        table, fitted = (_merged(out / name, new, args.worlds)
                         for name, new in (("lag_survival.csv", table), ("identified.csv", fitted)))
    atomic_write(out / "lag_survival.csv", lambda p: table.to_csv(p, index=False))
    atomic_write(out / "identified.csv", lambda p: fitted.to_csv(p, index=False))


def _merged(path: Path, new: pd.DataFrame, worlds: list[str]) -> pd.DataFrame:
    """The rows of ``path`` for worlds not in ``worlds``, then ``new`` (a missing file: ``new`` alone)."""
    import pandas as pd

    if not path.exists():
        return new
    old = pd.read_csv(path)
    return pd.concat([old[~old["physics"].isin(worlds)], new], ignore_index=True)


def _row(ph: str, name: str, e: pd.DataFrame, wall_s: float) -> dict:
    from quadmppi.evaluation.stats import bootstrap_ci

    lo, hi = bootstrap_ci(e.pos_err.to_numpy())
    return {"physics": ph, "row": name, "n_episodes": len(e), "pos_err_mean": e.pos_err.mean(), "pos_err_ci_lo": lo,
            "pos_err_ci_hi": hi, "crashes": int(e.crashed.sum()), "du_mean": e.du_mean.mean(), "wall_s": wall_s}


FEEDBACK = {"crazyflow": "crazyflow-mellinger"}
"""The feedback controller each world's MPPI rows are paired with (default: our PID)."""


def _paired(flown: dict, ph: str, name: str) -> dict:
    """``name``'s paired difference to the world's feedback controller (:data:`FEEDBACK`) over the same episodes.

    Columns paired_with, diff_m (MPPI − feedback, mean over the episodes), diff_lo_m / diff_hi_m (its 95 % bootstrap
    interval), ratio (MPPI's mean error ÷ the feedback's).
    """
    from quadmppi.evaluation.stats import paired_comparison

    peer = FEEDBACK.get(ph, "pid")
    a, b = flown[ph, peer].sort_values("episode"), flown[ph, name].sort_values("episode")
    c = paired_comparison(a.pos_err.to_numpy(), b.pos_err.to_numpy())
    return {"paired_with": peer, "diff_m": c.mean_diff, "diff_lo_m": c.diff_ci[0], "diff_hi_m": c.diff_ci[1],
            "ratio": c.mean_b / c.mean_a}


def _log(t0: float, r: dict) -> None:
    import time

    print(f"[{time.perf_counter() - t0:5.0f} s] {r['physics']} {r['row']}: {r['pos_err_mean']:.4f} m "
          f"[{r['pos_err_ci_lo']:.4f}, {r['pos_err_ci_hi']:.4f}], {r['crashes']} crashed, |Δu| {r['du_mean']:.0f} "
          "RPM/step", flush=True)


def own_controller_episodes(trajectories: list, fly: object) -> pd.DataFrame:
    """Per-episode metrics of crazyflow's own controller, windowed and scored as evaluate() scores ours."""
    import numpy as np
    import pandas as pd

    import quadmppi.evaluation.runner as R
    from quadmppi.core import rotations
    from quadmppi.core.params import DT_CTRL
    from quadmppi.core.state import crash_flags
    from quadmppi.sim import get_physics
    from quadmppi.tasks.trajectories import reference, stack_samples

    durations = np.array([tr.duration + 0.5 for tr in trajectories])
    times = np.arange(int(np.ceil(durations.max() / DT_CTRL)) + 1) * DT_CTRL
    ref_s = stack_samples(trajectories, times)
    states, rotors = fly(ref_s.pos, ref_s.vel, ref_s.acc, ref_s.yaw)
    p = get_physics("crazyflow").params
    ok = np.all(np.isfinite(states), axis=-1)
    hit = crash_flags(states[..., 2], states[..., 3], states[..., 4], ok, 0.5 * p.collision_height)
    crashed = np.cumsum(hit, axis=0) > 0
    first = np.where(crashed.any(0), crashed.argmax(0), len(times))
    frozen = states.copy()
    for e, k in enumerate(first):  # a crashed drone stays where it crashed, as in our simulators
        if k < len(times):
            frozen[k:, e] = states[k, e]
    ref = np.stack([reference(tr, times) for tr in trajectories], axis=1)
    mask = times[:, None] <= durations[None, :] + 1e-9
    rot = rotations.quat_to_matrix(frozen[..., 3:7])
    m = R.tracking_metrics(frozen[..., 0:3], rot, ref, mask)
    m |= R.control_quality(rotors[1:], rot, mask, p.max_rpm, crashed)
    return pd.DataFrame({"episode": np.arange(len(trajectories)), **m, "crashed": (crashed & mask).any(0)})


def main() -> None:
    """Parse the arguments and run."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--work", required=True, help="folder for datasets and per-episode results (reused)")
    ap.add_argument("--out", default=str(HERE), help="where the two CSV files go (default: this folder)")
    ap.add_argument("--data", default=None, help="the pipeline's data folder, for the worlds it has datasets of")
    ap.add_argument("--worlds", nargs="+", default=list(WORLDS), help="worlds to fly (default: %(default)s)")
    ap.add_argument("--episodes", type=int, default=100, help="evaluation episodes (Table 1's 100)")
    ap.add_argument("--data-episodes", type=int, default=10, help="dataset episodes the fit uses (27 drones each)")
    ap.add_argument("--merge", action="store_true",
                    help="keep the rows of the worlds not flown from the CSV files already in --out")
    ap.add_argument("--residual-epochs", type=int, default=60, help="epochs of crazyflow's mlp-residual (0: none)")
    run(ap.parse_args())


if __name__ == "__main__":
    main()
