"""Issue 13: the realistic MPPI rows flown with our MPPI as of session 11 (the estimate's velocity slope, DESIGN §7.16).

The datasets and models of `realistic_table1.py` (its work folder, default /tmp/realistic13: run that first), the
evaluation set (seed 12345), 100 episodes, "controlled" Q, `control.quad.OURS` (notebook 03's settings), the
processes executor. Output: realistic_slope.csv beside this file (compare with realistic_table1.csv, flown
without the slope). Run: `.venv/bin/python docs/measurements/realistic_slope.py [work_dir]` (651 s on the
2-core VM in session 11).
"""
import sys
from pathlib import Path

import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.quad import OURS
from quadmppi.core.io import atomic_write
from quadmppi.core.threads import configure_threads
from quadmppi.learning.checkpoints import get_model

work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic13")
configure_threads()
torch.set_flush_denormal(True)
setups = [s for s in R.table_setups(("realistic", "realistic-random"), ["controlled"])
          if s.model in ("analytical", "mlp-residual", "oracle")]
episodes, _ = R.run_table(setups, lambda ph, name: get_model(ph, name, work / "models", work / "data"), 100, OURS,
                          seed=12345, compile=True, progress=False, executor="processes")
table = R.summarize(episodes)
atomic_write(Path(__file__).parent / "realistic_slope.csv", lambda t: table.to_csv(t, index=False))
atomic_write(work / "realistic_slope_episodes.parquet", episodes.to_parquet)
print(table[["physics", "model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean", "crash_rate",
             "du_mean"]].round(4).to_string())
