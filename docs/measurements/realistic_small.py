"""Issue 13 at small scale: the realistic world, analytical vs mlp-residual (no history / 4 commands) vs oracle.

A 20-episode × 9-drone `realistic` dataset flown by the 240 Hz-attitude-loop PID (seed 0), mlp-residual trained
with history k = 0 and k = 4 (TrainConfig.default), prediction error on the dataset's test split, then 6
episodes of seed 777 (evaluation families, not the evaluation set) with the PID and MPPI (our settings with the
model-error estimate off, β = 0). Run: `.venv/bin/python docs/measurements/realistic_small.py [out_dir]`
(≈ 16 min on the 2-core VM; output in realistic_small.txt).
"""
import sys
import time

import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.mppi import MPPIConfig
from quadmppi.data.dataset import DatasetConfig, generate_dataset, load_dataset
from quadmppi.learning.prediction import prediction_error
from quadmppi.learning.training import TrainConfig, train_model
from quadmppi.models.learned import MLPConfig
from quadmppi.models.registry import physical_model

torch.set_num_threads(2)
t0 = time.time()
ph = "realistic"
out = sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic_small"
ds = load_dataset(generate_dataset(DatasetConfig(physics=ph, n_episodes=20, n_drones=9, seed=0), out,
                                   progress=False, workers=2))
print("dataset rows", len(ds.df), f"{time.time() - t0:.0f}s", flush=True)
models = {"analytical": physical_model("analytical", ph), "oracle": physical_model("oracle", ph)}
for k in (0, 4):
    m, _ = train_model("mlp-residual", ds, TrainConfig.default("mlp-residual"),
                       MLPConfig(kind="mlp-residual", batch_norm=False, history=k), progress=False)
    models[f"residual-h{k}"] = m
test = ds.split("test")
for n, m in models.items():
    pe = prediction_error(m, test)
    print("prediction pos err (m) by horizon", n, pe.set_index("horizon_s").pos_err_m.round(4).to_dict(), flush=True)
trajs = [t.trajectory() for t in R.eval_tasks(6, seed=777)]
d = R.evaluate(ph, "pid", trajs, progress=False).episodes
print("eval pid", f"pos={d.pos_err.mean():.4f} rot={d.rot_err.mean():.4f} crash={d.crashed.mean():.2f}", flush=True)
cfg = MPPIConfig(sigma=0.01, nominal="feedforward", noise_rho=0.8, du_weight=2.4, observer_gain=0.0)
for n, m in models.items():
    r = R.evaluate(ph, "mppi", trajs, model=m, mppi_cfg=cfg, progress=False)
    d = r.episodes
    print("eval mppi", n, f"pos={d.pos_err.mean():.4f} rot={d.rot_err.mean():.4f} crash={d.crashed.mean():.2f} "
          f"du={d.du_mean.mean():.1f} wall={r.wall_s:.0f}", flush=True)
print("total", f"{time.time() - t0:.0f}s")
