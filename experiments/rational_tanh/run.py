"""Does a rational tanh make the network rows faster without changing their bits?

Its accuracy against the exp form, the bias + tanh pass timed, and a Table 1 row flown with each (one process each).
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent


def run(args: argparse.Namespace) -> None:
    """Compare the rational tanh with the exp form: accuracy, pass speed, flights."""
    import os
    import statistics
    import subprocess
    import sys
    import tempfile
    import time
    from dataclasses import replace

    import numpy as np
    import torch

    import quadmppi.models.folded as folded
    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.evaluation.runner import evaluate, task_set_trajectories
    from quadmppi.learning.checkpoints import get_model

    P = (
        4.89352455891786e-03,
        6.37261928875436e-04,
        1.48572235717979e-05,
        5.12229709037114e-08,
        -8.60467152213735e-11,
        2.00018790482477e-13,
        -2.76076847742355e-16,
    )

    """P's coefficients, x²⁰ first."""

    Q = (4.89352518554385e-03, 2.26843463243900e-03, 1.18534705686654e-04, 1.19825839466702e-06)

    """Q's coefficients, x²⁰ first."""

    CLAMP = 7.90531110763549805

    """|x| beyond which float32 tanh is ±1 to rounding."""

    VARIANTS = ("exp form", "rational")

    def tanh_rational(x: torch.Tensor) -> torch.Tensor:
        """The tanh x·P(x²)/Q(x²) of x clamped to ±CLAMP (Horner's scheme)."""
        x = torch.clamp(x, -CLAMP, CLAMP)
        x2 = x * x
        p = x2 * P[6] + P[5]
        for c in P[4::-1]:
            p = p * x2 + c
        q = x2 * Q[3] + Q[2]
        for c in Q[1::-1]:
            q = q * x2 + c
        return x * p / q

    def exp_form(x: torch.Tensor) -> torch.Tensor:
        """Today's fused tanh."""
        return folded._tanh(x, True)

    def main() -> None:
        """Accuracy, kernel rounds, flight rounds."""
        a = args
        if a.flight:
            return flight(a.flight, a.models, a.data, a.seconds)
        torch.set_num_threads(1)
        torch.set_flush_denormal(True)
        g = torch.linspace(-12, 12, 2_000_001)
        ref = torch.tanh(g.double())
        for name, f in (("exp form", exp_form), ("rational", tanh_rational)):
            err = (torch.compile(f)(g.clone()).double() - ref).abs()
            rel = (err / ref.abs().clamp(min=1e-30) / torch.finfo(torch.float32).eps).max()
            print(f"{name}: max |error| {err.max():.2e}, max relative {rel:.1f} float32 eps")

        x, b = torch.randn(64, 4096) * 2, torch.randn(64) * 0.1
        kern = {
            name: torch.compile(lambda x, b, f=f: f(x - (-b)[:, None]), dynamic=False)
            for name, f in (("exp form", exp_form), ("rational", tanh_rational))
        }
        for k in kern.values():
            k(x, b)
        t: dict[str, list[float]] = {n: [] for n in kern}
        for _ in range(30):
            for n, k in kern.items():
                t0 = time.perf_counter()
                for _ in range(40):
                    k(x, b)
                t[n].append((time.perf_counter() - t0) / 40)
        ratio = np.array(t["exp form"]) / np.array(t["rational"])  # paired within a round
        print(
            "bias + tanh pass, (64, 4096), one thread, 30 interleaved rounds: "
            + ", ".join(f"{n} {statistics.median(v) / (64 * 4096) * 1e9:.2f} ns/element" for n, v in t.items())
            + f"; exp form / rational median {np.median(ratio):.2f} [{np.percentile(ratio, 10):.2f}, "
            f"{np.percentile(ratio, 90):.2f}] (10th, 90th percentile)"
        )

        walls: dict[str, list[float]] = {n: [] for n in VARIANTS}
        pos: dict[str, np.ndarray] = {}
        cache = tempfile.mkdtemp(prefix="tanh_rational_")
        for r in range(a.rounds + 1):  # round 0 compiles each variant's graph into its own cache
            for n in VARIANTS if r % 2 else VARIANTS[::-1]:  # ABBA: the first flight of a round is no one's
                env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": os.path.join(cache, n.replace(" ", "_"))}
                out = (
                    subprocess.run(
                        [
                            sys.executable,
                            "-m",
                            "experiments.rational_tanh.run",
                            "--flight",
                            n,
                            "--models",
                            a.models,
                            "--data",
                            a.data,
                            "--seconds",
                            str(a.seconds if r else 0.1),
                        ],
                        env=env,
                        check=True,
                        capture_output=True,
                        text=True,
                    )
                    .stdout.splitlines()[-1]
                    .split()
                )
                if r:
                    walls[n].append(float(out[0]))
                    pos[n] = np.array([float.fromhex(v) for v in out[1:]])
        med = {n: statistics.median(w) for n, w in walls.items()}
        paired = np.array(walls["exp form"]) / np.array(walls["rational"])
        d = pos["rational"] / pos["exp form"]
        print(
            f"explicit mlp-residual, 100 episodes × {a.seconds} s, one thread, {a.rounds} ABBA rounds (one process per "
            "flight, each variant compiled into its own cache): "
            + ", ".join(f"{n} {med[n]:.1f} s {[round(w, 1) for w in walls[n]]}" for n in VARIANTS)
            + f"; exp form / rational, paired by round: median {np.median(paired):.3f} {np.round(paired, 3).tolist()}"
        )
        print(
            f"position error per episode, rational / exp form: mean {d.mean():.5f}, min "
            f"{d.min():.5f}, max {d.max():.5f};"
            f" row mean {pos['exp form'].mean():.6f} → {pos['rational'].mean():.6f} m; "
            f"{int((pos['rational'] != pos['exp form']).sum())} of {len(d)} episodes' errors differ in their bits"
        )

    def flight(variant: str, models: str, data: str, seconds: float) -> None:
        """One timed flight of the row with ``variant``'s tanh (after a short one that compiles).

        Prints wall time and errors. In a process of its own, with the variant's own compile cache: no graph traced
        or compiled for the other variant can be reused.
        """
        if variant == "rational":
            folded._tanh = lambda x, fused: tanh_rational(x) if fused else torch.tanh(x)
        torch.set_num_threads(1)
        torch.set_flush_denormal(True)
        cfg = replace(EXTENDED_MPPI, seed=12345)  # notebook 03's mppi_cfg
        trajs, _ = task_set_trajectories("eval", 100, 12345, "explicit")
        model = get_model("explicit", "mlp-residual", models, data)
        evaluate(
            "explicit", "mppi", trajs[:8], model=model, mppi_cfg=cfg, compile=True, progress=False, max_duration_s=0.1
        )
        t0 = time.perf_counter()
        ep = evaluate(
            "explicit", "mppi", trajs, model=model, mppi_cfg=cfg, compile=True, progress=False, max_duration_s=seconds
        ).episodes
        wall = time.perf_counter() - t0
        print(f"{wall:.3f} " + " ".join(float(v).hex() for v in ep.pos_err.to_numpy()))

    main()


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.rational_tanh.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--models",
        required=True,
        metavar="DIR",
        help="models folder of a report build (`make report`: its models/ and data/ folders)",
    )
    ap.add_argument(
        "--data",
        required=True,
        metavar="DIR",
        help="data folder of a report build (`make report`: its models/ and data/ folders)",
    )
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=0.5)
    ap.add_argument(
        "--flight", choices=("exp form", "rational"), help="(internal) fly once with this variant and print"
    )
    ap.set_defaults(func=run)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
