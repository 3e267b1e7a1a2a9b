"""The realistic worlds' rows as the pipeline builds them, beside the committed measurements.

Reads a report build's results folder and writes its realistic rows, pairs, prediction errors and stage timings into
--out (by default this folder).
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent


def run(args: argparse.Namespace) -> None:
    """Copy a build's realistic rows into the tables here."""
    from pathlib import Path

    import pandas as pd

    import quadmppi.evaluation.runner as R
    from quadmppi.core.io import atomic_write
    from quadmppi.evaluation.stats import paired_from_episodes
    from quadmppi.report.tables import load_prediction_errors

    PHYS = ("realistic", "realistic-random")

    HERE = Path(args.out)

    res = Path(args.results)

    eps = pd.read_parquet(res / "episodes.parquet")

    eps = eps[eps.physics.isin(PHYS)]

    table = R.summarize(eps)

    table = table[table.q_preset.isin(["none", "controlled"])]

    atomic_write(HERE / "realistic_pipeline_table1.csv", lambda t: table[list(R.TABLE1_COLUMNS)].to_csv(t, index=False))

    print(
        table[
            [
                "physics",
                "model",
                "pos_err_mean",
                "pos_err_ci_lo",
                "pos_err_ci_hi",
                "rot_err_mean",
                "crash_rate",
                "ms_per_step",
            ]
        ]
        .round(4)
        .to_string()
    )

    rows = []

    for ph in PHYS:
        for a in ("analytical", "oracle", "none"):
            for metric in ("pos_err", "rot_err"):
                r = paired_from_episodes(eps, ph, a, "mlp-residual", metric=metric, n_boot=5000)
                rows.append(
                    {
                        "physics": ph,
                        "a": a,
                        "b": "mlp-residual",
                        "metric": metric,
                        "mean_a": r.mean_a,
                        "mean_b": r.mean_b,
                        "ratio_b_over_a": r.mean_b / r.mean_a,
                        "ratio_ci_lo": 1 - r.rel_ci[1],
                        "ratio_ci_hi": 1 - r.rel_ci[0],
                    }
                )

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


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.realistic_pipeline.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--results",
        required=True,
        type=Path,
        metavar="DIR",
        help="results folder of a report build (`make report`: its models/ and data/ folders)",
    )
    ap.add_argument(
        "--out", type=Path, default=HERE_DIR, metavar="DIR", help="where its outputs go (default: %(default)s)"
    )
    ap.set_defaults(func=run)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
