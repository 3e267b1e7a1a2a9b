"""Issue 13: an oracle for `realistic-random` — each drone flown alone with its own exact model (session 17).

Every drone of the randomised family draws its motor lag, latency, mass, inertia, kf and wind, so the family has no
single exact model; `evaluation.per_drone.evaluate_each_drone` flies evaluation episode i alone on drone i (the same
draws, gusts and estimate noise as drone i of the batched rows: `Simulator.drone_ids`) with MPPI on that drone's
exact model. That is the ceiling of any model of the family, and it tells a drone that cannot fly its task (the
oracle crashes too) from a crash that a better model would avoid. No setting is chosen here: the oracle flies `OURS`.
Reads the session-16 episodes (`realistic_rows16.py`, `realistic_motors16.py`) and the twelve-motion network
(`realistic_motions12.py`) from the work folder; flies the twelve-motion network again (its episodes were not kept)
and the oracle (eager: a compile per drone would cost more than it saves). Run:
`.venv/bin/python docs/measurements/realistic_random_oracle.py [work_dir]`; writes
realistic_random_oracle_{table1,paired,crashes,episodes}.csv beside this script, the episodes into the work folder.
"""
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.quad import OURS
from quadmppi.core.io import atomic_write
from quadmppi.core.state import DroneState
from quadmppi.core.threads import configure_threads
from quadmppi.data.dataset import load_dataset
from quadmppi.evaluation.per_drone import evaluate_each_drone
from quadmppi.evaluation.stats import paired_from_episodes
from quadmppi.learning.checkpoints import load_model
from quadmppi.sim import make_sim

PH = "realistic-random"
N = 100
HERE = Path(__file__).parent
work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic16")
configure_threads()
torch.set_flush_denormal(True)
t0 = time.perf_counter()


def log(msg: str) -> None:
    """Print msg after the seconds since the start."""
    print(f"[{time.perf_counter() - t0:5.0f} s] {msg}", flush=True)


old = pd.read_parquet(work / "realistic_rows16_episodes.parquet")
old = old[old.physics == PH]
m12_path = work / "realistic_motions12_episodes.parquet"
if not m12_path.exists():
    ds_hash = load_dataset(work / "data" / f"{PH}.parquet").hash
    m12, _ = R.run_table([R.Setup(PH, "motions12", "mppi", "controlled")],
                         lambda ph, name: load_model(work / "models" / f"{ph}-{name}.pt", ds_hash), N, OURS,
                         seed=R.EVAL_SEED, compile=True, progress=False, executor="processes")
    atomic_write(m12_path, m12.to_parquet)
    log("flew motions12")
m12 = pd.read_parquet(m12_path)

ora_path = work / "realistic_random_oracle_episodes.parquet"
if not ora_path.exists():
    tasks = R.eval_tasks(N)
    ora, wall = evaluate_each_drone(PH, [t.trajectory() for t in tasks], OURS, progress=False, executor="processes")
    ora = ora.assign(physics=PH, model="oracle", controller="mppi", q_preset="controlled",
                     task=[t.kind for t in tasks], speed=[t.speed for t in tasks], height=[t.height for t in tasks])
    atomic_write(ora_path, ora.to_parquet)
    log(f"flew the oracle per drone ({wall:.0f} s of flights)")
ora = pd.read_parquet(ora_path)

eps = pd.concat([old, m12, ora], ignore_index=True)
cols = ["physics", "model", "controller", "q_preset", "episode", "pos_err", "rot_err", "crashed", "tilt_max", "task",
        "speed"]
atomic_write(HERE / "realistic_random_oracle_episodes.csv", lambda t: eps[cols].to_csv(t, index=False))
table = R.summarize(eps)
atomic_write(HERE / "realistic_random_oracle_table1.csv", lambda t: table.to_csv(t, index=False))
print(table[["physics", "model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean", "crash_rate",
             "du_mean", "ms_per_step"]].round(4).to_string())

rows = []
for b in ("motions8", "motions12", "motions8-motors", "analytical", "none"):
    for metric in ("pos_err", "rot_err"):
        r = paired_from_episodes(eps, PH, "oracle", b, metric=metric, n_boot=5000)
        rows.append({"physics": PH, "a": "oracle", "b": b, "metric": metric, "mean_a": r.mean_a, "mean_b": r.mean_b,
                     "ratio_b_over_a": r.mean_b / r.mean_a, "ratio_ci_lo": 1 - r.rel_ci[1],
                     "ratio_ci_hi": 1 - r.rel_ci[0]})
paired = pd.DataFrame(rows)
atomic_write(HERE / "realistic_random_oracle_paired.csv", lambda t: paired.to_csv(t, index=False))
print(paired.round(4).to_string())

# which drones crash, with which model: the drones' draws (the evaluation's first reset) beside every row's flags
sim = make_sim(PH, N)
try:
    sim.reset(DroneState.hover(np.tile([0.0, 0.0, 1.0], (N, 1)), np.zeros(N)), episode=0)
    draws = sim.draws.drop(columns="episode").set_index("drone")
finally:
    sim.close()
crash = eps.pivot_table(index="episode", columns="model", values="crashed", aggfunc="first")
crash = crash[crash[["oracle", "motions8", "motions12", "motions8-motors", "none"]].any(axis=1)].astype(int)
# (the episodes some residual network, the oracle or the PID crashed; analytical and mlp-paper crash most)
info = eps[eps.model == "oracle"].set_index("episode")[["task", "speed"]]
crashes = crash.join(info).join(draws)
atomic_write(HERE / "realistic_random_oracle_crashes.csv", lambda t: crashes.to_csv(t))
print(crashes[[*crash.columns, "task", "speed"]].to_string())
log("done")
