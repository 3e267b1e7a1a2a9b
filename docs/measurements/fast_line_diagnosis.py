"""Issue 13 (session 20): what happens on episode 54, the fastest short line every network crashes.

Flies evaluation episode 54 (seed 12345) alone on its drone (sim seed 0, ``drone_ids=[54]``) with ``OURS`` and
three models — its exact model (the per-drone oracle), the library's drone-estimating network and the twelve-motion
network — and prints, every 0.1 s of the first 1.2 s: the reference speed, the position error, the tilt, the
fraction of motors at their limit, and (for the estimating network) its estimate of τ_m, latency and mass against
the drone's draws, rebuilt by ``augmented_states`` over what the controller measured. Run:
``.venv/bin/python docs/measurements/fast_line_diagnosis.py [work_dir]`` after ``realistic_estimate_library.py``
(output in fast_line_diagnosis.txt).
"""
import sys
from pathlib import Path

import numpy as np
import torch

from quadmppi.control.quad import OURS
from quadmppi.core.params import DT_CTRL, cf2x
from quadmppi.core.threads import configure_threads
from quadmppi.data.dataset import load_dataset
from quadmppi.evaluation.per_drone import drone_oracle
from quadmppi.evaluation.runner import EVAL_SEED, _task_set, evaluate
from quadmppi.learning.checkpoints import load_model
from quadmppi.models.estimate import DRAWS
from quadmppi.models.history import augmented_states
from quadmppi.sim import get_physics
from quadmppi.sim.effects import describe, episode_drones

PH, EP = "realistic-random", 54


def main() -> None:
    """Fly episode EP with the three models and print the time series."""
    work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic16")
    configure_threads()
    torch.set_flush_denormal(True)
    ds = load_dataset(work / "data" / f"{PH}.parquet")
    trajs, cols = _task_set("eval", 100, EVAL_SEED, PH)
    print(f"episode {EP}: {cols['task'][EP]}, mean speed {cols['speed'][EP]:.2f} m/s, height "
          f"{cols['height'][EP]:.2f} m, duration {trajs[EP].duration:.2f} s")
    true = describe(episode_drones(get_physics(PH).effects, 0, 0, [EP])[0])
    print("drone:", {k: round(true[k], 3) for k in DRAWS})
    models = {"oracle": drone_oracle(PH, EP),
              "estimate": load_model(work / "models" / f"{PH}-estimate.pt", ds.hash),
              "motions12": load_model(work / "models" / f"{PH}-motions12.pt", ds.hash)}
    max_rpm = cf2x().max_rpm
    for name, m in models.items():
        res = evaluate(PH, "mppi", [trajs[EP]], m.eval(), OURS, progress=False, compile=True, drone_ids=[EP])
        f, ref = res.flight, res.ref
        ep = res.episodes.iloc[0]
        print(f"\n{name}: pos err {ep.pos_err:.3f} m, crashed {bool(ep.crashed)}, peak tilt {ep.tilt_max:.2f} rad")
        x = f.states[:, 0]
        z_body = 1 - 2 * (x[:, 3] ** 2 + x[:, 4] ** 2)  # R[2, 2] = cos(tilt)
        tilt = np.arccos(np.clip(z_body, -1, 1))
        err = np.linalg.norm(x[:, :3] - ref[:len(x), 0, :3], axis=1)
        vref = np.linalg.norm(ref[:len(x), 0, 6:9], axis=1)
        sat = (f.rpm[:, 0] >= max_rpm * 0.999).mean(1)
        est = None
        if name == "estimate":
            seen = f.observed if f.observed is not None else f.states
            aug = augmented_states(m, torch.as_tensor(seen, dtype=torch.float32),
                                   torch.as_tensor(f.rpm, dtype=torch.float32))[:, 0].numpy()
            est = aug[:, -2 * len(DRAWS):-len(DRAWS)]
        crash = np.flatnonzero(f.crashed[:, 0])
        print(f"  first crash flag at t = {f.t[crash[0]]:.2f} s" if len(crash) else "  no crash")
        print("    t   v_ref  pos_err  tilt  at_max" + ("   tau_hat  lat_hat  mass_hat" if est is not None else ""))
        for k in range(0, min(len(x) - 1, int(1.2 / DT_CTRL) + 1), 5):
            row = f"  {f.t[k]:4.2f}  {vref[k]:5.2f}  {err[k]:6.3f}  {tilt[k]:4.2f}  {sat[k]:5.2f}"
            if est is not None:
                row += f"   {est[k, 0]:7.3f}  {est[k, 1]:7.2f}  {est[k, 2]:8.3f}"
            print(row)


if __name__ == "__main__":
    main()
