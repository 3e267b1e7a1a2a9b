"""Issue 13: twelve past motions for `realistic-random`, where 6 % of the 8-motion network's flights crash (session 16).

The crashed drones are mostly fast tasks on drones with low roll/pitch inertia; more of the recent response may tell
them apart (4 → 8 motions helped, DESIGN §5.9). On `realistic_motors16.py`'s `realistic-random` dataset (its work
folder): 4 commands + 12 motions, noise-trained (`TrainConfig.default`, seed 0); chosen against the 8-motion network
on 32 episodes of seed 777 (both flown here); flown on the evaluation set (seed 12345, 100, `OURS`) only if it wins
there, paired with `realistic_rows16.py`'s episodes. Run after both: `.venv/bin/python
docs/measurements/realistic_motions12.py [work_dir]` (output in realistic_motions12.txt).
"""
import dataclasses
import sys
import time
from pathlib import Path

import pandas as pd
import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.quad import OURS
from quadmppi.core.threads import configure_threads
from quadmppi.data.dataset import load_dataset
from quadmppi.evaluation.stats import paired_from_episodes
from quadmppi.learning.checkpoints import load_model, save_model
from quadmppi.learning.prediction import prediction_error
from quadmppi.learning.training import TrainConfig, train_model
from quadmppi.models.learned import MLPConfig

PH, NEW, OLD = "realistic-random", "motions12", "motions8"
work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic16")
configure_threads()
torch.set_flush_denormal(True)
t0 = time.perf_counter()
ds = load_dataset(work / "data" / f"{PH}.parquet")
ck = work / "models" / f"{PH}-{NEW}.pt"
if not ck.exists():
    tcfg = dataclasses.replace(TrainConfig.default("mlp-residual"), input_noise=True)
    net, hist = train_model("mlp-residual", ds, tcfg, MLPConfig(kind="mlp-residual", batch_norm=False, history=4,
                                                                state_history=12), progress=False)
    save_model(ck, net, ds, tcfg, hist)
    print(f"[{time.perf_counter() - t0:5.0f} s] trained {NEW}", flush=True)
pe = prediction_error(load_model(ck, ds.hash), ds.split("test"))
print(f"{NEW}: prediction pos err (m)", pe.set_index("horizon_s").pos_err_m.round(4).to_dict(), flush=True)


def get(ph: str, name: str) -> torch.nn.Module:
    """A learned model of the world from the work folder."""
    return load_model(work / "models" / f"{ph}-{name}.pt", ds.hash)


setups = [R.Setup(PH, m, "mppi", "controlled") for m in (OLD, NEW)]
sel, _ = R.run_table(setups, get, 32, OURS, seed=777, compile=True, progress=False, executor="processes")
mean = sel.groupby("model").pos_err.mean()
print(f"[{time.perf_counter() - t0:5.0f} s] selection (32 episodes of seed 777):",
      sel.groupby("model")[["pos_err", "rot_err", "crashed"]].mean().round(4).to_dict("index"), flush=True)
if mean[NEW] < mean[OLD]:
    new, _ = R.run_table(setups[1:], get, 100, OURS, seed=12345, compile=True, progress=False, executor="processes")
    eps = pd.concat([pd.read_parquet(work / "realistic_rows16_episodes.parquet"), new], ignore_index=True)
    print(R.summarize(new)[["physics", "model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean",
                            "crash_rate", "du_mean"]].round(4).to_string())
    print("crashed episodes:", new.episode[new.crashed].tolist())
    for a in (OLD, "analytical", "none"):
        r = paired_from_episodes(eps, PH, a, NEW, n_boot=5000)
        print(f"{NEW} / {a}: {r.mean_b / r.mean_a:.3f} [{1 - r.rel_ci[1]:.3f}, {1 - r.rel_ci[0]:.3f}]")
else:
    print(f"{NEW} not better on the selection episodes: the evaluation set is not flown")
print(f"total {time.perf_counter() - t0:.0f} s")
