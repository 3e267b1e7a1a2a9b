"""Issue 13: the residual network with 8 past motions instead of 4, beside `realistic_motion.py`'s rows.

Chosen at small scale (8 episodes of seed 777, the 20 × 9-drone dataset of `realistic_motion_history.py`:
4 commands + 8 motions, noise-trained, 0.202 m against 0.266 m with 4 motions, better on 7 of 8). Here on
`realistic_motion.py`'s datasets (its work folder) and the same evaluation set (seed 12345, 100 episodes,
`OURS`, compiled; each setup flies its own batch of 100, so every episode meets the same drone, gusts and
noise as in that run): the new network per world, its rows, and paired comparisons with that run's episodes.
Run after `realistic_motion.py`: `.venv/bin/python docs/measurements/realistic_motion8.py [work_dir]`. Writes
realistic_motion8_table1.csv and realistic_motion8_paired.csv beside this script.
"""
import dataclasses
import sys
import time
from pathlib import Path

import pandas as pd
import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.quad import OURS
from quadmppi.core.io import atomic_write
from quadmppi.core.threads import configure_threads
from quadmppi.data.dataset import load_dataset
from quadmppi.evaluation.stats import paired_from_episodes
from quadmppi.learning.checkpoints import load_model, save_model
from quadmppi.learning.training import TrainConfig, train_model
from quadmppi.models.learned import MLPConfig

PHYS = ("realistic", "realistic-random")
NAME = "mlp-residual-motions8"
work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic14")
data, models = work / "data", work / "models"
configure_threads()
torch.set_flush_denormal(True)
t0 = time.perf_counter()
mcfg = MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=8)
tcfg = dataclasses.replace(TrainConfig.default("mlp-residual"), input_noise=True)
for ph in PHYS:
    ck = models / f"{ph}-{NAME}.pt"
    if not ck.exists():
        ds = load_dataset(data / f"{ph}.parquet")
        net, hist = train_model("mlp-residual", ds, tcfg, mcfg, progress=False)
        save_model(ck, net, ds, tcfg, hist)
        print(f"[{time.perf_counter() - t0:5.0f} s] {ph}: trained {NAME}", flush=True)
setups = [R.Setup(ph, NAME, "mppi", "controlled") for ph in PHYS]


def get(ph: str, name: str) -> torch.nn.Module:
    """The learned model of a world from the work folder, checked against its dataset."""
    return load_model(models / f"{ph}-{name}.pt", load_dataset(data / f"{ph}.parquet").hash)


new, _ = R.run_table(setups, get, 100, OURS, seed=12345, compile=True, progress=False, executor="processes")
episodes = pd.concat([pd.read_parquet(work / "realistic_motion_episodes.parquet"), new], ignore_index=True)
atomic_write(work / "realistic_motion8_episodes.parquet", episodes.to_parquet)
table = R.summarize(new)
atomic_write(Path(__file__).parent / "realistic_motion8_table1.csv", lambda t: table.to_csv(t, index=False))
print(table[["physics", "model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean", "crash_rate",
             "du_mean"]].round(4).to_string())
rows = []
for ph in PHYS:
    others = ("analytical", "mlp-residual-commands", "mlp-residual-motions", "none")
    for a in others + (("oracle",) if ph == "realistic" else ()):
        for metric in ("pos_err", "rot_err"):
            r = paired_from_episodes(episodes, ph, a, NAME, metric=metric, n_boot=5000)
            rows.append({"physics": ph, "a": a, "b": NAME, "metric": metric, "mean_a": r.mean_a, "mean_b": r.mean_b,
                         "ratio_b_over_a": r.mean_b / r.mean_a, "ratio_ci_lo": 1 - r.rel_ci[1],
                         "ratio_ci_hi": 1 - r.rel_ci[0]})
paired = pd.DataFrame(rows)
atomic_write(Path(__file__).parent / "realistic_motion8_paired.csv", lambda t: paired.to_csv(t, index=False))
print(paired.round(4).to_string())
print(f"total {time.perf_counter() - t0:.0f} s")
