"""Issue 13: on-policy data for `realistic-random` (data aggregation, session 18).

The twelve-motion network crashes 3 % of the evaluation flights on drones that the per-drone oracle flies (session
17): MPPI flies it to tilts of 0.7–1 rad that the PID bootstrap data seldom holds. Here MPPI with the network flies
300 training tasks on drones of their own (``evaluation.onpolicy``: seed 4711 for tasks and drones, disjoint from
the dataset's drones, the evaluation's and its tasks), the flights join the dataset (``aggregate``) and the network
is trained again with the same recipe; a second round flies the new network (seed 4712) and trains once more. The
rounds are chosen against the twelve-motion network on 32 episodes of seed 777; the best is flown on the evaluation
set (seed 12345, 100, `OURS`) only if it beats it there (fewer crashes, then a lower error), paired with the
session-16/17 rows (oracle per drone included). Run after `realistic_random_oracle.py`: `.venv/bin/python
docs/measurements/realistic_onpolicy.py [base_dir] [work_dir]` (output in realistic_onpolicy.txt).
"""
import dataclasses
import sys
import time
from pathlib import Path

import pandas as pd
import torch

import quadmppi.evaluation.runner as R
from quadmppi.control.quad import OURS
from quadmppi.core.threads import configure_threads
from quadmppi.data.dataset import load_dataset
from quadmppi.evaluation.onpolicy import ONPOLICY_SEED, OnPolicyConfig, aggregate, fly_onpolicy
from quadmppi.evaluation.stats import paired_from_episodes
from quadmppi.learning.checkpoints import load_model, save_model
from quadmppi.learning.prediction import prediction_error
from quadmppi.learning.training import TrainConfig, train_model
from quadmppi.models.learned import MLPConfig

PH, BASE_NET, ROUNDS, N_FLIGHTS = "realistic-random", "motions12", 2, 300
base = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic16")
work = Path(sys.argv[2] if len(sys.argv) > 2 else "/tmp/realistic18")
(work / "data").mkdir(parents=True, exist_ok=True)
(work / "models").mkdir(parents=True, exist_ok=True)
configure_threads()
torch.set_flush_denormal(True)
t0 = time.perf_counter()


def log(*a: object) -> None:
    """Print with the elapsed time."""
    print(f"[{time.perf_counter() - t0:5.0f} s]", *a, flush=True)


ds0 = load_dataset(base / "data" / f"{PH}.parquet")
tcfg = dataclasses.replace(TrainConfig.default("mlp-residual"), input_noise=True)
mcfg = MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=12)
nets = {BASE_NET: (load_model(base / "models" / f"{PH}-{BASE_NET}.pt", ds0.hash), ds0)}
ds, net, flights = ds0, nets[BASE_NET][0], []
for r in range(1, ROUNDS + 1):
    name, path = f"onpolicy{r}", work / "data" / f"{PH}-onpolicy{r}.parquet"
    if not path.exists():
        cfg = OnPolicyConfig(n_episodes=N_FLIGHTS, seed=ONPOLICY_SEED + r - 1, chunk=50)
        rows, eps = fly_onpolicy(PH, net, cfg, OURS, first_episode=int(ds.df.episode.max()) + 1, compile=True,
                                 executor="processes", progress=False)
        flights.append(eps.assign(round=r))
        log(f"round {r}: {len(eps)} on-policy flights, {len(rows)} rows, pos {eps.pos_err.mean():.4f} m, "
            f"crashed {eps.crashed.mean():.3f}, peak tilt {eps.tilt_max.max():.2f} rad")
        aggregate(ds, rows, path, {"model": BASE_NET if r == 1 else f"onpolicy{r - 1}", "config": cfg,
                                   "mppi": "OURS"})
    ds = load_dataset(path)
    ck = work / "models" / f"{PH}-{name}.pt"
    if not ck.exists():
        net, hist = train_model("mlp-residual", ds, tcfg, mcfg, progress=False)
        save_model(ck, net, ds, tcfg, hist)
        log(f"trained {name} on {len(ds.df)} rows ({len(ds.split('train'))} train)")
    net = load_model(ck, ds.hash)
    nets[name] = (net, ds)
if flights:
    pd.concat(flights).to_csv(work / "onpolicy_flights.csv", index=False)

test0 = ds0.split("test")  # the bootstrap test episodes: comparable across the rounds
for name, (m, d) in nets.items():
    pe = prediction_error(m, test0).set_index("horizon_s").pos_err_m.round(4).to_dict()
    pe_on = {}
    if "onpolicy" in d.meta:
        test = d.split("test")
        on_test = test[test.episode.isin(d.meta["onpolicy"]["episodes"])]
        pe_on = prediction_error(m, on_test).set_index("horizon_s").pos_err_m.round(4).to_dict() if len(on_test) else {}
    log(f"{name}: prediction pos err (m), bootstrap test {pe}; its own on-policy test {pe_on}")


def get(ph: str, name: str) -> torch.nn.Module:
    """The networks of this run by name."""
    return nets[name][0]


setups = [R.Setup(PH, m, "mppi", "controlled") for m in nets]
sel, _ = R.run_table(setups, get, 32, OURS, seed=777, compile=True, progress=False, executor="processes")
summary = sel.groupby("model")[["pos_err", "rot_err", "crashed"]].mean()
log("selection (32 episodes of seed 777):\n" + summary.round(4).to_string())
sel.to_csv(Path(__file__).with_name("realistic_onpolicy_select.csv"), index=False)
best = min((m for m in nets if m != BASE_NET), key=lambda m: (summary.crashed[m], summary.pos_err[m]))
if (summary.crashed[best], summary.pos_err[best]) < (summary.crashed[BASE_NET], summary.pos_err[BASE_NET]):
    new, _ = R.run_table(setups[list(nets).index(best):][:1], get, 100, OURS, seed=12345, compile=True,
                         progress=False, executor="processes")
    new.to_parquet(work / "realistic_onpolicy_episodes.parquet")
    old = [pd.read_parquet(base / f) for f in ("realistic_rows16_episodes.parquet",
                                                 "realistic_motions12_episodes.parquet",
                                                 "realistic_random_oracle_episodes.parquet")]
    eps = pd.concat([*old, new], ignore_index=True)
    tab = R.summarize(new)[["physics", "model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean",
                            "crash_rate", "du_mean", "tilt_max"]]
    print(tab.round(4).to_string())
    tab.to_csv(Path(__file__).with_name("realistic_onpolicy_table1.csv"), index=False)
    print("crashed episodes:", new.episode[new.crashed].tolist())
    rows = []
    for a in ("oracle", BASE_NET, "motions8", "analytical", "none"):
        for col in ("pos_err", "rot_err"):
            p = paired_from_episodes(eps, PH, a, best, n_boot=5000, metric=col)
            rows.append({"reference": a, "metric": col, "ratio": p.mean_b / p.mean_a,
                         "ci_lo": 1 - p.rel_ci[1], "ci_hi": 1 - p.rel_ci[0]})
            print(f"{best} / {a} ({col}): {rows[-1]['ratio']:.3f} [{rows[-1]['ci_lo']:.3f}, {rows[-1]['ci_hi']:.3f}]")
    pd.DataFrame(rows).to_csv(Path(__file__).with_name("realistic_onpolicy_paired.csv"), index=False)
else:
    print(f"no on-policy round beats {BASE_NET} on the selection episodes: the evaluation set is not flown")
print(f"total {time.perf_counter() - t0:.0f} s")
