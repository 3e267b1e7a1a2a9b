"""Issue 13 at small scale: does an ensemble of residual networks (with history) beat one of them on `realistic-random`?

A 20-episode × 9-drone `realistic-random` dataset flown by the PID (seed 0); five mlp-residual networks with a
4-command history (TrainConfig.default, seeds 0–4), each alone and their mean (`models.ensemble.ResidualEnsemble`);
prediction error on the dataset's test split, then 8 episodes of seed 777 (evaluation families, neither the
evaluation set nor the tuning set) with the PID and MPPI (`OURS`, eager) with the analytical model, member 0 and
the five-member ensemble. Run: `.venv/bin/python docs/measurements/realistic_ensemble.py [out_dir]`
(output in realistic_ensemble.txt).
"""
import sys
import time
from dataclasses import replace

import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.quad import OURS
from quadmppi.core.params import DT_CTRL
from quadmppi.data.dataset import DatasetConfig, generate_dataset, load_dataset
from quadmppi.learning.prediction import prediction_error
from quadmppi.learning.training import TrainConfig, train_model, windows
from quadmppi.models.ensemble import ResidualEnsemble
from quadmppi.models.learned import MLPConfig
from quadmppi.models.registry import physical_model

torch.set_num_threads(2)
t0 = time.time()
ph = "realistic-random"
out = sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic_ensemble"
ds = load_dataset(generate_dataset(DatasetConfig(physics=ph, n_episodes=20, n_drones=9, seed=0), out,
                                   progress=False, workers=2))
print("dataset rows", len(ds.df), f"{time.time() - t0:.0f}s", flush=True)
members = []
for seed in range(5):
    m, _ = train_model("mlp-residual", ds, replace(TrainConfig.default("mlp-residual"), seed=seed),
                       MLPConfig(kind="mlp-residual", batch_norm=False, history=4), progress=False)
    members.append(m)
    print(f"trained member {seed}", f"{time.time() - t0:.0f}s", flush=True)
models = {"analytical": physical_model("analytical", ph)} | {f"member {i}": m for i, m in enumerate(members)}
models["ensemble of 5"] = ResidualEnsemble(members)
test = ds.split("test")
for n, m in models.items():
    pe = prediction_error(m, test)
    print("prediction pos err (m) by horizon", n, pe.set_index("horizon_s").pos_err_m.round(4).to_dict(), flush=True)
# is the members' disagreement a sign of the ensemble's error? 0.5 s open-loop windows of the test split
k = round(0.5 / DT_CTRL)
xs, us = windows(test, k, stride=round(0.5 / DT_CTRL), model=members[0])
with torch.no_grad():
    pos = torch.stack([m.rollout(xs[:, 0], us)[:, k, 0:3] for m in members])  # (5, windows, 3)
spread = pos.std(0, correction=0).norm(dim=-1)
err = (pos.mean(0) - xs[:, k, 0:3]).norm(dim=-1)
rho = torch.corrcoef(torch.stack([a.argsort().argsort().double() for a in (spread, err)]))[0, 1].item()
print(f"0.5 s windows {len(xs)}: members' spread {spread.mean():.4f} m vs the ensemble's error {err.mean():.4f} m "
      f"(ratio {spread.mean() / err.mean():.2f}); Spearman correlation spread–error {rho:.2f}", flush=True)
trajs = [t.trajectory() for t in R.eval_tasks(8, seed=777)]
d = R.evaluate(ph, "pid", trajs, progress=False).episodes
print("eval pid", f"pos={d.pos_err.mean():.4f} rot={d.rot_err.mean():.4f} crash={d.crashed.mean():.2f} "
      f"du={d.du_mean.mean():.1f}", flush=True)
per_episode = {}
for n in ("analytical", "member 0", "ensemble of 5"):
    r = R.evaluate(ph, "mppi", trajs, model=models[n].for_inference() if n != "analytical" else models[n],
                   mppi_cfg=OURS, progress=False)
    d = r.episodes
    per_episode[n] = d.pos_err.to_numpy()
    print("eval mppi", n, f"pos={d.pos_err.mean():.4f} rot={d.rot_err.mean():.4f} crash={d.crashed.mean():.2f} "
          f"du={d.du_mean.mean():.1f} wall={r.wall_s:.0f}", flush=True)
diff = per_episode["member 0"] - per_episode["ensemble of 5"]
print("paired member 0 − ensemble per episode (m):", diff.round(4).tolist(), f"mean {diff.mean():.4f}")
print("total", f"{time.time() - t0:.0f}s")
