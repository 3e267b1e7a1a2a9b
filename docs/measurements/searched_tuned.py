"""Issue 16: the search around the hand-tuned "tuned" Q preset (`make tune TUNE_BASE=tuned`), on the evaluation set.

Flies pybullet-aero · mlp-residual with Table 1's MPPI settings and the "tuned" Q preset (the hand-tuned one), and
with the search result in ``tuned_dir`` (its K, T, σ, ESS and Q), on the 100 evaluation episodes (seed 12345),
and pairs them by episode. Run: `.venv/bin/python docs/measurements/searched_tuned.py MODELS_DIR DATA_DIR
TUNED_DIR` (≈ 4 min on the 2-core VM, two forked workers; output in searched_tuned.txt).
"""
import sys

import torch

from quadmppi.control.mppi import MPPIConfig
from quadmppi.evaluation.runner import SEARCHED, Setup, run_table
from quadmppi.evaluation.stats import paired_comparison
from quadmppi.learning.checkpoints import get_model

models_dir, data_dir, tuned_dir = sys.argv[1:4]
torch.set_num_threads(2)
torch.set_flush_denormal(True)
cfg = MPPIConfig(K=512, T=16, sigma=0.01, ess=20.0, nominal="feedforward", noise_rho=0.8, du_weight=2.4,
                 observer_gain=0.5)  # notebook 03's defaults when measured (session 9; before the slope, DESIGN §7.16)
setups = [Setup("pybullet-aero", "mlp-residual", "mppi", q) for q in ("tuned", SEARCHED)]
episodes, times = run_table(setups, lambda ph, m: get_model(ph, m, models_dir, data_dir), 100, cfg, compile=True,
                            progress=False, executor="processes", searched_dir=tuned_dir)
hand, found = (episodes[episodes.q_preset == q].sort_values("episode") for q in ("tuned", SEARCHED))
for name, d in (("tuned (hand)", hand), ("searched around tuned", found)):
    print(f"{name}: pos {d.pos_err.mean():.5f} m, rot {d.rot_err.mean():.5f} rad, crash {d.crashed.mean():.2f}, "
          f"{d.ms_per_step.iloc[0]:.2f} ms/step, |Δu| {d.du_mean.mean():.1f} RPM")
r = paired_comparison(hand.pos_err.to_numpy(), found.pos_err.to_numpy())
print(f"paired position error over {r.n} episodes: searched {100 * -r.rel_improvement:+.1f} % against tuned "
      f"(95 % CI {100 * -r.rel_ci[1]:+.1f} … {100 * -r.rel_ci[0]:+.1f} %)")
