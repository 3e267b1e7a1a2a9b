"""Issue 13 with per-drone random streams (session 15; DESIGN §5.9): the realistic rows of realistic_default14.py again.

Since session 15 drone i of an episode draws its effects, gusts and estimate noise from its own stream, so these
episodes differ from session 14's (other draws of the same families: not paired with them). The same datasets and
models (`realistic_motion.py`'s work folder, with `realistic_motion8.py`'s network), `OURS` of session 14, the
evaluation set (seed 12345, 100 episodes, compiled), and the learned model paired with the analytical model and the
oracle on these episodes. Run: `.venv/bin/python docs/measurements/realistic_streams15.py [work_dir]`; writes
realistic_streams15_table1.csv and realistic_streams15_paired.csv beside this script.
"""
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
from quadmppi.learning.checkpoints import load_model
from quadmppi.models.registry import physical_model

PHYS = ("realistic", "realistic-random")
NET = "mlp-residual-motions8"
work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic14")
data, models = work / "data", work / "models"
configure_threads()
torch.set_flush_denormal(True)
t0 = time.perf_counter()
setups = [R.Setup(ph, m, "mppi", "controlled") for ph in PHYS
          for m in ("analytical", NET) + (("oracle",) if ph == "realistic" else ())]


def get(ph: str, name: str) -> torch.nn.Module:
    """The analytical / oracle model of a world, or its learned model from the work folder."""
    if name in ("analytical", "oracle"):
        return physical_model(name, ph)
    return load_model(models / f"{ph}-{name}.pt", load_dataset(data / f"{ph}.parquet").hash)


new, _ = R.run_table(setups, get, 100, OURS, seed=12345, compile=True, progress=False, executor="processes")
table = R.summarize(new)
atomic_write(Path(__file__).parent / "realistic_streams15_table1.csv", lambda t: table.to_csv(t, index=False))
print(table[["physics", "model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean", "crash_rate",
             "du_mean"]].round(4).to_string())
episodes = new.assign(q_preset="new")
rows = []
for s in setups:  # the learned model against the analytical model and the oracle on the same episodes
    pairs = []
    if s.model == NET:
        pairs += [("analytical", "new", NET, "new")] + ([("oracle", "new", NET, "new")] if s.physics == "realistic"
                                                        else [])
    for a, qa, b, qb in pairs:
        ea = episodes[(episodes.q_preset == qa) & (episodes.model == a)].assign(model=f"{a} ({qa})", q_preset="x")
        eb = episodes[(episodes.q_preset == qb) & (episodes.model == b)].assign(model=f"{b} ({qb})", q_preset="x")
        both = pd.concat([ea, eb], ignore_index=True)
        r = paired_from_episodes(both, s.physics, f"{a} ({qa})", f"{b} ({qb})", q_preset="x", n_boot=5000)
        rows.append({"physics": s.physics, "a": f"{a} ({qa})", "b": f"{b} ({qb})", "mean_a": r.mean_a,
                     "mean_b": r.mean_b, "ratio_b_over_a": r.mean_b / r.mean_a, "ratio_ci_lo": 1 - r.rel_ci[1],
                     "ratio_ci_hi": 1 - r.rel_ci[0]})
paired = pd.DataFrame(rows)
atomic_write(Path(__file__).parent / "realistic_streams15_paired.csv", lambda t: paired.to_csv(t, index=False))
print(paired.round(4).to_string())
print(f"total {time.perf_counter() - t0:.0f} s")
