"""Issue 13: the drone estimate as a library model (session 20; after realistic_estimated_drone.py).

Session 19's estimating network lived in a script (``realistic_estimated_drone.py``): φ ran in every rollout step
(≈ 3× the MPPI step of the twelve-motion network) and the estimate along the training logs was built from the true
states while flights build it from measured ones. Here the library's ``MLPConfig(estimate_drone=True)``
(``models.estimate``): the same φ, filter and recipe, trained by ``train_model`` (φ first, from the dataset's own
drone draws, ``Dataset.drone_draws``), but

1. the estimate is updated at measured steps only (``DynamicsModel.observe``: once per control step, by
   ``augmented_states`` from a log and by MPPI online) and held within a rollout, so MPPI's rollouts cost what the
   twelve-motion network's cost;
2. with ``input_noise`` the training logs' estimate is built from the states as measured (the physics' estimate
   noise, ``learning.training.noisy_measurement``), as online.

Same selection as session 19 (rule fixed before: fewer crashes, then lower mean position error; 32 tasks of seed
777 on drones of simulator seed 2) against the twelve-motion network; only if it wins it flies the evaluation set
(seed 12345, 100, ``OURS``) on the default drones (sim seed 0) and on sim seed 1, paired with the twelve-motion,
told and script-estimated networks and the per-drone oracle. Run:
``.venv/bin/python docs/measurements/realistic_estimate_library.py [work_dir]`` (output in
realistic_estimate_library.txt); the work folder is session 16's (`/tmp/realistic16`).
"""
import dataclasses
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch

sys.path.insert(0, str(Path(__file__).parent))
import realistic_told_drone as told  # noqa: E402  (flights, pairing, the peers' rows)

import quadmppi.evaluation.runner as R  # noqa: E402
from quadmppi.core.io import atomic_write  # noqa: E402
from quadmppi.core.threads import configure_threads  # noqa: E402
from quadmppi.data.dataset import load_dataset  # noqa: E402
from quadmppi.learning import training  # noqa: E402
from quadmppi.learning.checkpoints import load_model, save_model  # noqa: E402
from quadmppi.learning.prediction import prediction_error  # noqa: E402
from quadmppi.models.estimate import DRAWS  # noqa: E402
from quadmppi.models.learned import MLPConfig  # noqa: E402

PH, NAME = told.PH, "estimate"
CFG = MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=12, estimate_drone=True)
TCFG = dataclasses.replace(training.TrainConfig.default("mlp-residual"), input_noise=True)
SELECT_SEED, SELECT_SIM_SEED, SELECT_N = 777, 2, 32
HERE = Path(__file__).parent
log = told.log


def estimate_quality(net: torch.nn.Module, ds: object) -> None:
    """RMSE of the estimate on the test episodes at t ≥ 1 s per draw (clean and measured logs), and the prior's."""
    df = ds.split("test").sort_values(["episode", "drone", "t"], kind="stable")
    draws = ds.drone_draws().set_index(["episode", "drone"])[list(DRAWS)]
    truth = draws.loc[pd.MultiIndex.from_arrays([df.episode.to_numpy(), df.drone.to_numpy()])].to_numpy()
    late = df["t"].to_numpy() >= 1.0
    c = len(DRAWS)
    prior = np.sqrt(((truth[late] - net.phi.prior_mean.numpy()) ** 2).mean(0))
    for name, measured in (("clean", None),
                           ("measured", training.noisy_measurement(net, training.estimate_noise(ds), 99))):
        x = training._states(df, net, measured)
        rmse = np.sqrt(((x[:, -2 * c:-c].numpy()[late] - truth[late]) ** 2).mean(0))
        log(f"estimate RMSE at t >= 1 s, test episodes, {name} logs (prior's): " + ", ".join(
            f"{d} {a:.3g} ({b:.3g})" for d, a, b in zip(DRAWS, rmse, prior, strict=True)))


def train_or_load(ck: Path, ds: object, cfg: MLPConfig) -> tuple[torch.nn.Module, pd.DataFrame | None]:
    """The network of checkpoint ``ck`` (history None), or trained by ``TCFG`` with ``cfg`` and saved there."""
    if ck.exists():
        return load_model(ck, ds.hash).eval(), None
    torch.manual_seed(TCFG.seed)
    net, hist = training.train_model("mlp-residual", ds, TCFG, cfg, progress=False)
    save_model(ck, net, ds, TCFG, hist)
    return net.eval(), hist


def main() -> None:
    """Train (or load) the library's estimating network, the selection and (if it wins) the evaluation."""
    work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic16")
    configure_threads()
    torch.set_flush_denormal(True)
    ds = load_dataset(work / "data" / f"{PH}.parquet")
    net, hist = train_or_load(work / "models" / f"{PH}-{NAME}.pt", ds, CFG)
    if hist is not None:
        est = hist[hist.phase == "estimator"]
        log(f"trained ({len(hist)} rows; phi best validation NLL {est.val_loss.min():.4f} at epoch "
            f"{int(est.val_loss.idxmin() - est.index[0])}; network {len(hist) - len(est)} epochs/blocks)")
    estimate_quality(net, ds)
    pe = prediction_error(net, ds.split("test"))
    log(f"{NAME}: prediction pos err (m) {pe.set_index('horizon_s').pos_err_m.round(4).to_dict()} (motions12: "
        "{0.1: 0.0012, 0.25: 0.0072, 0.5: 0.0396, 1.0: 0.3205}; script estimated: 0.5 s 0.026)")

    m12 = load_model(work / "models" / f"{PH}-motions12.pt", ds.hash)
    sel = pd.concat(told.fly_many([
        (m, name, SELECT_N, SELECT_SEED, SELECT_SIM_SEED, work / f"realistic_estimated_select_{name}.parquet", False)
        for m, name in ((m12, "motions12"), (net, NAME))]), ignore_index=True)
    sel = pd.concat([sel, pd.read_parquet(work / "realistic_estimated_select_estimated.parquet")], ignore_index=True)
    s = sel.groupby("model")[["pos_err", "rot_err", "crashed", "ms_per_step"]].mean()
    log(f"selection ({SELECT_N} tasks of seed {SELECT_SEED}, drones of sim seed {SELECT_SIM_SEED}; 'estimated' is "
        "session 19's script):\n" + s.round(4).to_string())
    print("selection crashes:", {m: g.episode[g.crashed].tolist() for m, g in sel.groupby("model")})
    atomic_write(HERE / "realistic_estimate_library_select.csv", lambda tmp: sel.to_csv(tmp, index=False))
    wins = (s.crashed[NAME], s.pos_err[NAME]) < (s.crashed["motions12"], s.pos_err["motions12"])
    if not wins:
        log(f"{NAME} does not win the selection: the evaluation set is not flown")
        return
    out = told.fly_many([(net, NAME, told.N, R.EVAL_SEED, seed, work / f"realistic_estimate_library_seed{seed}.parquet",
                          False) for seed in (0, 1)])
    for seed, new in zip((0, 1), out, strict=True):
        peers = [pd.read_parquet(work / f"realistic_{f}_seed{seed}.parquet") for f in ("told_drone", "estimated_drone")]
        told.report(NAME, pd.concat([new, *peers], ignore_index=True), seed, work)
        pair = pd.concat([new, peers[1]], ignore_index=True)
        print(f"{NAME} / estimated (session 19's script): pos {told.ratio(pair, 'estimated', NAME)}  rot "
              f"{told.ratio(pair, 'estimated', NAME, 'rot_err')}")
        ms = pair.groupby("model").ms_per_step.median()
        log(f"sim seed {seed}: median ms per MPPI step (two flights side by side) {ms.round(1).to_dict()}")
    rows = [new.assign(sim_seed=seed) for seed, new in zip((0, 1), out, strict=True)]
    atomic_write(HERE / "realistic_estimate_library_episodes.csv", lambda tmp: pd.concat(rows).to_csv(tmp, index=False))
    log("done")


if __name__ == "__main__":
    main()
