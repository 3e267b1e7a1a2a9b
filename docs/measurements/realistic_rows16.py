"""Issue 13: the rest of the realistic worlds' Table 1 rows beside `realistic_motors16.py`'s (session 16).

The same datasets and evaluation episodes (seed 12345, 100, `OURS`, compiled): the 240 Hz PID, and the paper's
network (`mlp-paper`, `TrainConfig.default`, seed 0; no history — that is the point) per world, then one table of
every row (PID, analytical, mlp-paper, both residual networks, oracle), the chosen residual network paired with the
PID, and the prediction error of every model. Run after `realistic_motors16.py`: `.venv/bin/python
docs/measurements/realistic_rows16.py [work_dir]`; writes realistic_rows16_table1.csv, realistic_rows16_paired.csv
and realistic_rows16_prediction.csv beside this script.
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
from quadmppi.learning.checkpoints import load_model, save_model
from quadmppi.learning.prediction import prediction_error
from quadmppi.learning.training import TrainConfig, train_model
from quadmppi.models.learned import MLPConfig

PHYS = ("realistic", "realistic-random")
HERE = Path(__file__).parent
work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic16")
configure_threads()
torch.set_flush_denormal(True)
t0 = time.perf_counter()
pred = [pd.read_csv(HERE / "realistic_motors16_prediction.csv")]
for ph in PHYS:
    ds = load_dataset(work / "data" / f"{ph}.parquet")
    ck = work / "models" / f"{ph}-mlp-paper.pt"
    if not ck.exists():
        tcfg = TrainConfig.default("mlp-paper")
        net, hist = train_model("mlp-paper", ds, tcfg, MLPConfig.default("mlp-paper"), progress=False)
        save_model(ck, net, ds, tcfg, hist)
        print(f"[{time.perf_counter() - t0:5.0f} s] {ph}: trained mlp-paper", flush=True)
    pred.append(prediction_error(load_model(ck, ds.hash), ds.split("test")).assign(physics=ph, model="mlp-paper"))
pred = pd.concat(pred, ignore_index=True)
atomic_write(HERE / "realistic_rows16_prediction.csv", lambda t: pred.to_csv(t, index=False))
print(pred.pivot_table(index=["physics", "model"], columns="horizon_s", values="pos_err_m").round(4).to_string())


def get(ph: str, name: str) -> torch.nn.Module:
    """The paper's network of a world from the work folder."""
    return load_model(work / "models" / f"{ph}-{name}.pt", load_dataset(work / "data" / f"{ph}.parquet").hash)


setups = [s for ph in PHYS
          for s in (R.Setup(ph, "none", "pid", "none"), R.Setup(ph, "mlp-paper", "mppi", "controlled"))]
new, _ = R.run_table(setups, get, 100, OURS, seed=12345, compile=True, progress=False, executor="processes")
eps = pd.concat([pd.read_parquet(work / "realistic_motors16_episodes.parquet"), new], ignore_index=True)
atomic_write(work / "realistic_rows16_episodes.parquet", eps.to_parquet)
order = {"none": 0, "analytical": 1, "mlp-paper": 2, "motions8": 3, "motions8-motors": 4, "oracle": 5}
table = R.summarize(eps)
table = table.sort_values(["physics", "model"], key=lambda c: c.map(order) if c.name == "model" else c)
atomic_write(HERE / "realistic_rows16_table1.csv", lambda t: table.to_csv(t, index=False))
print(table[["physics", "model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean", "crash_rate",
             "du_mean"]].round(4).to_string())
chosen = pd.read_csv(HERE / "realistic_motors16_paired.csv").groupby("physics").chosen.first().to_dict()
rows = []
for ph in PHYS:
    for metric in ("pos_err", "rot_err"):
        r = paired_from_episodes(eps, ph, "none", chosen[ph], metric=metric, n_boot=5000)
        rows.append({"physics": ph, "a": "none", "b": chosen[ph], "metric": metric, "mean_a": r.mean_a,
                     "mean_b": r.mean_b, "ratio_b_over_a": r.mean_b / r.mean_a, "ratio_ci_lo": 1 - r.rel_ci[1],
                     "ratio_ci_hi": 1 - r.rel_ci[0]})
paired = pd.DataFrame(rows)
atomic_write(HERE / "realistic_rows16_paired.csv", lambda t: paired.to_csv(t, index=False))
print(paired.round(4).to_string())
print(f"total {time.perf_counter() - t0:.0f} s")
