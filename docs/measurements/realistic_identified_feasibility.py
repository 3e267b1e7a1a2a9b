"""Issue 13: would the analytical model of an *estimated* drone fly the crashing lines (session 21, feasibility)?

The estimating networks crash evaluation episodes 54 and 90 (the fastest short lines) where the per-drone oracle
flies. Here each listed episode is flown alone with MPPI (``OURS``) on its drone's exact model
(``models.history.exact_model``) with the parameters off by φ's estimate errors (session 20's RMSE at t ≥ 1 s on
measured logs: τ_m 13.4 ms, latency 0.70 substeps (rounded to a whole one), mass 4.6 %, inertia 10 %, kf 4.5 %,
steady wind 0.44 m/s; one normal draw per episode and parameter, seeded by the episode), paired with the committed
exact oracle rows (``realistic_random_oracle_episodes.csv``; ``SCALE`` 0 reproduces them). Run:
``.venv/bin/python docs/measurements/realistic_identified_feasibility.py 54,90,86,94,0,1,2,3 1.0`` (episodes, error
scale; output in realistic_identified_feasibility.txt).
"""
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.quad import OURS
from quadmppi.core.executor import using_executor
from quadmppi.core.threads import configure_threads
from quadmppi.evaluation.runner import evaluate
from quadmppi.models.history import MotorLagModel, exact_model
from quadmppi.sim import make_sim
from quadmppi.sim.effects import Latency, MotorLag

PH = "realistic-random"
EPS = [int(v) for v in sys.argv[1].split(",")]
N = 100
SCALE = float(sys.argv[2]) if len(sys.argv) > 2 else 1.0
# φ's estimate RMSE at t >= 1 s (session 20): tau 13.4 ms, latency 0.70, mass 0.046, inertia 0.10, kf 0.045, wind 0.44
RMSE = dict(tau=0.0134, lat=0.70, mass=0.046, inertia=0.10, kf=0.045, wind=0.44)
configure_threads()
torch.set_flush_denormal(True)
tasks = R.eval_tasks(N)
trajs = [t.trajectory() for t in tasks]


def perturbed(i: int, scale: float) -> MotorLagModel:
    """Drone i's exact model with its parameters off by ``scale`` × φ's RMSE (the draws seeded by i)."""
    sim = make_sim(PH, 1, drone_ids=[i], seed=0)
    try:
        e = sim.drone_effects[0]
        rng = np.random.default_rng(1000 + i)
        z = rng.standard_normal(9) * scale
        tau = max(0.01, e.motor.tau_s + RMSE["tau"] * z[0])
        lat = int(np.clip(round(e.latency.substeps + RMSE["lat"] * z[1]), 0, 9))
        sp = e.spread
        fx = 1 + RMSE["inertia"] * z[2]
        ixx, iyy, izz = sp.inertia
        izz2 = izz * (1 + RMSE["inertia"] * z[3])
        ixx2, iyy2 = ixx * fx, iyy * fx
        p0 = sim.params.inertia
        izz2 = min(izz2, 0.999 * (ixx2 * p0[0] + iyy2 * p0[1]) / p0[2])
        inert = (ixx2, iyy2, izz2)
        sp2 = dataclasses.replace(sp, mass=sp.mass * (1 + RMSE["mass"] * z[5]), inertia=inert,
                                  kf=sp.kf * (1 + RMSE["kf"] * z[6]))
        st = e.wind.steady
        w2 = dataclasses.replace(e.wind, steady=(st[0] + RMSE["wind"] * z[7], st[1] + RMSE["wind"] * z[8], st[2]))
        e2 = dataclasses.replace(e, motor=MotorLag(tau), latency=Latency(lat), spread=sp2, wind=w2)
        return exact_model(e2, params=sim.params, aero=tuple(getattr(sim, "aero", ())),
                           damping=getattr(sim, "damping", None))
    finally:
        sim.close()


def one(i: int) -> pd.DataFrame:
    """Episode i flown alone on drone i with its perturbed model."""
    model = perturbed(i, SCALE)
    res = evaluate(PH, "mppi", [trajs[i]], model=model, mppi_cfg=OURS, q="controlled", progress=False,
                   drone_ids=[i], sim_seed=0)
    return res.episodes.assign(episode=i)


t0 = time.perf_counter()
with using_executor("processes") as ex:
    out = ex.map(one, EPS, [f"ep {i}" for i in EPS], cost=[trajs[i].duration for i in EPS])
df = pd.concat(out, ignore_index=True)
df["model"] = f"perturbed x{SCALE}"
print(df[["episode","pos_err","rot_err","crashed","tilt_max"]].to_string())
ora = pd.read_csv(Path(__file__).parent / "realistic_random_oracle_episodes.csv")
ora = ora[ora.model == "oracle"].set_index("episode").loc[df.episode]
d = df.set_index("episode")
print(f"{time.perf_counter()-t0:.0f} s; perturbed x{SCALE}: pos {d.pos_err.mean():.4f} rot {d.rot_err.mean():.4f} "
      f"crash {d.crashed.mean():.2f} {list(d.index[d.crashed])}; oracle pos {ora.pos_err.mean():.4f} "
      f"crash {ora.crashed.mean():.2f}; ratio {d.pos_err.mean()/ora.pos_err.mean():.3f}")
rng = np.random.default_rng(0)
a, b = ora.pos_err.to_numpy(), d.pos_err.to_numpy()
bs = [(b[j].mean() / a[j].mean()) for j in (rng.integers(0, len(a), len(a)) for _ in range(5000))]
print("paired ratio CI", np.percentile(bs, [2.5, 97.5]).round(3))
