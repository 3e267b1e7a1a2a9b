"""Issue 13: the `realistic-random` rows on drones no dataset flew (session 18).

With the default simulator seed 0, evaluation drones 0–26 are the drones of the dataset's episode 0, a training
episode (docs/DESIGN.md §7.8). Here the PID, the analytical model and the twelve-motion network (session 16's) fly the
evaluation tasks (seed 12345, 100, `OURS`) on the drones of simulator seed 1, which neither the dataset (seed 0) nor
the on-policy flights (4711, 4712) drew, and the network is paired with the others by episode. Run:
`.venv/bin/python docs/measurements/realistic_unseen_drones.py [work_dir]` (output in realistic_unseen_drones.txt).
"""
import sys
import time
from pathlib import Path

import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.quad import OURS
from quadmppi.core.threads import configure_threads
from quadmppi.data.dataset import load_dataset
from quadmppi.evaluation.stats import paired_from_episodes
from quadmppi.learning.checkpoints import load_model
from quadmppi.models.registry import physical_model

PH, NET, SIM_SEED = "realistic-random", "motions12", 1
work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic16")
configure_threads()
torch.set_flush_denormal(True)
t0 = time.perf_counter()
ds = load_dataset(work / "data" / f"{PH}.parquet")
net = load_model(work / "models" / f"{PH}-{NET}.pt", ds.hash)


def get(ph: str, name: str) -> torch.nn.Module:
    """The network, or the analytical model."""
    return net if name == NET else physical_model(name, ph)


setups = [R.Setup(PH, "none", "pid", "none"), R.Setup(PH, "analytical", "mppi", "controlled"),
          R.Setup(PH, NET, "mppi", "controlled")]
eps, _ = R.run_table(setups, get, 100, OURS, seed=12345, compile=True, progress=False, executor="processes",
                     sim_seed=SIM_SEED)
eps.to_csv(Path(__file__).with_name("realistic_unseen_drones_episodes.csv"), index=False)
print(R.summarize(eps)[["model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean", "crash_rate",
                        "tilt_max"]].round(4).to_string())
print("crashed episodes:", {m: g.episode[g.crashed].tolist() for m, g in eps.groupby("model")})
for a in ("analytical", "none"):
    for col in ("pos_err", "rot_err"):
        r = paired_from_episodes(eps, PH, a, NET, metric=col, n_boot=5000)
        print(f"{NET} / {a} ({col}): {r.mean_b / r.mean_a:.3f} [{1 - r.rel_ci[1]:.3f}, {1 - r.rel_ci[0]:.3f}]")
print(f"total {time.perf_counter() - t0:.0f} s")
