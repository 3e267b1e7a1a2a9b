"""Issue 13: is the told network's remaining 1.42× to the per-drone oracle its size? (session 19).

Told its drone's true draws, the twelve-motion recipe (2 × 64 tanh) flies `realistic-random` at 1.42× the per-drone
oracle, as the network that estimates its drone online does (`realistic_told_drone.py`,
`realistic_estimated_drone.py`): identification is solved as far as it goes, so what is left is model error of
another kind. Here the same told network with 2 × 128 units (`MLPConfig(hidden=128)`, the same recipe, seed and
data) — a diagnostic, no setting chosen: it flies the evaluation set (seed 12345, 100, `OURS`) on the default drones
(sim seed 0, paired with the per-drone oracle and the 64-unit told network) and on sim seed 1. Run after
`realistic_told_drone.py`: `.venv/bin/python docs/measurements/realistic_told_capacity.py [work_dir]` (output in
realistic_told_capacity.txt).
"""
import sys
from pathlib import Path

import pandas as pd
import torch

sys.path.insert(0, str(Path(__file__).parent))
import realistic_told_drone as told  # noqa: E402  (the told network's pieces)

import quadmppi.evaluation.runner as R  # noqa: E402
from quadmppi.core.io import atomic_write  # noqa: E402
from quadmppi.core.threads import configure_threads  # noqa: E402
from quadmppi.data.dataset import load_dataset  # noqa: E402
from quadmppi.learning.prediction import prediction_error  # noqa: E402
from quadmppi.models.learned import MLPConfig  # noqa: E402

NAME = "told128"
HERE = Path(__file__).parent


def main() -> None:
    """Train (or load) the 128-unit told network, fly it on both drone sets, pair it."""
    work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic16")
    configure_threads()
    torch.set_flush_denormal(True)
    ds = load_dataset(work / "data" / f"{told.PH}.parquet")
    told.give_contexts(told.context_table(ds))
    cfg = MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=12, hidden=128)
    ck = work / "models" / f"{told.PH}-{NAME}.pt"
    net = told.ToldResidual(cfg)
    if ck.exists():
        net.load_state_dict(torch.load(ck))
    else:
        net = told.train_with(told.ToldResidual, ds, cfg)
        atomic_write(ck, lambda tmp: torch.save(net.state_dict(), tmp))
    net.eval()
    pe = prediction_error(net, ds.split("test"))
    told.log(f"{NAME}: prediction pos err (m) {pe.set_index('horizon_s').pos_err_m.round(4).to_dict()} (told, 64 "
             "units: {0.1: 0.0005, 0.25: 0.003, 0.5: 0.0208, 1.0: 0.2337})")
    runs = told.fly_many([(net, NAME, told.N, R.EVAL_SEED, seed, work / f"realistic_{NAME}_seed{seed}.parquet")
                          for seed in (0, 1)])
    out = []
    for seed, new in zip((0, 1), runs, strict=True):
        told_rows = pd.read_parquet(work / f"realistic_told_drone_seed{seed}.parquet")
        told.report(NAME, pd.concat([new, told_rows], ignore_index=True), seed, work)
        out.append(new.assign(sim_seed=seed))
    atomic_write(HERE / "realistic_told_capacity_episodes.csv", lambda tmp: pd.concat(out).to_csv(tmp, index=False))
    told.log("done")


if __name__ == "__main__":
    main()
