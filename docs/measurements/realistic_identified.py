"""Issue 13: the identified base — MPPI's model is the analytical model of the drone φ estimates (session 21).

The library's estimating network (``realistic_estimate_library.py``) learns the whole lagged, late drone with a
residual over the *nominal* analytical model, and crashes 2 of 100 evaluation drones on the fastest short lines,
where the per-drone oracle flies; so does the network told each drone's true draws. A feasibility flight first
(``realistic_identified_feasibility.py``): the per-drone oracle with its parameters off by φ's estimate errors (RMSE
at t ≥ 1 s) flew those lines without a crash, 1.10× the exact oracle on 8 episodes. So here ``MLPConfig(identified=
True)``: the same φ, filter, history and recipe, but the residual's base is the analytical model of the estimated
drone — first-order motors with τ̂_m, the latency d̂ over the carried commands, mass, inertia, kf and steady wind from
ĉ, drag and ground effect — and the network learns what that base misses.

Selection (rule fixed before: fewer crashes, then lower mean position error; 32 tasks of seed 777 on drones of
simulator seed 2) against the library estimate's committed rows (``realistic_estimate_library_select.csv``);
only if it wins, the evaluation set (seed 12345, 100, ``OURS``) on sim seeds 0 and 1, paired with the committed rows
of the per-drone oracle, the twelve-motion, analytical and estimating networks (the flights are deterministic, so
rows flown in earlier sessions pair with these). Run on a work folder holding session 16's ``realistic-random``
dataset (``data/realistic-random.parquet``, ``realistic_motors16.py``'s recipe): ``.venv/bin/python
docs/measurements/realistic_identified.py [work_dir]`` (output in realistic_identified.txt).
"""
import dataclasses
import sys
from pathlib import Path

import pandas as pd
import torch

sys.path.insert(0, str(Path(__file__).parent))
import realistic_estimate_library as lib  # noqa: E402  (the estimate's quality)
import realistic_told_drone as told  # noqa: E402  (flights, pairing)

import quadmppi.evaluation.runner as R  # noqa: E402
from quadmppi.core.io import atomic_write  # noqa: E402
from quadmppi.core.threads import configure_threads  # noqa: E402
from quadmppi.data.dataset import load_dataset  # noqa: E402
from quadmppi.learning.prediction import prediction_error  # noqa: E402

PH, NAME, PEER = told.PH, "identified", "estimate"
CFG = dataclasses.replace(lib.CFG, identified=True)
TCFG = lib.TCFG
HERE = Path(__file__).parent
log = told.log


def peers(seed: int) -> pd.DataFrame:
    """The committed evaluation rows on the drones of sim seed ``seed``."""
    est = pd.read_csv(HERE / "realistic_estimate_library_episodes.csv")
    est = est[est.sim_seed == seed]
    if seed == 0:
        other = pd.read_csv(HERE / "realistic_random_oracle_episodes.csv")
    else:
        other = pd.read_csv(HERE / "realistic_unseen_drones_episodes.csv")
    return pd.concat([other[other.physics == PH], est], ignore_index=True)


def main() -> None:
    """Train (or load) the identified network, the selection and (if it wins) the evaluation."""
    work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic16")
    configure_threads()
    torch.set_flush_denormal(True)
    ds = load_dataset(work / "data" / f"{PH}.parquet")
    log(f"dataset {len(ds.df)} rows, {ds.hash[:12]} (session 16: 867869 rows, 1a40808808a3)")
    net, hist = lib.train_or_load(work / "models" / f"{PH}-{NAME}.pt", ds, CFG)
    if hist is not None:
        est = hist[hist.phase == "estimator"]
        log(f"trained ({len(hist)} rows; phi best validation NLL {est.val_loss.min():.4f}; network "
            f"{len(hist) - len(est)} epochs/blocks; {hist.wall_s.max():.0f} s in its last phase)")
    lib.estimate_quality(net, ds)
    pe = prediction_error(net, ds.split("test"))
    log(f"{NAME}: prediction pos err (m) {pe.set_index('horizon_s').pos_err_m.round(4).to_dict()} (estimate: 0.5 s "
        "0.027; motions12 {0.1: 0.0012, 0.25: 0.0072, 0.5: 0.0396, 1.0: 0.3205})")

    new = told.fly_many([(net, NAME, lib.SELECT_N, lib.SELECT_SEED, lib.SELECT_SIM_SEED,
                          work / "realistic_identified_select.parquet", False)])[0]
    old = pd.read_csv(HERE / "realistic_estimate_library_select.csv")
    sel = pd.concat([old[old.model.isin(["motions12", PEER])], new], ignore_index=True)
    s = sel.groupby("model")[["pos_err", "rot_err", "crashed", "ms_per_step"]].mean()
    log(f"selection ({lib.SELECT_N} tasks of seed {lib.SELECT_SEED}, drones of sim seed {lib.SELECT_SIM_SEED}):\n"
        + s.round(4).to_string())
    print("selection crashes:", {m: g.episode[g.crashed].tolist() for m, g in sel.groupby("model")})
    print(f"{NAME} / {PEER} on the selection: pos {told.ratio(sel, PEER, NAME)}")
    atomic_write(HERE / "realistic_identified_select.csv", lambda tmp: new.to_csv(tmp, index=False))
    if not (s.crashed[NAME], s.pos_err[NAME]) < (s.crashed[PEER], s.pos_err[PEER]):
        log(f"{NAME} does not win the selection: the evaluation set is not flown")
        return
    seeds = [int(a) for a in sys.argv[2].split(",")] if len(sys.argv) > 2 else [0, 1]
    out = told.fly_many([(net, NAME, told.N, R.EVAL_SEED, seed, work / f"realistic_identified_seed{seed}.parquet",
                          False) for seed in seeds])
    cols = ["model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean", "crash_rate", "tilt_max"]
    for seed, rows in zip(seeds, out, strict=True):
        eps = pd.concat([peers(seed), rows], ignore_index=True)
        log(f"sim seed {seed}:\n" + R.summarize(eps)[cols].round(4).to_string())
        print("crashed episodes:", {m: g.episode[g.crashed].tolist() for m, g in eps.groupby("model")})
        for a in ("oracle", PEER, "motions12", "analytical", "none"):
            if a in set(eps.model):
                print(f"{NAME} / {a}: pos {told.ratio(eps, a, NAME)}  rot {told.ratio(eps, a, NAME, 'rot_err')}")
        log(f"sim seed {seed}: median ms per MPPI step {rows.ms_per_step.median():.1f}")
    atomic_write(HERE / "realistic_identified_episodes.csv", lambda tmp: pd.concat(
        [r.assign(sim_seed=seed) for seed, r in zip(seeds, out, strict=True)]).to_csv(tmp, index=False))
    log("done")


if __name__ == "__main__":
    main()
