"""Issue 13: the figure-8 of `realistic` flown by the PID and by MPPI with the analytical, learned and exact models.

The first figure-8 episode of the evaluation set (seed 12345), flown as `realistic_motors16.py` flies it (same
models from its work folder, `OURS`, compiled): the episodes up to that one are flown, and its trace is saved per
setup in realistic_figure8/traces/ beside this script (what notebook 04 plots). With per-drone random streams
(session 15) the episode is the same bit for bit as in the 100-episode batch. Run after `realistic_motors16.py`:
`.venv/bin/python docs/measurements/realistic_figure8.py [work_dir] [network]` (default /tmp/realistic16 and
that script's residual network with motor estimates, motions8-motors).
"""
import shutil
import sys
from pathlib import Path

import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.quad import OURS
from quadmppi.core.threads import configure_threads
from quadmppi.data.dataset import load_dataset
from quadmppi.learning.checkpoints import load_model
from quadmppi.models.registry import physical_model

work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic16")
net = sys.argv[2] if len(sys.argv) > 2 else "motions8-motors"
configure_threads()
torch.set_flush_denormal(True)
ph = "realistic"
n = R.first_figure8(R.eval_tasks(100, 12345)) + 1
print(f"first figure-8: episode {n - 1}")


def get(physics: str, name: str) -> torch.nn.Module:
    """The physical models built, the learned one from the work folder."""
    if name in ("analytical", "oracle"):
        return physical_model(name, physics)
    return load_model(work / "models" / f"{physics}-{name}.pt", load_dataset(work / "data" / f"{physics}.parquet").hash)


out = Path(__file__).parent / "realistic_figure8" / "traces"
new = out.with_name("traces.new")  # written aside, swapped in when every setup flew (one network's traces)
shutil.rmtree(new, ignore_errors=True)
setups = [R.Setup(ph, "none", "pid", "none")] + [R.Setup(ph, m, "mppi", "controlled")
                                                 for m in ("analytical", net, "oracle")]
episodes, _ = R.run_table(setups, get, n, OURS, seed=12345, compile=True, progress=False,
                          trace_dir=new, executor="processes")
shutil.rmtree(out, ignore_errors=True)
new.rename(out)
print(episodes[episodes.episode == n - 1][["model", "controller", "pos_err", "rot_err", "crashed"]].to_string())
