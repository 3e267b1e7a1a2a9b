"""Issue 13: the realistic worlds through the pipeline's own notebooks 01–03 at full parameters (session 22).

`make report REALISTIC=1` added `realistic` and `realistic-random` to every stage (the default since, later in session
22); their stages alone are
`make build/03_evaluate.done PHYSICS="realistic realistic-random"` from an empty tree (datasets 100 × 27 drones,
each world's `learning.training.recipe`, the evaluation set of 100 episodes with `OURS`, the presets, plain and
generalisation rows as for every world). This script reads that run's results folder and writes what the report
shows: the Table 1 rows, the learned residual paired with the analytical model, the oracle and the PID
(`realistic_pipeline_{table1,paired}.csv`), the 0.5 s and 1 s prediction errors (`realistic_pipeline_prediction.csv`)
and the stages' wall times (`realistic_pipeline_timings.csv`). No flights here. Run:
`.venv/bin/python docs/measurements/realistic_pipeline.py <results_dir>` (output in realistic_pipeline.txt).
"""
import sys
from pathlib import Path

import pandas as pd

import quadmppi.evaluation.runner as R
from quadmppi.core.io import atomic_write
from quadmppi.evaluation.stats import paired_from_episodes
from quadmppi.report.tables import load_prediction_errors

PHYS = ("realistic", "realistic-random")
HERE = Path(__file__).parent
res = Path(sys.argv[1] if len(sys.argv) > 1 else "results")

eps = pd.read_parquet(res / "episodes.parquet")
eps = eps[eps.physics.isin(PHYS)]
table = R.summarize(eps)
table = table[table.q_preset.isin(["none", "controlled"])]
atomic_write(HERE / "realistic_pipeline_table1.csv", lambda t: table[list(R.TABLE1_COLUMNS)].to_csv(t, index=False))
print(table[["physics", "model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean", "crash_rate",
             "ms_per_step"]].round(4).to_string())
rows = []
for ph in PHYS:
    for a in ("analytical", "oracle", "none"):
        for metric in ("pos_err", "rot_err"):
            r = paired_from_episodes(eps, ph, a, "mlp-residual", metric=metric, n_boot=5000)
            rows.append({"physics": ph, "a": a, "b": "mlp-residual", "metric": metric, "mean_a": r.mean_a,
                         "mean_b": r.mean_b, "ratio_b_over_a": r.mean_b / r.mean_a, "ratio_ci_lo": 1 - r.rel_ci[1],
                         "ratio_ci_hi": 1 - r.rel_ci[0]})
paired = pd.DataFrame(rows)
atomic_write(HERE / "realistic_pipeline_paired.csv", lambda t: paired.to_csv(t, index=False))
print(paired.round(4).to_string())
main = eps[eps.q_preset.isin(["none", "controlled"])]
for (ph, m), g in main.groupby(["physics", "model"]):
    c = g.episode[g.crashed].tolist()
    print(f"{ph} {m}: {len(c)} crashed" + (f" {c}" if 0 < len(c) <= 30 else ""))
pred = load_prediction_errors(res)
pred = pred[pred.physics.isin(PHYS) & pred.horizon_s.round(3).isin([0.5, 1.0])]
atomic_write(HERE / "realistic_pipeline_prediction.csv", lambda t: pred.to_csv(t, index=False))
print(pred.pivot_table(index=["physics", "model"], columns="horizon_s", values="pos_err_m").round(4).to_string())
timings = pd.read_csv(res / "timings.csv")
atomic_write(HERE / "realistic_pipeline_timings.csv", lambda t: timings.to_csv(t, index=False))
print(timings.to_string())
ev = pd.read_csv(res / "eval_timings.csv")
print(ev[ev.physics.isin(PHYS)].to_string())
