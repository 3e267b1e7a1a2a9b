"""Issue 13 (session 20): the MPPI step of the drone-estimating networks, timed alone on one process.

The evaluation flights' ``ms_per_step`` were measured two flights side by side (and session 19's selection flights
with different batches left), so their ratios are noisy. Here each network flies the same 8 tasks of the
evaluation seed (`eval_tasks(8, 12345)`; 4 s each; batch E = 8; ``OURS``, compiled) alone, one after the other,
3 repeats in alternating order: the twelve-motion network (no estimate), the told network (8 constant extras),
session 19's script estimate (φ in every rollout step) and the library estimate (``MLPConfig(estimate_drone=True)``,
φ once per control step). Reported: the median over repeats of each flight's ``ms_per_step`` (the median MPPI call
/ E), and its ratio to the twelve-motion network's. Run on an otherwise idle machine:
``.venv/bin/python docs/measurements/estimate_step_time.py [work_dir]`` after ``realistic_estimate_library.py``
(output in estimate_step_time.txt).
"""
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
import realistic_estimated_drone as script  # noqa: E402
import realistic_told_drone as told  # noqa: E402

from quadmppi.control.quad import OURS  # noqa: E402
from quadmppi.core.threads import configure_threads  # noqa: E402
from quadmppi.data.dataset import load_dataset  # noqa: E402
from quadmppi.evaluation.runner import EVAL_SEED, _task_set, evaluate  # noqa: E402
from quadmppi.learning.checkpoints import load_model  # noqa: E402
from quadmppi.models.learned import MLPConfig  # noqa: E402

N, REPEATS, SECONDS = 8, 3, 4.0


def main() -> None:
    """Build the four networks, fly each REPEATS times, print the medians."""
    work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic16")
    configure_threads()
    torch.set_flush_denormal(True)
    ds = load_dataset(work / "data" / f"{told.PH}.parquet")
    table = told.context_table(ds)
    nets = {"motions12": load_model(work / "models" / f"{told.PH}-motions12.pt", ds.hash),
            "estimate": load_model(work / "models" / f"{told.PH}-estimate.pt", ds.hash)}
    cfg = MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=12)
    t = told.ToldResidual(cfg)
    t.load_state_dict(torch.load(work / "models" / f"{told.PH}-told.pt"))
    t.start_context = torch.from_numpy(told.drone_context(0, 0, list(range(N))))
    nets["told"] = t
    phi = script.train_phi(ds, table, work / "models" / f"{told.PH}-estimated-phi.pt")
    truth = torch.from_numpy(np.stack(list(table.values())))
    e = script.EstimatingResidual(cfg, phi=phi, prior=(truth.mean(0), truth.var(0)))
    e.load_state_dict(torch.load(work / "models" / f"{told.PH}-estimated.pt"))
    nets["estimated (script)"] = e
    trajs, _ = _task_set("eval", N, EVAL_SEED, told.PH)
    ms: dict[str, list[float]] = {k: [] for k in nets}
    for r in range(REPEATS):
        for name in (list(nets) if r % 2 == 0 else list(nets)[::-1]):
            res = evaluate(told.PH, "mppi", trajs, nets[name].eval(), OURS, progress=False, compile=True,
                           max_duration_s=SECONDS)
            ms[name].append(float(res.episodes.ms_per_step.iloc[0]))
            told.log(f"repeat {r} {name}: {ms[name][-1]:.2f} ms per step, pos err "
                     f"{res.episodes.pos_err.mean():.4f} m")
    base = np.median(ms["motions12"])
    for name, v in ms.items():
        print(f"{name:20s} median {np.median(v):6.2f} ms per step (repeats {np.round(v, 2).tolist()}), "
              f"{np.median(v) / base:.2f}x the twelve-motion network")


if __name__ == "__main__":
    main()
