"""Issue 16: which search result to keep, judged on a validation set that neither the search nor the report flies.

The search (`quadmppi.tune`) picks its best trial on the tuning set (seed 54321); Table 1 reports on the evaluation
set (seed 12345). Which *form of the objective* to keep (plain mean, trimmed mean, crash limit) is a choice too, so
it is made here, on a third draw of the same families (seed 67890, 100 episodes, low altitude as pybullet-aero
flies): the hand-tuned point ("tuned" Q, K 512, T 16, `OURS`' σ and ESS) and each search result given, paired by
episode (mean and median position error, crashes, ms per step). One forked worker per setting, 1 torch thread each.
Run: `.venv/bin/python docs/measurements/search_validation.py MODELS_DIR DATA_DIR RESULT.json [RESULT.json ...]`
from a build directory (session 15: the models of /tmp/rep14, the report build of session 14).
"""
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np

VALIDATION_SEED = 67890
N = 100
PHYSICS, MODEL = "pybullet-aero", "mlp-residual"


def fly(args: tuple[str, str, str, str | None]) -> tuple[str, np.ndarray, np.ndarray, np.ndarray, float]:
    """One setting on the validation set: (label, position and rotation errors, crashed, ms per step).

    ``path`` None: the hand-tuned point; else a search result, flown as Table 1 flies it (``searched_settings``).
    """
    import torch

    import quadmppi.evaluation.runner as R
    from quadmppi.control.quad import OURS
    from quadmppi.learning.checkpoints import get_model
    from quadmppi.tune.search import hand_point, q_diagonal

    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    label, models_dir, data_dir, path = args
    if path is None:
        cfg, q = replace(OURS, K=512, T=16), q_diagonal(hand_point(), "tuned")
    else:
        cfg, q = R.searched_settings(path, OURS, PHYSICS, MODEL)
    trajs, _ = R._task_set("eval", N, VALIDATION_SEED, PHYSICS)
    model = get_model(PHYSICS, MODEL, models_dir, data_dir)
    e = R.evaluate(PHYSICS, "mppi", trajs, model=model, mppi_cfg=cfg, q=q, compile=True, progress=False).episodes
    return label, e.pos_err.to_numpy(), e.rot_err.to_numpy(), e.crashed.to_numpy(), float(e.ms_per_step.iloc[0])


def describe(path: str | None) -> str:
    """K, T, σ, ESS of the hand-tuned point or of a search result's best, and the result's objective."""
    from quadmppi.tune.search import hand_point

    if path is None:
        c, objective = hand_point(), ""
    else:
        r = json.load(open(path))
        c, objective = r["best"], r.get("objective", "")
    return f"K {c['K']} T {c['T']} σ {c['sigma']:.4f} ESS {c['ess']:.1f}  {objective}"


if __name__ == "__main__":
    from quadmppi.evaluation.stats import paired_comparison

    models_dir, data_dir, paths = sys.argv[1], sys.argv[2], sys.argv[3:]
    jobs = [("hand-tuned", models_dir, data_dir, None)] + [(p, models_dir, data_dir, p) for p in paths]
    with ProcessPoolExecutor(2) as ex:
        out = list(ex.map(fly, jobs))
    _, hand, _, _, _ = out[0]
    for (label, pos, rot, crashed, ms), job in zip(out, jobs, strict=True):
        print(f"{label}: {describe(job[3])}")
        print(f"  pos mean {pos.mean():.5f} m  median {np.median(pos):.5f}  rot {rot.mean():.4f} rad  "
              f"crashed {crashed.sum()}/{len(crashed)}  {ms:.2f} ms/step")
        if label != "hand-tuned":
            r = paired_comparison(hand, pos)
            ok = ~(crashed | out[0][3])
            rm = paired_comparison(hand[ok], pos[ok])
            print(f"  paired vs hand-tuned: {100 * -r.rel_improvement:+.1f} % [{100 * -r.rel_ci[1]:+.1f}, "
                  f"{100 * -r.rel_ci[0]:+.1f}]; on the {rm.n} episodes neither crashed "
                  f"{100 * -rm.rel_improvement:+.1f} % [{100 * -rm.rel_ci[1]:+.1f}, {100 * -rm.rel_ci[0]:+.1f}]; "
                  f"better on {int(np.sum(pos[ok] < hand[ok]))} of {rm.n}")
