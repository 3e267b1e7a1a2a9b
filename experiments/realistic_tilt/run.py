"""Does a tilt margin in MPPI's cost stop the twelve-motion network's crashes on `realistic-random`?

Rejected; measured at commit 5d21a92 (2026-12-21). The tilt term (`MPPIConfig.tilt_limit` / `tilt_weight`) has left
the library: rerun with `git checkout 669d9f0` (the last commit where it lived) and that commit's script
realistic_tilt.py with a work folder (`git ls-files '*realistic_tilt.py'` finds it there). The code (theta_max 0.6 /
0.9 rad x weight 1 / 10 on 32 episodes of seed 777, the evaluation set only if a setting wins) is kept here to read;
it does not run against today's library.
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent


def run(args: argparse.Namespace) -> None:
    """Fly the tilt grid on the selection episodes (and the winner on the evaluation set)."""
    import dataclasses
    import time
    from pathlib import Path

    import pandas as pd
    import torch

    import quadmppi.evaluation.runner as R
    from quadmppi.control.mppi import MPPIConfig
    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.core.io import atomic_write
    from quadmppi.core.threads import configure_threads
    from quadmppi.data.dataset import load_dataset
    from quadmppi.evaluation.stats import paired_from_episodes
    from quadmppi.learning.checkpoints import load_model

    PH, NET = "realistic-random", "motions12"

    GRID = [(None, 0.0)] + [(lim, w) for lim in (0.6, 0.9) for w in (1.0, 10.0)]

    """(θ_max in rad, weight relative to Q's mean position weight); (None, 0): no tilt term (EXTENDED_MPPI)."""

    HERE = Path(args.out)

    work = Path(args.work)

    configure_threads()

    torch.set_flush_denormal(True)

    t0 = time.perf_counter()

    ds_hash = load_dataset(work / "data" / f"{PH}.parquet").hash

    def get(ph: str, name: str) -> torch.nn.Module:
        """The twelve-motion network of the family from the work folder."""
        return load_model(work / "models" / f"{ph}-{name}.pt", ds_hash)

    def label(lim: float | None, w: float) -> str:
        """The row's name: the network and its tilt setting."""
        return NET if lim is None else f"{NET} tilt {lim:g} rad x{w:g}"

    def cfg_of(lim: float | None, w: float) -> MPPIConfig:
        """EXTENDED_MPPI with the tilt term (θ_max, w)."""
        return dataclasses.replace(EXTENDED_MPPI, tilt_limit=lim, tilt_weight=w)

    def fly(grid: list, n: int, seed: int) -> pd.DataFrame:
        """Each setting of ``grid`` on the first ``n`` episodes of the draw of ``seed``; episodes named by label."""
        runs = [R.TableRun([R.Setup(PH, NET, "mppi", "controlled")], n, cfg_of(*g)) for g in grid]
        out = R.run_tables(runs, get, seed=seed, compile=True, progress=False, executor="processes")
        return pd.concat(
            [eps.assign(model=label(*g)) for g, (eps, _) in zip(grid, out, strict=True)], ignore_index=True
        )

    sel = fly(GRID, 32, 777)

    sel_table = R.summarize(sel)

    atomic_write(Path(args.out) / "realistic_tilt_select.csv", lambda t: sel_table.to_csv(t, index=False))

    print(
        sel_table[["model", "pos_err_mean", "rot_err_mean", "crash_rate", "tilt_max", "du_mean"]].round(4).to_string()
    )

    score = {g: (sel[sel.model == label(*g)].crashed.sum(), sel[sel.model == label(*g)].pos_err.mean()) for g in GRID}

    chosen = min(GRID, key=lambda g: score[g])

    print(
        f"[{time.perf_counter() - t0:5.0f} s] chosen on 32 episodes of seed 777: {label(*chosen)} "
        f"({score[chosen][0]} crashed, {score[chosen][1]:.4f} m)",
        flush=True,
    )

    if chosen[0] is not None:
        path = work / "realistic_tilt_episodes.parquet"
        if not path.exists():
            atomic_write(path, fly([chosen], 100, R.EVAL_SEED).to_parquet)
        new = pd.read_parquet(path)
        base = pd.concat(
            [
                pd.read_parquet(work / f)
                for f in (
                    "realistic_rows_episodes.parquet",
                    "realistic_motions12_episodes.parquet",
                    "realistic_random_oracle_episodes.parquet",
                )
            ]
        )
        eps = pd.concat([base[base.physics == PH], new], ignore_index=True)
        table = R.summarize(eps)
        atomic_write(HERE / "realistic_tilt_table1.csv", lambda t: table.to_csv(t, index=False))
        print(
            table[
                [
                    "model",
                    "pos_err_mean",
                    "pos_err_ci_lo",
                    "pos_err_ci_hi",
                    "rot_err_mean",
                    "crash_rate",
                    "tilt_max",
                    "du_mean",
                ]
            ]
            .round(4)
            .to_string()
        )
        print("crashed episodes:", new.episode[new.crashed].tolist())
        rows = []
        for a in (NET, "oracle", "analytical", "none"):
            for metric in ("pos_err", "rot_err"):
                r = paired_from_episodes(eps, PH, a, label(*chosen), metric=metric, n_boot=5000)
                rows.append(
                    {
                        "physics": PH,
                        "a": a,
                        "b": label(*chosen),
                        "metric": metric,
                        "mean_a": r.mean_a,
                        "mean_b": r.mean_b,
                        "ratio_b_over_a": r.mean_b / r.mean_a,
                        "ratio_ci_lo": 1 - r.rel_ci[1],
                        "ratio_ci_hi": 1 - r.rel_ci[0],
                    }
                )
        paired = pd.DataFrame(rows)
        atomic_write(HERE / "realistic_tilt_paired.csv", lambda t: paired.to_csv(t, index=False))
        print(paired.round(4).to_string())
    else:
        print("no tilt setting beat EXTENDED_MPPI on the selection episodes: the evaluation set is not flown")

    print(f"total {time.perf_counter() - t0:.0f} s")


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.realistic_tilt.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--work",
        required=True,
        type=Path,
        metavar="DIR",
        help="work folder with the datasets and models of `experiments.realistic_motor_estimates.run "
             "networks` (twelve-motion network: `experiments.realistic_history_length.run motions12`)",
    )
    ap.add_argument(
        "--out", type=Path, default=HERE_DIR, metavar="DIR", help="where its outputs go (default: %(default)s)"
    )
    ap.set_defaults(func=run)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
