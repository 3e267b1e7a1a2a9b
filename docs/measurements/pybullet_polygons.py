"""Issue 15: why MPPI with the analytical model loses to the PID on `pybullet`'s polygons, and what fixes it.

The generalisation set's 12 polygon episodes of each half, on `pybullet`: the PID, MPPI (Table 1's settings:
feed-forward nominal, AR(1) noise ρ 0.8, rate cost 2.4, model-error estimate β 0.5) with the analytical model,
and the same MPPI with the analytical model plus PyBullet's damping law (−d(1 + |v|)v, −d(1 + |ω|)ω,
d = 0.04 1/s: the one effect by which `pybullet` differs from the analytical model; the oracle's 'damping'),
and the analytical model with the estimate's velocity slope (`MPPIConfig.observer_slope` 0.02, DESIGN §7.16;
chosen on the tune half, Table 1's setting since session 11).
Run: `.venv/bin/python docs/measurements/pybullet_polygons.py` (≈ 3 min on the 2-core VM, 2 threads; output in
pybullet_polygons.txt).
"""
from dataclasses import replace

import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.mppi import MPPIConfig
from quadmppi.core.params import cf2x
from quadmppi.models.analytical import AnalyticalModel

torch.set_num_threads(2)
torch.set_flush_denormal(True)
cfg = MPPIConfig(K=512, T=16, sigma=0.01, ess=20.0, nominal="feedforward", noise_rho=0.8, du_weight=2.4,
                 observer_gain=0.5)
runs = {"analytical": (AnalyticalModel(cf2x()), cfg),
        "analytical, velocity slope": (AnalyticalModel(cf2x()), replace(cfg, observer_slope=0.02)),
        "analytical+damping": (AnalyticalModel(cf2x(), effects=("damping",)), cfg)}
for half in ("tune", "report"):
    trajs, cols = R._task_set("gen-" + half, 50, 0, "pybullet")
    polygons = [tr for tr, task in zip(trajs, cols["task"], strict=True) if task == "polygon"]
    pid = R.evaluate("pybullet", "pid", polygons, progress=False).episodes
    line = [f"gen-{half}: {len(polygons)} polygons, PID {pid.pos_err.mean():.5f} m (rot {pid.rot_err.mean():.4f})"]
    for name, (model, c) in runs.items():
        e = R.evaluate("pybullet", "mppi", polygons, model=model, mppi_cfg=c, compile=True, progress=False).episodes
        line.append(f"MPPI {name} {e.pos_err.mean():.5f} m (rot {e.rot_err.mean():.4f})")
    print("; ".join(line), flush=True)
