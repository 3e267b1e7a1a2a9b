"""Issue 13 (session 20): is the library estimate's 1.14× the script's from the logs' estimate on measured states?

The library recipe (``realistic_estimate_library.py``) with the logs' estimate built from the
true states instead (``learning.training.noisy_measurement`` off, as session 19's script did); everything else the
same — so against the script it differs only in holding the estimate within rollouts (and the prior from the
training drones only). No selection (a diagnostic): it flies the evaluation set on sim seeds 0 and 1, paired with
the library and script rows. Run: ``.venv/bin/python docs/measurements/realistic_estimate_clean_logs.py
[work_dir]`` after ``realistic_estimate_library.py`` (output in realistic_estimate_clean_logs.txt).
"""
import sys
from pathlib import Path

import pandas as pd
import torch

sys.path.insert(0, str(Path(__file__).parent))
import realistic_estimate_library as lib  # noqa: E402
import realistic_told_drone as told  # noqa: E402

import quadmppi.evaluation.runner as R  # noqa: E402
from quadmppi.core.io import atomic_write  # noqa: E402
from quadmppi.core.threads import configure_threads  # noqa: E402
from quadmppi.data.dataset import load_dataset  # noqa: E402
from quadmppi.learning import training  # noqa: E402
from quadmppi.learning.checkpoints import load_model, save_model  # noqa: E402
from quadmppi.learning.prediction import prediction_error  # noqa: E402

NAME = "estimate-clean"


def main() -> None:
    """Train (or load) the variant and fly it on both drone sets."""
    work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic16")
    configure_threads()
    torch.set_flush_denormal(True)
    ds = load_dataset(work / "data" / f"{lib.PH}.parquet")
    ck = work / "models" / f"{lib.PH}-{NAME}.pt"
    if ck.exists():
        net = load_model(ck, ds.hash)
    else:
        training.noisy_measurement = lambda *a: None  # the logs' estimate from the true states
        torch.manual_seed(lib.TCFG.seed)
        net, hist = training.train_model("mlp-residual", ds, lib.TCFG, lib.CFG, progress=False)
        told.log(f"trained ({len(hist)} rows)")
        save_model(ck, net, ds, lib.TCFG, hist)
    net.eval()
    pe = prediction_error(net, ds.split("test"))
    told.log(f"{NAME}: prediction pos err (m) {pe.set_index('horizon_s').pos_err_m.round(4).to_dict()} (library: "
             "0.5 s 0.027)")
    out = told.fly_many([(net, NAME, told.N, R.EVAL_SEED, seed, work / f"realistic_{NAME}_seed{seed}.parquet", False)
                         for seed in (0, 1)])
    for seed, new in zip((0, 1), out, strict=True):
        peers = [pd.read_parquet(work / f"realistic_{f}_seed{seed}.parquet")
                 for f in ("estimate_library", "estimated_drone", "told_drone")]
        eps = pd.concat([new, *peers], ignore_index=True)
        print(f"sim seed {seed}:\n" + R.summarize(eps)[["model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi",
                                                        "rot_err_mean", "crash_rate"]].round(4).to_string())
        print("crashed:", {m: g.episode[g.crashed].tolist() for m, g in eps.groupby("model")})
        for a in ("estimate", "estimated", "told"):
            print(f"{NAME} / {a}: pos {told.ratio(eps, a, NAME)}  rot {told.ratio(eps, a, NAME, 'rot_err')}")
        print("median ms per MPPI step:", eps.groupby("model").ms_per_step.median().round(1).to_dict())
    rows = [new.assign(sim_seed=seed) for seed, new in zip((0, 1), out, strict=True)]
    atomic_write(lib.HERE / f"realistic_{NAME.replace('-', '_')}_episodes.csv",
                 lambda tmp: pd.concat(rows).to_csv(tmp, index=False))
    told.log("done")


if __name__ == "__main__":
    main()
