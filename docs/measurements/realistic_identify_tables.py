"""Issue 13: one table of the told and estimated networks beside the rows flown on the same drones (sessions 19–20).

No flights: reads the episode files of `realistic_told_drone.py`, `realistic_estimated_drone.py`,
`realistic_estimate_library.py` and `realistic_estimate_clean_logs.py` (session 20: the library's estimate),
`realistic_identified.py` (session 21: the estimate driving an identified physics base),
`realistic_random_oracle.py` (sim seed 0: the per-drone oracle, the twelve-motion network, analytical, PID) and
`realistic_unseen_drones.py` (sim seed 1), and writes `realistic_identify_{table1,paired}.csv` (what notebook 04
shows). Run after those: `.venv/bin/python docs/measurements/realistic_identify_tables.py`.
"""
from pathlib import Path

import pandas as pd

import quadmppi.evaluation.runner as R
from quadmppi.core.io import atomic_write
from quadmppi.evaluation.stats import paired_from_episodes

PH = "realistic-random"
HERE = Path(__file__).parent
NEW = ("told", "estimated", "estimate", "estimate-clean", "identified")
PEERS = ("motions12", "oracle", "analytical", "none")

est = pd.concat([pd.read_csv(HERE / f"realistic_{f}_episodes.csv")
                 for f in ("estimated_drone", "estimate_library", "estimate_clean", "identified")], ignore_index=True)
seeds = {0: [pd.read_csv(HERE / "realistic_random_oracle_episodes.csv")],
         1: [pd.read_csv(HERE / "realistic_unseen_drones_episodes.csv")]}
tables, paired = [], []
for seed, frames in seeds.items():
    frames += [pd.read_csv(HERE / f"realistic_told_drone_seed{seed}_episodes.csv"), est[est.sim_seed == seed]]
    eps = pd.concat(frames, ignore_index=True)
    eps = eps[(eps.physics == PH) & eps.model.isin(NEW + PEERS)]
    eps = eps.reindex(columns=[*eps.columns, *[c for c in ("ms_per_step", "pos_rmse", "pos_max") if c not in eps]])
    t = R.summarize(eps).assign(sim_seed=seed)
    tables.append(t[["sim_seed", "model", "n_episodes", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi",
                     "rot_err_mean", "crash_rate", "tilt_max"]])
    have = set(eps.model)
    for b in NEW:
        for a in (*PEERS, *NEW[:NEW.index(b)]):  # the peers, and each earlier network of NEW
            if a not in have or b not in have:
                continue
            for metric in ("pos_err", "rot_err"):
                r = paired_from_episodes(eps, PH, a, b, metric=metric, n_boot=5000)
                paired.append({"sim_seed": seed, "model": b, "reference": a, "metric": metric,
                               "ratio": r.mean_b / r.mean_a, "ratio_ci_lo": 1 - r.rel_ci[1],
                               "ratio_ci_hi": 1 - r.rel_ci[0]})
table, paired = pd.concat(tables, ignore_index=True), pd.DataFrame(paired)
atomic_write(HERE / "realistic_identify_table1.csv", lambda tmp: table.to_csv(tmp, index=False))
atomic_write(HERE / "realistic_identify_paired.csv", lambda tmp: paired.to_csv(tmp, index=False))
print(table.round(4).to_string(index=False))
print(paired.round(3).to_string(index=False))
