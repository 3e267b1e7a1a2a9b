"""Issue 13 at full size: the residual network with a bank of motor-speed estimates (session 16).

Chosen at small scale (`realistic_motor_select.py`): on `realistic` 4 commands + 8 motions + motor estimates with
τ 30 / 60 / 120 ms (`MLPConfig.motor_taus`) flew 0.76× the 8-motion network's error [0.69, 0.85]; on
`realistic-random` no difference (1.07× [0.87, 1.36]). Here, from today's code alone (per-drone random streams):
100-episode × 27-drone datasets of both worlds (seed 0), both networks per world (`TrainConfig.default`, input noise,
seed 0), prediction error on each test split, then a **selection** on 32 episodes of seed 777 (neither the
evaluation nor the tuning set): the world's mlp-residual row is the network with the lower mean error there. Then the
evaluation set (seed 12345, 100 episodes, `OURS`, compiled): analytical, both networks and (on `realistic`) the
oracle, paired per episode. Run: `.venv/bin/python docs/measurements/realistic_motors16.py [work_dir]`; writes
realistic_motors16_{prediction,select,table1,paired}.csv beside this script, the episodes into the work folder.
"""
import dataclasses
import sys
import time
from pathlib import Path

import pandas as pd
import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.quad import OURS
from quadmppi.core.io import atomic_write
from quadmppi.core.threads import configure_threads
from quadmppi.data.dataset import DatasetConfig, generate_dataset, load_dataset
from quadmppi.evaluation.stats import paired_from_episodes
from quadmppi.learning.checkpoints import load_model, save_model
from quadmppi.learning.prediction import prediction_error
from quadmppi.learning.training import TrainConfig, train_model
from quadmppi.models.learned import MLPConfig
from quadmppi.models.registry import physical_model

PHYS = ("realistic", "realistic-random")
NETS = {"motions8": MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=8),
        "motions8-motors": MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=8,
                                     motor_taus=(0.03, 0.06, 0.12))}
HERE = Path(__file__).parent
work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic16")
configure_threads()
torch.set_flush_denormal(True)
t0 = time.perf_counter()


def log(msg: str) -> None:
    """Print msg after the seconds since the start."""
    print(f"[{time.perf_counter() - t0:5.0f} s] {msg}", flush=True)


tcfg = dataclasses.replace(TrainConfig.default("mlp-residual"), input_noise=True)
pred = []
for ph in PHYS:
    path = work / "data" / f"{ph}.parquet"
    if not path.exists():
        generate_dataset(DatasetConfig(physics=ph, n_episodes=100, n_drones=27, seed=0), work / "data",
                         progress=False, workers=2)
    ds = load_dataset(path)
    log(f"{ph}: dataset {len(ds.df)} rows, {ds.hash[:12]}")
    for name, mcfg in NETS.items():
        ck = work / "models" / f"{ph}-{name}.pt"
        if not ck.exists():
            net, hist = train_model("mlp-residual", ds, tcfg, mcfg, progress=False)
            save_model(ck, net, ds, tcfg, hist)
            log(f"{ph}: trained {name}")
    test = ds.split("test")
    for name in ("analytical", *NETS, *(("oracle",) if ph == "realistic" else ())):
        m = physical_model(name, ph) if name in ("analytical", "oracle") else load_model(
            work / "models" / f"{ph}-{name}.pt", ds.hash)
        pred.append(prediction_error(m, test).assign(physics=ph, model=name))
pred = pd.concat(pred, ignore_index=True)
atomic_write(HERE / "realistic_motors16_prediction.csv", lambda t: pred.to_csv(t, index=False))
print(pred.pivot_table(index=["physics", "model"], columns="horizon_s", values="pos_err_m").round(4).to_string())


def get(ph: str, name: str) -> torch.nn.Module:
    """The analytical / oracle model of a world, or a learned model from the work folder."""
    if name in ("analytical", "oracle"):
        return physical_model(name, ph)
    return load_model(work / "models" / f"{ph}-{name}.pt", load_dataset(work / "data" / f"{ph}.parquet").hash)


sel_setups = [R.Setup(ph, m, "mppi", "controlled") for ph in PHYS for m in NETS]
sel, _ = R.run_table(sel_setups, get, 32, OURS, seed=777, compile=True, progress=False, executor="processes")
sel_table = R.summarize(sel)
atomic_write(HERE / "realistic_motors16_select.csv", lambda t: sel_table.to_csv(t, index=False))
chosen = {ph: min(NETS, key=lambda n: sel[(sel.physics == ph) & (sel.model == n)].pos_err.mean()) for ph in PHYS}
log(f"selection (32 episodes of seed 777): {chosen}")
print(sel_table[["physics", "model", "pos_err_mean", "rot_err_mean", "crash_rate", "du_mean"]].round(4).to_string())

setups = [R.Setup(ph, m, "mppi", "controlled") for ph in PHYS
          for m in ("analytical", *NETS, *(("oracle",) if ph == "realistic" else ()))]
eps, _ = R.run_table(setups, get, 100, OURS, seed=12345, compile=True, progress=False, executor="processes")
atomic_write(work / "realistic_motors16_episodes.parquet", eps.to_parquet)
table = R.summarize(eps)
atomic_write(HERE / "realistic_motors16_table1.csv", lambda t: table.to_csv(t, index=False))
print(table[["physics", "model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean", "crash_rate",
             "du_mean"]].round(4).to_string())
rows = []
for ph in PHYS:
    for a, b in [("motions8", "motions8-motors"), ("analytical", chosen[ph])] + (
            [("oracle", chosen[ph])] if ph == "realistic" else []):
        for metric in ("pos_err", "rot_err"):
            r = paired_from_episodes(eps, ph, a, b, metric=metric, n_boot=5000)
            rows.append({"physics": ph, "a": a, "b": b, "metric": metric, "mean_a": r.mean_a, "mean_b": r.mean_b,
                         "ratio_b_over_a": r.mean_b / r.mean_a, "ratio_ci_lo": 1 - r.rel_ci[1],
                         "ratio_ci_hi": 1 - r.rel_ci[0], "chosen": chosen[ph]})
paired = pd.DataFrame(rows)
atomic_write(HERE / "realistic_motors16_paired.csv", lambda t: paired.to_csv(t, index=False))
print(paired.round(4).to_string())
log("done")
