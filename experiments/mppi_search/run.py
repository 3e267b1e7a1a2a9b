"""Does a search of MPPI's settings around the hand-tuned point carry over to episodes it did not tune on?

`validate`: flies the hand-tuned setting and each search result on a third draw of the task families (seed 67890)
that neither the search nor the report flies, paired. `evaluate`: flies a results folder's searches beside the
hand-tuned row on the evaluation set. The search itself is `make tune` (`python -m quadmppi.tune`); its committed
result is experiments/recorded/searched/.
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent


def run_validate(args: argparse.Namespace) -> None:
    """Fly the hand-tuned point and the results on the validation draw, paired."""
    import json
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
        from quadmppi.control.quad import EXTENDED_MPPI
        from quadmppi.learning.checkpoints import get_model
        from quadmppi.tune.search import hand_point, q_diagonal

        torch.set_num_threads(1)
        torch.set_flush_denormal(True)
        label, models_dir, data_dir, path = args
        if path is None:
            cfg, q = replace(EXTENDED_MPPI, K=512, T=16), q_diagonal(hand_point(), "hand-tuned")
        else:
            cfg, q = R.searched_settings(path, EXTENDED_MPPI, PHYSICS, MODEL)
        trajs, _ = R.task_set_trajectories("eval", N, VALIDATION_SEED, PHYSICS)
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

    from quadmppi.evaluation.stats import paired_comparison

    models_dir, data_dir, paths = args.models, args.data, args.results
    jobs = [("hand-tuned", models_dir, data_dir, None)] + [(p, models_dir, data_dir, p) for p in paths]
    with ProcessPoolExecutor(2) as ex:
        out = list(ex.map(fly, jobs))
    _, hand, _, _, _ = out[0]
    for (label, pos, rot, crashed, ms), job in zip(out, jobs, strict=True):
        print(f"{label}: {describe(job[3])}")
        print(
            f"  pos mean {pos.mean():.5f} m  median {np.median(pos):.5f}  rot {rot.mean():.4f} rad  "
            f"crashed {crashed.sum()}/{len(crashed)}  {ms:.2f} ms/step"
        )
        if label != "hand-tuned":
            r = paired_comparison(hand, pos)
            ok = ~(crashed | out[0][3])
            rm = paired_comparison(hand[ok], pos[ok])
            print(
                f"  paired vs hand-tuned: {100 * -r.rel_improvement:+.1f} % [{100 * -r.rel_ci[1]:+.1f}, "
                f"{100 * -r.rel_ci[0]:+.1f}]; on the {rm.n} episodes neither crashed "
                f"{100 * -rm.rel_improvement:+.1f} % [{100 * -rm.rel_ci[1]:+.1f}, {100 * -rm.rel_ci[0]:+.1f}]; "
                f"better on {int(np.sum(pos[ok] < hand[ok]))} of {rm.n}"
            )


def run_evaluate(args: argparse.Namespace) -> None:
    """Fly the results folder's searches beside the hand-tuned row on the evaluation set."""
    import torch

    from quadmppi.control.mppi import MPPIConfig
    from quadmppi.evaluation.runner import SEARCHED, Setup, run_table
    from quadmppi.evaluation.stats import paired_comparison
    from quadmppi.learning.checkpoints import get_model

    models_dir, data_dir, tuned_dir = args.models, args.data, args.results_dir

    torch.set_num_threads(2)

    torch.set_flush_denormal(True)

    # notebook 03's defaults when measured (the 2026-12-15 run; before the slope of docs/decisions.md,
    # "The estimate's velocity slope")
    cfg = MPPIConfig(
        K=512, T=16, sigma=0.01, ess=20.0, nominal="feedforward", noise_rho=0.8, du_weight=2.4, error_gain=0.5
    )

    setups = [Setup("pybullet-aero", "mlp-residual", "mppi", q) for q in ("hand-tuned", SEARCHED)]

    episodes, times = run_table(
        setups,
        lambda ph, m: get_model(ph, m, models_dir, data_dir),
        100,
        cfg,
        compile=True,
        progress=False,
        executor="processes",
        searched_dir=tuned_dir,
    )

    hand, found = (episodes[episodes.q_preset == q].sort_values("episode") for q in ("hand-tuned", SEARCHED))

    for name, d in (("tuned (hand)", hand), ("searched around tuned", found)):
        print(
            f"{name}: pos {d.pos_err.mean():.5f} m, rot {d.rot_err.mean():.5f} rad, crash {d.crashed.mean():.2f}, "
            f"{d.ms_per_step.iloc[0]:.2f} ms/step, |Δu| {d.du_mean.mean():.1f} RPM"
        )

    r = paired_comparison(hand.pos_err.to_numpy(), found.pos_err.to_numpy())

    print(
        f"paired position error over {r.n} episodes: searched {100 * -r.rel_improvement:+.1f} % against tuned "
        f"(95 % CI {100 * -r.rel_ci[1]:+.1f} … {100 * -r.rel_ci[0]:+.1f} %)"
    )


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.mppi_search.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = ap.add_subparsers(dest="part", required=True)
    p = sub.add_parser(
        "validate",
        help="the searches on the validation draw (seed 67890)",
        description="the searches on the validation draw (seed 67890)",
    )
    p.add_argument(
        "--models",
        required=True,
        metavar="DIR",
        help="models folder of a report build (`make report`: its models/ and data/ folders)",
    )
    p.add_argument(
        "--data",
        required=True,
        metavar="DIR",
        help="data folder of a report build (`make report`: its models/ and data/ folders)",
    )
    p.add_argument("results", nargs="+", help="search result JSON files (e.g. experiments/recorded/searched/*.json)")
    p.set_defaults(func=run_validate)
    p = sub.add_parser(
        "evaluate",
        help="a results folder's searches on the evaluation set",
        description="a results folder's searches on the evaluation set",
    )
    p.add_argument(
        "--models",
        required=True,
        metavar="DIR",
        help="models folder of a report build (`make report`: its models/ and data/ folders)",
    )
    p.add_argument(
        "--data",
        required=True,
        metavar="DIR",
        help="data folder of a report build (`make report`: its models/ and data/ folders)",
    )
    p.add_argument("results_dir", help="folder of search results (e.g. experiments/recorded/searched)")
    p.set_defaults(func=run_evaluate)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
