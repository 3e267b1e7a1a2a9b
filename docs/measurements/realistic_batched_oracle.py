"""Issue 13: the oracle of `realistic-random` in one batched flight — `models.history.DroneBatchOracle` (session 22).

Until now the family's oracle flew each evaluation episode alone on its drone with that drone's exact model
(`evaluation.per_drone.evaluate_each_drone`, eager: 8837 s of flights for 100 episodes in session 17), too slow for
the pipeline. The registry's oracle of the family is now one model whose state carries each drone's motor lag,
latency, mass, inertia, kf, km and steady wind; `runner.evaluate` binds it to the drones it flies, so the 100
episodes fly as one batch, compiled, like any other row. No setting is chosen here: the oracle flies `OURS` on the
evaluation set (seed 12345, 100 episodes) on the drones of simulator seeds 0 (the dataset's draws) and 1 (drones no
dataset drew). Seed 0 is paired with the committed rows of the per-drone oracle (`realistic_random_oracle_episodes.
csv`: the same drones and tasks; flown before MPPI's sampling noise followed the drone id, so with other noise draws)
and of the analytical model; both seeds with the identified network's (`realistic_identified_episodes.csv`). Run:
`.venv/bin/python docs/measurements/realistic_batched_oracle.py`; writes realistic_batched_oracle_episodes.csv
(output in realistic_batched_oracle.txt).
"""
import time
from pathlib import Path

import pandas as pd
import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.quad import OURS
from quadmppi.core.io import atomic_write
from quadmppi.core.threads import configure_threads
from quadmppi.evaluation.stats import paired_from_episodes
from quadmppi.models.registry import physical_model

PH, N = "realistic-random", 100
HERE = Path(__file__).parent
configure_threads()
torch.set_flush_denormal(True)

old = pd.read_csv(HERE / "realistic_random_oracle_episodes.csv")
old = old[old.model.isin(["oracle", "analytical"])].assign(model=lambda d: d.model.replace("oracle", "oracle-each"))
ident = pd.read_csv(HERE / "realistic_identified_episodes.csv")
flown = []
for sim_seed in (0, 1):
    t0 = time.perf_counter()
    eps, times = R.run_table([R.Setup(PH, "oracle", "mppi", "controlled")], lambda ph, name: physical_model(name, ph),
                             N, OURS, seed=R.EVAL_SEED, compile=True, progress=False, executor="serial",
                             sim_seed=sim_seed)
    eps = eps.assign(sim_seed=sim_seed)
    flown.append(eps)
    print(f"sim seed {sim_seed}: batched oracle {time.perf_counter() - t0:.0f} s in all, {times.wall_s.iloc[0]:.0f} s "
          f"of flight, {eps.ms_per_step.iloc[0]:.3f} ms per episode and control step (E = {N}, compiled, "
          f"{torch.get_num_threads()} threads); crashes: {list(eps.episode[eps.crashed])}")
    peers = [ident[(ident.sim_seed == sim_seed) & (ident.model == "identified")]] + ([old] if sim_seed == 0 else [])
    every = pd.concat([eps, *peers], ignore_index=True)  # a committed file's missing columns: NaN
    print(R.summarize(every)[["model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean",
                              "crash_rate"]].round(4).to_string())
    for b in ("oracle-each", "identified", "analytical"):
        for metric in ("pos_err", "rot_err"):
            if b in set(every.model):
                r = paired_from_episodes(every, PH, "oracle", b, metric=metric, n_boot=5000)
                print(f"  {b:12s} / batched oracle {metric}: {r.mean_b:.4f} / {r.mean_a:.4f} = "
                      f"{r.mean_b / r.mean_a:.3f} [{1 - r.rel_ci[1]:.3f}, {1 - r.rel_ci[0]:.3f}]")
atomic_write(HERE / "realistic_batched_oracle_episodes.csv",
             lambda t: pd.concat(flown, ignore_index=True).to_csv(t, index=False))
