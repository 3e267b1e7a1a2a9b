"""Issue 13: are the crashes on drones no dataset drew flyable? The per-drone oracle on them (session 19).

On simulator seed 1 (session 18's unseen drones) the twelve-motion network crashed evaluation episodes 54, 86, 90
and 94, the network told its drone's draws (`realistic_told_drone.py`) and the one estimating them
(`realistic_estimated_drone.py`) 54 and 90 — the fastest short lines. Here
each of those episodes is flown alone on its drone with MPPI (`OURS`) on that drone's exact model
(`evaluation.per_drone.evaluate_each_drone(..., sim_seed=1, episodes=...)`: the same draws, gusts and estimate noise
as in the batched rows). An oracle that crashes too says the drone cannot fly the task with these settings; one that
flies says the crash is model error. Run: `.venv/bin/python docs/measurements/realistic_unseen_oracle.py`
(output in realistic_unseen_oracle.txt).
"""
import time
from pathlib import Path

import pandas as pd
import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.quad import OURS
from quadmppi.core.io import atomic_write
from quadmppi.core.threads import configure_threads
from quadmppi.evaluation.per_drone import evaluate_each_drone

PH, SIM_SEED, EPISODES = "realistic-random", 1, [54, 86, 90, 94]
HERE = Path(__file__).parent
configure_threads()
torch.set_flush_denormal(True)
t0 = time.perf_counter()
tasks = R.eval_tasks(100)
ora, wall = evaluate_each_drone(PH, [t.trajectory() for t in tasks], OURS, progress=False, executor="processes",
                                sim_seed=SIM_SEED, episodes=EPISODES)
ora = ora.assign(model="oracle", task=[tasks[i].kind for i in ora.episode], speed=[tasks[i].speed for i in ora.episode])
rows = [ora[["episode", "model", "task", "speed", "pos_err", "rot_err", "crashed", "tilt_max"]]]
peers = pd.read_csv(HERE / "realistic_unseen_drones_episodes.csv")
told = pd.read_csv(HERE / "realistic_told_drone_seed1_episodes.csv")
est = pd.read_csv(HERE / "realistic_estimated_drone_episodes.csv").query("sim_seed == 1")
for df in (peers, told, est):
    rows.append(df[df.episode.isin(EPISODES)][["episode", "model", "task", "speed", "pos_err", "rot_err", "crashed",
                                               "tilt_max"]])
out = pd.concat(rows, ignore_index=True).sort_values(["episode", "model"])
atomic_write(HERE / "realistic_unseen_oracle_episodes.csv", lambda tmp: out.to_csv(tmp, index=False))
print(out.round(4).to_string(index=False))
print(f"{wall:.0f} s of flights, total {time.perf_counter() - t0:.0f} s")
