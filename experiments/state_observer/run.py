r"""Does a state observer close MPPI's gap to the PID on the slow family where the estimate is noisy?

MPPI plans from the state it is given. Where the onboard estimate is noisy (``realistic``: white noise of 1 cm,
0.01 rad, 3 cm/s and 0.1 rad/s at every sample) it replans from each noisy sample; without the noise it flies the
slow family below the PID. The observer here blends MPPI's own one-step prediction (its model from the last
filtered state and the applied command, plus its model-error estimate) with the measurement:
x̂ = x̂⁻ + L·(y − x̂⁻), per component group (position, attitude, velocity, body rates), the quaternion renormalised.
L = 1 is MPPI as it is. The PID and MPPI fly the first episodes of the tuning task sets (as experiments/slow_family).

  python -m experiments.state_observer.run --physics realistic --model oracle --sets slow-tune:12 \
      base L=0.3 pos=0.3:vel=0.3

``--noise`` flies a copy of the world whose estimate noise keeps only the named component (pos, att, vel, rate) or
none of it (``none``); the truth, its gusts and the controllers are the same. ``--truth`` gives MPPI the true state
(the world's estimate noise drawn but not seen).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

GROUPS = {"pos": slice(0, 3), "att": slice(3, 7), "vel": slice(7, 10), "rate": slice(10, 13)}


def observer_gains(text: str) -> np.ndarray:
    """'base' → ones (13,); 'L=0.3' → 0.3 everywhere; 'pos=0.3:vel=0.5' → those groups (others 1)."""
    gains = np.ones(13)
    if text == "base":
        return gains
    for kv in text.split(":"):
        k, _, v = kv.partition("=")
        if k == "L":
            gains[:] = float(v)
        elif k in GROUPS:
            gains[GROUPS[k]] = float(v)
        else:
            raise SystemExit(f"variant {text!r}: {k!r} is not L or one of {sorted(GROUPS)}")
    return gains


def observed_tracker(base: type, gains: np.ndarray) -> type:
    """A subclass of MPPITracker that plans from the observer's state instead of the measured one."""
    from quadmppi.control.error_estimate import one_step
    from quadmppi.core.state import DroneState

    class Observed(base):  # type: ignore[misc, valid-type]
        def reset(self, state, trajectories, end_s=None):  # noqa: ANN001, ANN202
            super().reset(state, trajectories, end_s)
            self._xhat = state.as_array().copy()

        def _command(self, state: DroneState, k: int) -> np.ndarray:
            y = state.as_array()
            xhat = y.copy()
            mppi, active = self.mppi, self._active
            if k > 0 and mppi.last_state is not None and len(active):
                pred = one_step(mppi.model, mppi.last_state, mppi._u_prev)
                p = torch.stack(pred[:13], -1).numpy().astype(np.float64)
                if mppi.cfg.error_gain and mppi.d is not None:
                    p[:, list(mppi.observe)] += mppi.d.T.numpy()
                ya = y[active]
                f = p + gains * (ya - p)
                f[:, 3:7] /= np.linalg.norm(f[:, 3:7], axis=1, keepdims=True)
                ok = np.isfinite(f).all(1)
                xhat[active[ok]] = f[ok]
            self._xhat = xhat
            return super()._command(DroneState.from_array(xhat, crashed=state.crashed), k)

    return Observed


def noise_variant(physics: str, keep: str) -> str:
    """The name of ``physics`` with its estimate noise cut to the component ``keep`` ('full': itself), registered."""
    from dataclasses import replace

    from quadmppi.sim.physics import get_physics, register_physics

    if keep == "full":
        return physics
    base = get_physics(physics)
    noise = base.effects.estimate
    zero = (0.0, 0.0, 0.0)
    fields = {"pos": "pos", "att": "att", "vel": "vel", "rate": "ang_vel"}
    estimate = None if keep == "none" else replace(noise, **{f: zero for k, f in fields.items() if k != keep})
    name = f"{physics}-noise-{keep}"
    register_physics(replace(base, name=name, effects=replace(base.effects, estimate=estimate)))
    return name


def run(args: argparse.Namespace) -> None:
    """Fly every task set with the PID and each variant."""
    import quadmppi.control.tracker as T
    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.core.threads import configure_threads
    from quadmppi.evaluation import runner as R
    from quadmppi.learning.checkpoints import get_model

    configure_threads()
    torch.set_flush_denormal(True)
    physics = noise_variant(args.physics, args.noise)
    if args.truth:
        from quadmppi.sim.base import Simulator

        Simulator.observe = lambda self, state: state  # type: ignore[method-assign]
    model = get_model(physics, args.model, args.models_dir, args.data_dir)
    plain = T.MPPITracker
    for spec in args.sets.split(","):
        name, _, n = spec.partition(":")
        trajs, _ = R.task_set_trajectories(name, int(n or 12), 777, args.physics)
        pid = R.evaluate(physics, "pid", trajs, progress=False).episodes
        pe = pid.pos_err.to_numpy()
        print(f"{physics} {name}: PID {pe.mean():.4f} m, crash {pid.crashed.mean():.2f}", flush=True)
        for v in args.variants:
            R.MPPITracker = observed_tracker(plain, observer_gains(v))
            try:
                r = R.evaluate(physics, "mppi", trajs, model=model, mppi_cfg=EXTENDED_MPPI, progress=False).episodes
            finally:
                R.MPPITracker = plain
            me = r.pos_err.to_numpy()
            ok = ~(pid.crashed.to_numpy() | r.crashed.to_numpy())
            d = me[ok] - pe[ok]
            half = 1.96 * d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else np.nan
            print(f"  {v:28s} MPPI {me.mean():.4f} m crash {r.crashed.mean():.2f} "
                  f"ratio {me[ok].mean() / pe[ok].mean():.3f} diff {d.mean() * 1e3:+.1f} ± {half * 1e3:.1f} mm "
                  f"|du| {r.du_mean.mean():.0f}", flush=True)


def main() -> None:
    """Parse the arguments and run."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--physics", default="realistic")
    ap.add_argument("--model", default="oracle")
    ap.add_argument("--sets", default="slow-tune:12")
    ap.add_argument("--noise", default="full", choices=("full", "none", "pos", "att", "vel", "rate"),
                    help="the estimate noise kept (default: the world's own)")
    ap.add_argument("--truth", action="store_true", help="MPPI (and the PID) see the true state")
    ap.add_argument("--models-dir", default="models")
    ap.add_argument("--data-dir", default="data")
    ap.add_argument("variants", nargs="+")
    run(ap.parse_args())


if __name__ == "__main__":
    main()
