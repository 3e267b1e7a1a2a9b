"""Issue 13 at small scale: does a bank of motor-speed estimates help the residual network with history?

The 8-motion network (4 commands + 8 motions, noise-trained) is 1.4× the oracle on `realistic`: 4 past commands
reach back 83 ms, while a 72 ms motor lag remembers ≈ 3τ = 220 ms of commands. `MLPConfig.motor_taus` adds the
commands filtered as first-order motors with τ 30 / 60 / 120 ms (the family's range; an estimate of the motor
speeds, not the drone's own τ). Chosen here, never on the evaluation set: 20-episode × 9-drone datasets of both
worlds (seed 0, per-drone streams), networks trained by `TrainConfig.default` with input noise (seed 0), and
16 episodes of seed 777 (evaluation families; neither the evaluation nor the tuning set), `OURS`, eager, paired
per episode. Run: `.venv/bin/python docs/measurements/realistic_motor_select.py [work_dir]` (output in
realistic_motor_select.txt).
"""
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.quad import OURS
from quadmppi.core.threads import configure_threads
from quadmppi.data.dataset import DatasetConfig, generate_dataset, load_dataset
from quadmppi.learning.checkpoints import load_model, save_model
from quadmppi.learning.prediction import prediction_error
from quadmppi.learning.training import TrainConfig, train_model
from quadmppi.models.learned import MLPConfig
from quadmppi.models.registry import physical_model

PHYS = ("realistic", "realistic-random")
NETS = {"motions8": MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=8),
        "motions8-motors": MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=8,
                                     motor_taus=(0.03, 0.06, 0.12))}
work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic_motor_select")
configure_threads()
torch.set_flush_denormal(True)
t0 = time.perf_counter()
tcfg = dataclasses.replace(TrainConfig.default("mlp-residual"), input_noise=True)
for ph in PHYS:
    path = work / "data" / f"{ph}.parquet"
    if not path.exists():
        generate_dataset(DatasetConfig(physics=ph, n_episodes=20, n_drones=9, seed=0), work / "data",
                         progress=False, workers=2)
    ds = load_dataset(path)
    for name, mcfg in NETS.items():
        ck = work / "models" / f"{ph}-{name}.pt"
        if not ck.exists():
            net, hist = train_model("mlp-residual", ds, tcfg, mcfg, progress=False)
            save_model(ck, net, ds, tcfg, hist)
        pe = prediction_error(load_model(ck, ds.hash), ds.split("test"))
        print(f"[{time.perf_counter() - t0:5.0f} s] {ph} {name}: prediction pos err (m)",
              pe.set_index("horizon_s").pos_err_m.round(4).to_dict(), flush=True)
    pe = prediction_error(physical_model("analytical", ph), ds.split("test"))
    print(f"{ph} analytical: prediction pos err (m)", pe.set_index("horizon_s").pos_err_m.round(4).to_dict())


def get(ph: str, name: str) -> torch.nn.Module:
    """The analytical / oracle model of a world, or a learned model from the work folder."""
    if name in ("analytical", "oracle"):
        return physical_model(name, ph)
    return load_model(work / "models" / f"{ph}-{name}.pt", load_dataset(work / "data" / f"{ph}.parquet").hash)


setups = [R.Setup(ph, m, "mppi", "controlled") for ph in PHYS
          for m in (*NETS, *(("oracle",) if ph == "realistic" else ()))]
eps, _ = R.run_table(setups, get, 16, OURS, seed=777, progress=False, executor="processes")
for s in setups:
    d = eps[(eps.physics == s.physics) & (eps.model == s.model)]
    print(f"{s.physics:16s} {s.model:16s} pos={d.pos_err.mean():.4f} rot={d.rot_err.mean():.4f} "
          f"crash={d.crashed.mean():.2f} du={d.du_mean.mean():.0f}", d.pos_err.round(3).tolist())
rng = np.random.default_rng(0)
for ph in PHYS:
    a, b = (eps[(eps.physics == ph) & (eps.model == n)].sort_values("episode").pos_err.to_numpy() for n in NETS)
    boot = [b[i].mean() / a[i].mean() for i in rng.integers(0, len(a), (5000, len(a)))]
    print(f"{ph}: motors / motions8 = {b.mean() / a.mean():.3f} [{np.quantile(boot, 0.025):.3f}, "
          f"{np.quantile(boot, 0.975):.3f}], better on {(b < a).sum()} of {len(a)}")
print(f"total {time.perf_counter() - t0:.0f} s")
