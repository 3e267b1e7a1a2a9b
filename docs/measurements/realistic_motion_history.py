"""Issue 13 at small scale: can a residual network that also sees its recent motions tell drones apart?

The residual network with 4 past commands does not know a drone's motor lag (30–120 ms) or latency (0–25 ms).
Its recent accelerations show them: `MLPConfig.state_history` = j adds the velocity and body-rate changes of
the j last steps. A 20-episode × 9-drone `realistic-random` dataset flown by the PID (seed 0); mlp-residual with
4 past commands and j = 0 / 4 / 8 past motions (TrainConfig.default, seed 0); prediction error on the test
split, then 8 episodes of seed 777 (evaluation families, neither the evaluation nor a tuning set) with the PID
and MPPI (`OURS`, eager). Then the same 8 episodes in `realistic-random` without its estimate noise (is the noise
what spoils the motions?) and networks trained with `TrainConfig.input_noise` (inputs that carry the world's
estimate noise, as MPPI feeds them). Run: `.venv/bin/python docs/measurements/realistic_motion_history.py
[out_dir]` (output in realistic_motion_history.txt).
"""
import dataclasses
import sys
import time

import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.quad import OURS
from quadmppi.data.dataset import DatasetConfig, generate_dataset, load_dataset
from quadmppi.learning.prediction import prediction_error
from quadmppi.learning.training import TrainConfig, train_model
from quadmppi.models.learned import MLPConfig
from quadmppi.models.registry import physical_model
from quadmppi.sim.physics import get_physics

torch.set_num_threads(2)
t0 = time.time()
ph = sys.argv[2] if len(sys.argv) > 2 else "realistic-random"
out = sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic_motion_history"
ds = load_dataset(generate_dataset(DatasetConfig(physics=ph, n_episodes=20, n_drones=9, seed=0), out,
                                   progress=False, workers=2))
print(ph, "dataset rows", len(ds.df), f"{time.time() - t0:.0f}s", flush=True)
models = {"analytical": physical_model("analytical", ph)}
for j in (0, 4, 8):
    m, _ = train_model("mlp-residual", ds, TrainConfig.default("mlp-residual"),
                       MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=j), progress=False)
    models[f"residual h4 s{j}"] = m
    print(f"trained h4 s{j}", f"{time.time() - t0:.0f}s", flush=True)
test = ds.split("test")
for n, m in models.items():
    pe = prediction_error(m, test)
    print("prediction pos err (m) by horizon", n, pe.set_index("horizon_s").pos_err_m.round(4).to_dict(), flush=True)
trajs = [t.trajectory() for t in R.eval_tasks(8, seed=777)]
d = R.evaluate(ph, "pid", trajs, progress=False).episodes
print("eval pid", f"pos={d.pos_err.mean():.4f} rot={d.rot_err.mean():.4f} crash={d.crashed.mean():.2f} "
      f"du={d.du_mean.mean():.1f}", flush=True)
per_episode = {}
for n, m in models.items():
    r = R.evaluate(ph, "mppi", trajs, model=m.for_inference() if n != "analytical" else m, mppi_cfg=OURS,
                   progress=False)
    d = r.episodes
    per_episode[n] = d.pos_err.to_numpy()
    print("eval mppi", n, f"pos={d.pos_err.mean():.4f} rot={d.rot_err.mean():.4f} crash={d.crashed.mean():.2f} "
          f"du={d.du_mean.mean():.1f} wall={r.wall_s:.0f}", flush=True)
for n in ("residual h4 s4", "residual h4 s8"):
    diff = per_episode["residual h4 s0"] - per_episode[n]
    print(f"paired h4 s0 − {n} per episode (m):", diff.round(4).tolist(), f"mean {diff.mean():.4f}")
# the same drones without the estimate noise: the controller sees the true state
base = get_physics(ph)
quiet = dataclasses.replace(base, name=f"{ph}-quiet", effects=dataclasses.replace(base.effects, estimate=None))
for n in ("analytical", "residual h4 s0", "residual h4 s4"):
    m = models[n]
    d = R.evaluate(quiet, "mppi", trajs, model=m.for_inference() if n != "analytical" else m, mppi_cfg=OURS,
                   progress=False).episodes
    print("no estimate noise: eval mppi", n, f"pos={d.pos_err.mean():.4f} rot={d.rot_err.mean():.4f} "
          f"crash={d.crashed.mean():.2f} du={d.du_mean.mean():.1f}", d.pos_err.round(3).tolist(), flush=True)
# trained on what the controller sees: inputs with the world's estimate noise
noisy = dataclasses.replace(TrainConfig.default("mlp-residual"), input_noise=True)
for h, j in ((4, 4), (4, 0), (4, 8), (8, 8)):
    m, _ = train_model("mlp-residual", ds, noisy,
                       MLPConfig(kind="mlp-residual", batch_norm=False, history=h, state_history=j), progress=False)
    pe = prediction_error(m, test)
    print(f"input_noise h{h} s{j}: prediction pos err (m) by horizon",
          pe.set_index("horizon_s").pos_err_m.round(4).to_dict(), flush=True)
    d = R.evaluate(ph, "mppi", trajs, model=m.for_inference(), mppi_cfg=OURS, progress=False).episodes
    print(f"input_noise h{h} s{j}: eval mppi", f"pos={d.pos_err.mean():.4f} rot={d.rot_err.mean():.4f} "
          f"crash={d.crashed.mean():.2f} du={d.du_mean.mean():.1f}", d.pos_err.round(3).tolist(), flush=True)
print("total", f"{time.time() - t0:.0f}s")
