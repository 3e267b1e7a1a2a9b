r"""Which MPPI settings close its precision floor on slow, smooth references without giving back the fast paths?

The PID and our MPPI (``EXTENDED_MPPI`` with the named fields replaced) on the first episodes of the tuning task
sets (the slow family's tune half, Table 1's tuning seed 777, the generalisation set's tune half); per variant the
mean position error, the crash rate and the paired MPPI ÷ PID ratio over the episodes both flew. 'oracle' needs no
dataset; 'analytical' identifies its actuator from ``data/<physics>.parquet`` where that exists.

  python -m experiments.slow_family.run --physics realistic --model oracle \\
      --sets slow-tune:12,eval:12,gen-tune:12 base sigma_floor=0.1:error_gain_min=0.05:error_slope=0.05
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent
TUNE_SEED = 777
"""Seed of the 'eval' task set drawn for tuning (Table 1 draws with 12345)."""


def parse_variant(text: str) -> dict[str, float | None]:
    """'base' → {}; 'k=v:k=v' → the MPPIConfig fields to replace ('None' for None)."""
    if text == "base":
        return {}
    out: dict[str, float | None] = {}
    for kv in text.split(":"):
        k, sep, v = kv.partition("=")
        if not sep:
            raise SystemExit(f"variant {text!r}: {kv!r} is not field=value")
        out[k] = None if v == "None" else float(v)
    return out


def run(args: argparse.Namespace) -> None:
    """Fly every task set with the PID and each variant."""
    from dataclasses import replace

    import numpy as np
    import torch

    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.core.threads import configure_threads
    from quadmppi.evaluation.runner import evaluate, task_set_trajectories
    from quadmppi.learning.checkpoints import get_model

    configure_threads()
    torch.set_flush_denormal(True)
    model = get_model(args.physics, args.model, args.models_dir, args.data_dir)
    variants = [(v, replace(EXTENDED_MPPI, **parse_variant(v))) for v in args.variants]
    for spec in args.sets.split(","):
        name, _, n = spec.partition(":")
        trajs, _ = task_set_trajectories(name, int(n or 12), TUNE_SEED, args.physics)
        pid = evaluate(args.physics, "pid", trajs, progress=False).episodes
        pe, pc = pid.pos_err.to_numpy(), pid.crashed.to_numpy()
        print(f"{args.physics} {name}: PID {pe.mean():.4f} m, crash {pc.mean():.2f}", flush=True)
        for label, cfg in variants:
            r = evaluate(args.physics, "mppi", trajs, model=model, mppi_cfg=cfg, progress=False).episodes
            me, mc = r.pos_err.to_numpy(), r.crashed.to_numpy()
            ok = ~(pc | mc)
            d = me[ok] - pe[ok]
            half = 1.96 * d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else np.nan
            print(f"  {label:60s} {me.mean():.4f} m, crash {mc.mean():.2f}; both flown: MPPI ÷ PID "
                  f"{me[ok].mean() / pe[ok].mean():.3f}, difference {d.mean():+.4f} ± {half:.4f} m, "
                  f"MPPI ≤ PID on {np.mean(d <= 0):.0%}", flush=True)


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.slow_family.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--physics", default="explicit")
    ap.add_argument("--model", default="analytical")
    ap.add_argument("--sets", default="slow-tune:12", help="task sets with episode counts, e.g. slow-tune:12,eval:12")
    ap.add_argument("--models-dir", default="models")
    ap.add_argument("--data-dir", default="data")
    ap.add_argument("variants", nargs="*", default=["base"], help="'base' or field=value:field=value")
    ap.set_defaults(func=run)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
