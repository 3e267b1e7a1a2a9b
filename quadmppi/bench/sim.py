"""Benchmarks (scripts, not tests): ``python -m quadmppi.bench sim``, ``... bench mppi`` or ``... bench executor``.

Each figure is the median over repeats; ratios compare peers measured in the same run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from quadmppi.core.state import DroneState


def bench_sim(repeats: int = 5, control_steps: int = 24) -> list[dict]:
    """Drone-physics-steps per second of both backends at several batch sizes."""
    from quadmppi.sim import make_sim

    rows = []
    for physics, sizes in [("explicit", (1, 27, 1000)), ("pybullet", (1, 27))]:
        for n in sizes:
            sim = make_sim(physics, n)
            start = DroneState.hover(np.c_[np.arange(n) * 0.5, np.zeros(n), np.ones(n)])
            rpm = np.full((n, 4), sim.params.hover_rpm)
            rates = []
            for _ in range(repeats):
                sim.reset(start)
                t0 = time.perf_counter()
                for _ in range(control_steps):
                    sim.step(rpm)
                dt = time.perf_counter() - t0
                rates.append(n * control_steps * sim.substeps / dt)
            sim.close()
            rows.append({"backend": physics, "n_drones": n, "drone_steps_per_s": statistics.median(rates)})
            print(f"{physics:9s} N={n:5d}: {rows[-1]['drone_steps_per_s'] / 1e3:9.1f} k drone-steps/s")
    return rows


def main(argv: list[str] | None = None) -> int:
    """``python -m quadmppi.bench sim|mppi|executor|pareto`` (``argv`` default: ``sys.argv[1:]``): the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["sim", "mppi", "executor", "pareto"])
    ap.add_argument("--repeats", type=int, default=5)
    args, _ = ap.parse_known_args(argv)
    if args.what == "sim":
        bench_sim(args.repeats)
    elif args.what == "pareto":
        from quadmppi.bench.pareto import main as pareto_main

        rest = list(sys.argv[1:] if argv is None else argv)
        rest.remove("pareto")
        return pareto_main(rest)
    elif args.what == "executor":
        from quadmppi.bench.executor import main as executor_main

        rest = list(sys.argv[1:] if argv is None else argv)
        rest.remove("executor")
        return executor_main(rest)
    else:
        from quadmppi.bench.mppi import main as mppi_main

        # the MPPI benchmark parses the same arguments (--repeats included), less the "mppi" choice
        rest = list(sys.argv[1:] if argv is None else argv)
        rest.remove("mppi")
        return mppi_main(rest)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
