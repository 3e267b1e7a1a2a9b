"""Issue 13 at full size: the residual network that sees its recent motions, trained on the controller's noisy view.

Session 13. `MLPConfig.state_history` = 4 adds the velocity and body-rate changes of the 4 last steps to the
4 past commands, and `TrainConfig.input_noise` trains the network on inputs that carry the world's estimate noise
(what MPPI feeds it) against the true motion. Chosen at small scale on 8 episodes of seed 777
(`realistic_motion_history.py`; neither the evaluation set nor a tuning set), reported here on the evaluation
set (seed 12345, 100 episodes, "controlled" Q, `control.quad.OURS`, compiled, the processes executor).

Datasets of 100 episodes × 27 drones (seed 0, the 240 Hz attitude-loop PID, as `realistic_table1.py`), per
world: `mlp-paper`, `mlp-residual` with 4 past commands (the session-6 model, `TrainConfig.default`) and the
new one (4 commands + 4 motions, `input_noise=True`), prediction error on each test split, Table 1 rows (PID,
analytical, mlp-paper, both residual networks, oracle on `realistic`) and paired comparisons by episode.

Run: `.venv/bin/python docs/measurements/realistic_motion.py [work_dir]` (default /tmp/realistic14; stages whose
files exist are reused). Writes realistic_motion_table1.csv, realistic_motion_prediction.csv and
realistic_motion_paired.csv beside this script.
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
from quadmppi.sim.physics import get_physics

PHYS = ("realistic", "realistic-random")
work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic14")
SMOKE = len(sys.argv) > 2 and sys.argv[2] == "smoke"  # tiny sizes, to check the script runs (outputs in work_dir)
HERE = work if SMOKE else Path(__file__).parent
N_DATA, N_DRONES, N_EVAL = (6, 4, 2) if SMOKE else (100, 27, 100)
data, models = work / "data", work / "models"
models.mkdir(parents=True, exist_ok=True)
configure_threads()
torch.set_flush_denormal(True)
t0 = time.perf_counter()
VARIANTS = {  # name: (kind, model config, training config)
    "mlp-paper": ("mlp-paper", MLPConfig.default("mlp-paper"), TrainConfig.default("mlp-paper")),
    "mlp-residual-commands": ("mlp-residual", MLPConfig(kind="mlp-residual", batch_norm=False, history=4),
                              TrainConfig.default("mlp-residual")),
    "mlp-residual-motions": ("mlp-residual",
                             MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=4),
                             dataclasses.replace(TrainConfig.default("mlp-residual"), input_noise=True)),
}


def log(msg: str) -> None:
    """Print msg with the seconds since the start."""
    print(f"[{time.perf_counter() - t0:6.0f} s] {msg}", flush=True)


def tiny(cfg: TrainConfig) -> TrainConfig:
    """The training config, cut to one epoch and 3 fine-tuning steps in smoke mode."""
    return dataclasses.replace(cfg, epochs=1, rollout_iters=3 if cfg.rollout_steps else 0) if SMOKE else cfg


pred_rows = []
for ph in PHYS:
    path = data / f"{ph}.parquet"
    if not path.exists():
        generate_dataset(DatasetConfig(physics=ph, n_episodes=N_DATA, n_drones=N_DRONES, seed=0), data, progress=False,
                         workers=2)
    ds = load_dataset(path)
    log(f"{ph}: dataset {len(ds.df)} rows")
    for name, (kind, mcfg, tcfg) in VARIANTS.items():
        ck = models / f"{ph}-{name}.pt"
        if not ck.exists():
            net, hist = train_model(kind, ds, tiny(tcfg), mcfg, progress=False)
            save_model(ck, net, ds, tiny(tcfg), hist)
            log(f"{ph}: trained {name} ({len(hist)} epochs / blocks)")
    test = ds.split("test")
    cand = {n: load_model(models / f"{ph}-{n}.pt", ds.hash) for n in VARIANTS}
    cand["analytical"] = physical_model("analytical", ph)
    if get_physics(ph).has_oracle:
        cand["oracle"] = physical_model("oracle", ph)
    for name, m in cand.items():
        pred_rows.append(prediction_error(m, test).assign(physics=ph, model=name))
pred = pd.concat(pred_rows, ignore_index=True)
atomic_write(HERE / "realistic_motion_prediction.csv", lambda t: pred.to_csv(t, index=False))
log("prediction error (m) at each horizon:\n" + pred.pivot_table(index=["physics", "model"], columns="horizon_s",
                                                                   values="pos_err_m").round(4).to_string())


def get(ph: str, name: str) -> torch.nn.Module:
    """A model of a world by setup name: the physical ones built, the learned ones from work_dir."""
    if name in ("analytical", "oracle"):
        return physical_model(name, ph)
    return load_model(models / f"{ph}-{name}.pt", load_dataset(data / f"{ph}.parquet").hash)


setups = []
for ph in PHYS:
    setups.append(R.Setup(ph, "none", "pid", "none"))
    names = ["analytical", *VARIANTS] + (["oracle"] if get_physics(ph).has_oracle else [])
    setups += [R.Setup(ph, n, "mppi", "controlled") for n in names]
episodes, times = R.run_table(setups, get, N_EVAL, OURS, seed=12345, compile=True, progress=False,
                              executor="processes")
atomic_write(work / "realistic_motion_episodes.parquet", episodes.to_parquet)
table = R.summarize(episodes)
atomic_write(HERE / "realistic_motion_table1.csv", lambda t: table.to_csv(t, index=False))
log("Table 1:\n" + table[["physics", "model", "controller", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi",
                          "rot_err_mean", "crash_rate", "du_mean"]].round(4).to_string())
rows = []
for ph in PHYS:
    pairs = [("analytical", "mlp-residual-motions"), ("mlp-residual-commands", "mlp-residual-motions"),
             ("none", "mlp-residual-motions")] + ([("oracle", "mlp-residual-motions")] if ph == "realistic" else [])
    for a, b in pairs:
        for metric in ("pos_err", "rot_err"):
            r = paired_from_episodes(episodes, ph, a, b, metric=metric, n_boot=5000)
            rows.append({"physics": ph, "a": a, "b": b, "metric": metric, "mean_a": r.mean_a, "mean_b": r.mean_b,
                         "ratio_b_over_a": r.mean_b / r.mean_a, "ratio_ci_lo": 1 - r.rel_ci[1],
                         "ratio_ci_hi": 1 - r.rel_ci[0], "diff_ci_lo": r.diff_ci[0], "diff_ci_hi": r.diff_ci[1]})
paired = pd.DataFrame(rows)
atomic_write(HERE / "realistic_motion_paired.csv", lambda t: paired.to_csv(t, index=False))
log("paired (b against a, bootstrap 5000):\n" + paired.round(4).to_string())
