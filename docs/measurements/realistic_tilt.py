"""Issue 13: a tilt margin in MPPI's cost against the crashes on `realistic-random` (session 17).

The crashed randomised flights flip (peak tilt past 90°) on fast tasks flown by drones of low roll/pitch inertia.
`MPPIConfig.tilt_limit` / `tilt_weight` add w·max(0, cos θ_max − cos θ)² per rollout step (θ the tilt, w relative
to Q's mean position weight): an attitude margin before the crash term's flip. The twelve-motion network
(`realistic_motions12.py`, the family's best) flies `OURS` with and without it: a grid of θ_max × w is **chosen on
32 episodes of seed 777** (the lowest crash count, then the lowest mean error; neither the evaluation nor the
tuning set), then only the chosen setting flies the evaluation set (seed 12345, 100 episodes), paired with the
twelve-motion network without it (`realistic_random_oracle.py`'s episodes) and the per-drone oracle. Run:
`.venv/bin/python docs/measurements/realistic_tilt.py [work_dir]`; writes realistic_tilt_{select,table1,paired}.csv
beside this script, the episodes into the work folder.
"""
import dataclasses
import sys
import time
from pathlib import Path

import pandas as pd
import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.mppi import MPPIConfig
from quadmppi.control.quad import OURS
from quadmppi.core.io import atomic_write
from quadmppi.core.threads import configure_threads
from quadmppi.data.dataset import load_dataset
from quadmppi.evaluation.stats import paired_from_episodes
from quadmppi.learning.checkpoints import load_model

PH, NET = "realistic-random", "motions12"
GRID = [(None, 0.0)] + [(lim, w) for lim in (0.6, 0.9) for w in (1.0, 10.0)]
"""(θ_max in rad, weight relative to Q's mean position weight); (None, 0): no tilt term (OURS)."""
HERE = Path(__file__).parent
work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic16")
configure_threads()
torch.set_flush_denormal(True)
t0 = time.perf_counter()
ds_hash = load_dataset(work / "data" / f"{PH}.parquet").hash


def get(ph: str, name: str) -> torch.nn.Module:
    """The twelve-motion network of the family from the work folder."""
    return load_model(work / "models" / f"{ph}-{name}.pt", ds_hash)


def label(lim: float | None, w: float) -> str:
    """The row's name: the network and its tilt setting."""
    return NET if lim is None else f"{NET} tilt {lim:g} rad x{w:g}"


def cfg_of(lim: float | None, w: float) -> MPPIConfig:
    """OURS with the tilt term (θ_max, w)."""
    return dataclasses.replace(OURS, tilt_limit=lim, tilt_weight=w)


def fly(grid: list, n: int, seed: int) -> pd.DataFrame:
    """Each setting of ``grid`` on the first ``n`` episodes of the task draw of ``seed``; episodes named by label."""
    runs = [R.TableRun([R.Setup(PH, NET, "mppi", "controlled")], n, cfg_of(*g)) for g in grid]
    out = R.run_tables(runs, get, seed=seed, compile=True, progress=False, executor="processes")
    return pd.concat([eps.assign(model=label(*g)) for g, (eps, _) in zip(grid, out, strict=True)], ignore_index=True)


sel = fly(GRID, 32, 777)
sel_table = R.summarize(sel)
atomic_write(HERE / "realistic_tilt_select.csv", lambda t: sel_table.to_csv(t, index=False))
print(sel_table[["model", "pos_err_mean", "rot_err_mean", "crash_rate", "tilt_max", "du_mean"]].round(4).to_string())
score = {g: (sel[sel.model == label(*g)].crashed.sum(), sel[sel.model == label(*g)].pos_err.mean()) for g in GRID}
chosen = min(GRID, key=lambda g: score[g])
print(f"[{time.perf_counter() - t0:5.0f} s] chosen on 32 episodes of seed 777: {label(*chosen)} "
      f"({score[chosen][0]} crashed, {score[chosen][1]:.4f} m)", flush=True)

if chosen[0] is not None:
    path = work / "realistic_tilt_episodes.parquet"
    if not path.exists():
        atomic_write(path, fly([chosen], 100, R.EVAL_SEED).to_parquet)
    new = pd.read_parquet(path)
    base = pd.concat([pd.read_parquet(work / f) for f in ("realistic_rows16_episodes.parquet",
                                                          "realistic_motions12_episodes.parquet",
                                                          "realistic_random_oracle_episodes.parquet")])
    eps = pd.concat([base[base.physics == PH], new], ignore_index=True)
    table = R.summarize(eps)
    atomic_write(HERE / "realistic_tilt_table1.csv", lambda t: table.to_csv(t, index=False))
    print(table[["model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean", "crash_rate",
                 "tilt_max", "du_mean"]].round(4).to_string())
    print("crashed episodes:", new.episode[new.crashed].tolist())
    rows = []
    for a in (NET, "oracle", "analytical", "none"):
        for metric in ("pos_err", "rot_err"):
            r = paired_from_episodes(eps, PH, a, label(*chosen), metric=metric, n_boot=5000)
            rows.append({"physics": PH, "a": a, "b": label(*chosen), "metric": metric, "mean_a": r.mean_a,
                         "mean_b": r.mean_b, "ratio_b_over_a": r.mean_b / r.mean_a, "ratio_ci_lo": 1 - r.rel_ci[1],
                         "ratio_ci_hi": 1 - r.rel_ci[0]})
    paired = pd.DataFrame(rows)
    atomic_write(HERE / "realistic_tilt_paired.csv", lambda t: paired.to_csv(t, index=False))
    print(paired.round(4).to_string())
else:
    print("no tilt setting beat OURS on the selection episodes: the evaluation set is not flown")
print(f"total {time.perf_counter() - t0:.0f} s")
