"""Issue 15: what MPPI's |Δu| is made of and what the noise σ buys (DESIGN §7.16, 'The noise σ is the smoothness knob').

On Table 1's tuning set (seed 54321) and the generalisation tune half — never the reported sets — the PID and MPPI
(`OURS` with one setting changed, compiled, 2 threads) per physics × model; prints mean position and rotation
error, mean |Δu| (RPM per step), its ratio to the PID's (all episodes, and episodes neither crashed), crashes and,
on the generalisation set, the error per family (* where above the PID's).
Run: `.venv/bin/python docs/measurements/sigma_smoothness.py MODELS DATA SET N PHYSICS MODELS [name:key=value;...]`,
e.g. `... models data eval 20 pybullet-aero analytical,mlp-paper s005:sigma=0.005 s0075:sigma=0.0075` or
`... models data gen-tune 24 pybullet analytical s005:sigma=0.005` (session 12: the same code as /tmp/s12/du.py and
gen.py, which produced the numbers, on the models of an empty-tree build of stages 00–02 at commit da47022).
"""
import sys
from dataclasses import replace

import pandas as pd
import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.quad import OURS
from quadmppi.learning.checkpoints import get_model

torch.set_num_threads(2)
torch.set_flush_denormal(True)
models_dir, data_dir, task_set, n = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
physics, names = sys.argv[5].split(","), sys.argv[6].split(",")
variants = {"base": {}}
for arg in sys.argv[7:]:
    label, kv = arg.split(":")
    variants[label] = {k: int(v) if v.isdigit() else float(v) for k, v in (p.split("=") for p in kv.split(";"))}
for ph in physics:
    trajs, cols = R._task_set(task_set, n, 54321, ph)
    fam = pd.Series(cols["task"])
    pid = R.evaluate(ph, "pid", trajs, progress=False).episodes
    gp = pid.pos_err.groupby(fam).mean()
    print(f"{ph} PID err {pid.pos_err.mean():.5f} du {pid.du_mean.mean():.1f} crash {pid.crashed.mean():.2f} | "
          + " ".join(f"{k}:{v:.4f}" for k, v in gp.items()), flush=True)
    for name in names:
        model = get_model(ph, name, models_dir, data_dir)
        for label, kw in variants.items():
            e = R.evaluate(ph, "mppi", trajs, model=model, mppi_cfg=replace(OURS, **kw), compile=True,
                           progress=False).episodes
            ok = ~(e.crashed.to_numpy() | pid.crashed.to_numpy())
            g = e.pos_err.groupby(fam).mean()
            print(f"  {ph} {name} {label}: err {e.pos_err.mean():.5f} rot {e.rot_err.mean():.4f} "
                  f"du {e.du_mean.mean():.1f} ratio {e.du_mean.mean() / pid.du_mean.mean():.3f} "
                  f"ok-ratio {e.du_mean[ok].mean() / pid.du_mean[ok].mean():.3f} crash {e.crashed.mean():.2f} | "
                  + " ".join(f"{k}:{v:.4f}{'*' if v > gp[k] else ''}" for k, v in g.items()), flush=True)
