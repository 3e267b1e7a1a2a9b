"""ms per MPPI step in evaluate(): the whole step and MPPI.command alone, in this checkout.

Explicit physics, the analytical model, EXTENDED_MPPI compiled, E = 1 and 20 episodes cut at 2 s. Run it in two
checkouts one after the other (a `git worktree` of the older commit, with PYTHONPATH pointing at it) and compare
the printed JSON: {E: [ms per step, ms of MPPI.command]}.
"""

import argparse
import json
import time


def run(label: str) -> dict:
    """Fly the two batch sizes and return {E: (step ms, MPPI.command ms)}."""
    import numpy as np

    import quadmppi.evaluation.runner as R
    from quadmppi.control.quad import EXTENDED_MPPI, quad_mppi
    from quadmppi.models.analytical import AnalyticalModel

    try:  # where evaluate() builds its MPPI: the tracker, or (before it) the runner
        import quadmppi.control.tracker as host
    except ImportError:
        host = R
    inner: list[float] = []

    def timed_mppi(*a: object, **k: object) -> object:
        m = quad_mppi(*a, **k)
        command = m.command

        def timed(*x: object) -> object:
            t = time.perf_counter()
            out = command(*x)
            inner.append((time.perf_counter() - t) * 1e3)
            return out

        m.command = timed
        return m

    host.quad_mppi = timed_mppi
    out = {}
    for E in (1, 20):
        inner.clear()
        res = R.evaluate("explicit", "mppi", [t.trajectory() for t in R.eval_tasks(E)], model=AnalyticalModel(),
                         mppi_cfg=EXTENDED_MPPI, compile=True, progress=False, max_duration_s=2.0)
        out[E] = (float(res.episodes.ms_per_step.iloc[0]) * E, float(np.median(inner[20:])))
    print(label, json.dumps(out), flush=True)
    return out


def main() -> None:
    """Parse the arguments and run."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--label", default="this-checkout", help="printed before the JSON")
    run(ap.parse_args().label)


if __name__ == "__main__":
    main()
