"""Quality per millisecond: mean tracking error against ms per control step, our MPPI and pytorch_mppi's, side by side.

``python -m quadmppi.bench pareto [--episodes 100] [--ks 64,128,256,512,1024] [--out FILE]`` flies Table 1's
evaluation episodes (the first ``--episodes`` of its seeded set, the same for every point) with the same model —
the analytical model on ``explicit`` and the trained mlp-residual on ``pybullet-aero`` (``--models-dir``,
``--data-dir``) — once per sample count K, with

- **ours**: Table 1's MPPI (:data:`TABLE1_MPPI`, notebook 03's setting, compiled) at that K;
- **pytorch_mppi**: its ``MPPI_Batched`` with our model's ``step`` as dynamics and our eq. (3) cost (Q
  "controlled", the crash term and φ = q(x_T) at the last step, as :mod:`quadmppi.bench.mppi` gives it) on the
  same reference window, in its faster form (eager or its own ``compile()``, timed on the same batch first), with
  its noise σ and temperature λ chosen on a tuning set disjoint from the episodes flown (:func:`tune_peer`).

One row per (model, implementation, K): mean and 95 % interval of the position error, crash rate, mean |Δu|,
and ms per control step per episode (the median full-batch step divided by E, as ``evaluate`` reports it). The
points run in forked workers with one torch thread each, interleaved, so that the machine's speed reaches both
implementations alike. ``report.findings.pareto_ratios`` reads off the compute at equal error and the error at equal
compute.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd
import torch

from quadmppi.control.cost import CRASH_COST, Q_PRESETS, crashed, quadratic_cost, state_error
from quadmppi.control.quad import EXTENDED_MPPI
from quadmppi.control.tracker import _Episode
from quadmppi.core.errors import ConfigError
from quadmppi.core.io import atomic_write
from quadmppi.core.params import QuadParams, cf2x
from quadmppi.core.state import DroneState
from quadmppi.models.base import DynamicsModel
from quadmppi.tasks.trajectories import Trajectory, reference

TABLE1_MPPI = replace(EXTENDED_MPPI, K=512, T=16, ess=20.0)
"""Table 1's MPPI (notebook 03's parameters; a test keeps them equal). The recorded sweep
(experiments/recorded/pareto.csv) names the commit it flew; a sweep before the σ floor and the online gain flew σ
constant, β 0.5 and slope 0.02."""
CASES = (("explicit", "analytical"), ("pybullet-aero", "mlp-residual"))
"""(physics, model) of the sweep: the physical model where it is exact, the learned residual where it is needed."""
KS = (64, 128, 256, 512, 1024)
"""Sample counts K of the sweep (T = 16 for both: Table 1's horizon)."""
PEER_SIGMAS = (0.01, 0.02, 0.05)
"""pytorch_mppi's noise std (fraction of hover RPM) tried on the tuning set (the paper's plain MPPI: 0.05)."""
PEER_LAMBDAS = (0.0003, 0.001, 0.01)
"""pytorch_mppi's temperatures λ tried on the tuning set (it has no effective-sample-size rule)."""
TUNE_SEED, TUNE_EPISODES, TUNE_K = 777, 10, 512
"""The peer's tuning set: episodes of the evaluation's families drawn with another seed than Table 1's."""
PEER_FORMS = ("eager", "compiled")
NONFINITE_COST = 1e9
"""The peer's running cost of a sample whose cost is not finite (ours drops such a sample as crashed)."""


class PeerTracker:
    """pytorch_mppi's ``MPPI_Batched`` as a :class:`~quadmppi.control.tracker.Controller`, with our model and cost.

    Its running cost at horizon step t is q(x_t − r_{k+1+t}) + CRASH_COST·C_t with Q = ``q`` and C_t = 1 from the
    sample's first crash on (carried as a 14th state value, as our eq. (3) carries it), the last step weighted
    1 + ``terminal_weight`` (our terminal φ); a non-finite cost counts as :data:`NONFINITE_COST`; the reference
    window is that of our MPPI. It plans the departure δ = u − hover RPM (nominal 0, bounds [min_rpm, max_rpm] −
    hover): pytorch_mppi's own control-cost term λ·δᵀΣ⁻¹ε then penalises leaving hover, not thrust as such.
    ``sigma``: the noise std as a fraction of hover RPM; ``lam``: λ. Markov models only (a model with a carried
    history needs our MPPI). ``compiled``: with pytorch_mppi's own ``compile()``. Its samples are drawn from
    torch's global generator, seeded with ``seed`` at :meth:`reset`, and shared by all episodes (its design).
    """

    inner_loop = None

    def __init__(self, model: DynamicsModel, K: int, T: int = 16, sigma: float = 0.05, lam: float = 1.0,
                 q: str = "controlled", params: QuadParams | None = None, terminal_weight: float = 1.0,
                 compiled: bool = False, seed: int = 0) -> None:
        """See the class."""
        if getattr(model, "extra_dim", 0):
            raise ConfigError(f"PeerTracker needs a Markov model; {type(model).__name__} carries "
                              f"{model.extra_dim} extra state values")
        if q not in Q_PRESETS:
            raise ConfigError(f"q={q!r} unknown; allowed: {tuple(Q_PRESETS)}")
        for name, v in (("K", K), ("T", T)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"{name}={v!r} must be an integer ≥ 1")
        for name, v in (("sigma", sigma), ("lam", lam)):
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ConfigError(f"{name}={v!r} must be a finite number > 0")
        self.model, self.K, self.horizon, self.sigma, self.lam = model, K, T, float(sigma), float(lam)
        self.params = params or cf2x()
        self.q = torch.as_tensor(Q_PRESETS[q], dtype=torch.float32)
        self.factor = torch.ones(T)
        self.factor[-1] += terminal_weight
        self.compiled, self.seed = compiled, seed
        self.step_ms: list[float] = []
        self._episode: _Episode | None = None

    def reset(self, state: DroneState, trajectories: Sequence[Trajectory], end_s: npt.ArrayLike | None = None) -> None:
        """A fresh pytorch_mppi for these trajectories (nominal at hover, the generator seeded)."""
        from pytorch_mppi import MPPI_Batched

        self._episode = ep = _Episode(state, trajectories, end_s, self.horizon)
        ref = np.stack([reference(tr, ep.times) for tr in ep.trajectories], axis=1)  # (S+1+T, E, 12)
        self._ref = torch.as_tensor(np.swapaxes(ref, 0, 1), dtype=torch.float32)  # (E, S+1+T, 12)
        self._window = self._ref[:, 1:1 + self.horizon].clone()  # updated in place each step (compiled: one graph)
        E, K, p = ep.E, self.K, self.params
        half_h, q, factor, window, model = 0.5 * p.collision_height, self.q, self.factor, self._window, self.model
        hover = float(p.hover_rpm)

        def dynamics(x: torch.Tensor, du: torch.Tensor, t: int) -> torch.Tensor:
            nxt = model.step(x[:, :13], du + hover)
            dead = torch.maximum(x[:, 13], crashed(nxt, half_h).to(x.dtype))  # C = 1 from the first crash on
            return torch.cat([nxt, dead[:, None]], 1)

        def cost(x: torch.Tensor, du: torch.Tensor, t: int) -> torch.Tensor:
            xe = x.view(E, K, 14)
            c = quadratic_cost(state_error(xe[..., :13], window[:, t, None, :]), q) + CRASH_COST * xe[..., 13]
            c = torch.where(torch.isfinite(c), c, torch.full_like(c, NONFINITE_COST))
            return (c * factor[t]).reshape(E * K)

        torch.manual_seed(self.seed)
        sigma = torch.eye(4) * (self.sigma * hover) ** 2
        self.peer = MPPI_Batched(dynamics, cost, 14, sigma, num_envs=E, num_samples=K, horizon=self.horizon,
                                 lambda_=self.lam, u_min=torch.full((4,), p.min_rpm - hover),
                                 u_max=torch.full((4,), p.max_rpm - hover), u_init=torch.zeros(4),
                                 step_dependent_dynamics=True)
        self.peer.U = torch.zeros(E, self.horizon, 4)  # its nominal starts as noise; ours starts at hover, so does this
        if self.compiled:
            dcfg = torch._dynamo.config  # one entry per (E, K) and step index: PyTorch's limit (8) would fall back
            dcfg.recompile_limit = max(dcfg.recompile_limit, 256)
            dcfg.accumulated_recompile_limit = max(dcfg.accumulated_recompile_limit, 4096)
            self.peer.compile()
        self._hover = hover
        self.step_ms = []

    def command(self, state: DroneState, t: float) -> np.ndarray:
        """Motor speeds (E, 4) (RPM) for the measured ``state`` at step t (s) of the control grid."""
        if self._episode is None:
            raise ConfigError("call reset(state, trajectories) before command")
        k = self._episode.step_of(t)
        with torch.inference_mode():
            t0 = time.perf_counter()  # what ours times too: the state in, the window, the plan, the command out
            self._window.copy_(self._ref[:, k + 1:k + 1 + self.horizon])
            x = torch.as_tensor(state.as_array(), dtype=torch.float32)
            x = torch.cat([x, torch.zeros(len(x), 1)], 1)
            rpm = (self.peer.command(x) + self._hover).numpy().astype(np.float64)
            self.step_ms.append((time.perf_counter() - t0) * 1e3)
        return rpm


@dataclass(frozen=True)
class Point:
    """One flight of the sweep: a case, an implementation ('quadmppi' or 'pytorch_mppi') and its settings."""

    physics: str
    model: str
    impl: str
    K: int
    sigma: float = 0.05
    lam: float = 1.0
    compiled: bool = True
    n_episodes: int = 100
    seed: int = 12345
    """The task set's seed (Table 1's: 12345; the peer's tuning set: :data:`TUNE_SEED`)."""


def fly_point(point: Point, model: DynamicsModel) -> dict[str, object]:
    """Fly one point on its episodes with ``model`` (the case's); one row of the sweep's table."""
    from quadmppi.evaluation.runner import evaluate, task_set_trajectories
    from quadmppi.evaluation.stats import bootstrap_ci
    from quadmppi.sim import get_physics

    trajs, _ = task_set_trajectories("eval", point.n_episodes, point.seed, point.physics)
    if point.impl == "quadmppi":
        res = evaluate(point.physics, "mppi", trajs, model=model, mppi_cfg=replace(TABLE1_MPPI, K=point.K),
                       compile=point.compiled, progress=False)
    elif point.impl == "pytorch_mppi":
        peer = PeerTracker(model.for_inference(), point.K, TABLE1_MPPI.T, point.sigma, point.lam,
                           params=get_physics(point.physics).params, compiled=point.compiled)
        res = evaluate(point.physics, peer, trajs, progress=False)
    else:
        raise ConfigError(f"impl={point.impl!r} unknown; allowed: ('quadmppi', 'pytorch_mppi')")
    ep = res.episodes
    lo, hi = bootstrap_ci(ep.pos_err.to_numpy())
    return {"physics": point.physics, "model": point.model, "impl": point.impl, "K": point.K, "T": TABLE1_MPPI.T,
            "sigma": point.sigma if point.impl == "pytorch_mppi" else TABLE1_MPPI.sigma,
            "lam": point.lam if point.impl == "pytorch_mppi" else math.nan,
            "form": "compiled" if point.compiled else "eager", "n_episodes": point.n_episodes,
            "pos_err_mean": ep.pos_err.mean(), "pos_err_ci_lo": lo, "pos_err_ci_hi": hi,
            "crash_rate": ep.crashed.mean(), "du_mean": ep.du_mean.mean(), "ms_per_step": ep.ms_per_step.iloc[0],
            "wall_s": res.wall_s}


def faster_form(model: DynamicsModel, E: int = 100, K: int = TUNE_K, repeats: int = 10,
                forms: Sequence[str] = PEER_FORMS) -> tuple[str, dict]:
    """pytorch_mppi's faster form ('eager' or 'compiled') for this model at E episodes × K samples, one thread."""
    from quadmppi.tasks.trajectories import Hover

    trajs = [Hover((0.0, 0.0, 1.0), 2.0)] * E
    start = DroneState.hover(np.tile([0.0, 0.0, 1.0], (E, 1)), np.zeros(E))
    ms, threads = {}, torch.get_num_threads()
    torch.set_num_threads(1)  # as the sweep's workers run
    try:
        for form in forms:
            peer = PeerTracker(model, K, compiled=form == "compiled")
            peer.reset(start, trajs)
            for k in range(3 + repeats):
                peer.command(start, k / 48)
            ms[form] = float(np.median(peer.step_ms[3:]))
    finally:
        torch.set_num_threads(threads)
    return min(ms, key=ms.get), ms


def tune_peer(physics: str, name: str, model: DynamicsModel, form: str, executor: str = "processes",
              episodes: int = TUNE_EPISODES, K: int = TUNE_K) -> tuple[float, float, pd.DataFrame]:
    """pytorch_mppi's (σ, λ) with the lowest mean position error on the tuning set (crashes count as 1 m)."""
    from quadmppi.core.executor import using_executor

    points = [Point(physics, name, "pytorch_mppi", K, s, lam, form == "compiled", episodes, TUNE_SEED)
              for s in PEER_SIGMAS for lam in PEER_LAMBDAS]
    with using_executor(executor) as ex:
        rows = ex.map(lambda p: fly_point(p, model), points, [f"tune σ={p.sigma} λ={p.lam}" for p in points])
    df = pd.DataFrame(rows)
    score = df.pos_err_mean + df.crash_rate  # a crashed episode's error counts about 1 m
    best = df.loc[score.idxmin()]
    return float(best.sigma), float(best.lam), df


def pareto(load_model: Callable[[str, str], DynamicsModel], cases: Sequence[tuple[str, str]] = CASES,
           ks: Sequence[int] = KS, n_episodes: int = 100, executor: str = "processes",
           out: str | Path | None = None, tune_episodes: int = TUNE_EPISODES, tune_k: int = TUNE_K,
           forms: Sequence[str] = PEER_FORMS, compile_ours: bool = True) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The sweep (see the module docstring): (rows, the peer's tuning rows), both written to ``out`` (column set)."""
    from quadmppi.core.executor import using_executor
    from quadmppi.core.progress import Eta, progress_line
    from quadmppi.core.threads import configure_threads

    configure_threads()
    torch.set_flush_denormal(True)
    points, tuning = [], []
    models = {(ph, m): load_model(ph, m) for ph, m in cases}  # loaded once (the analytical one is identified)
    for ph, m in cases:
        form, ms = faster_form(models[ph, m].for_inference(), n_episodes, tune_k, forms=forms)
        progress_line(f"pareto {ph} {m}: pytorch_mppi per batch step at K = {tune_k}: "
                      + ", ".join(f"{f} {v:.1f} ms" for f, v in ms.items()) + f": {form}")
        sigma, lam, tune = tune_peer(ph, m, models[ph, m], form, executor, tune_episodes, tune_k)
        tuning.append(tune.assign(faster_form=form, **{f"{f}_ms": v for f, v in ms.items()}))
        progress_line(f"pareto {ph} {m}: pytorch_mppi tuned σ = {sigma}, λ = {lam}")
        for K in ks:  # interleaved: each K's pair back to back
            points += [Point(ph, m, "quadmppi", K, compiled=compile_ours, n_episodes=n_episodes),
                       Point(ph, m, "pytorch_mppi", K, sigma, lam, form == "compiled", n_episodes)]
    eta = Eta(len(points))

    def done(i: int, row: dict) -> None:
        eta.done(1)
        p = points[i]
        progress_line(f"pareto point {int(eta.finished)} of {len(points)} ({p.physics} {p.model} {p.impl} K = {p.K}); "
                      f"{eta.summary()}")

    with using_executor(executor) as ex:
        rows = ex.map(lambda p: fly_point(p, models[p.physics, p.model]), points,
                      [f"{p.physics} {p.model} {p.impl} K={p.K}" for p in points], on_result=done,
                      cost=[p.K * (3.0 if p.model != "analytical" else 1.0) for p in points])
    df, tune = pd.DataFrame(rows), pd.concat(tuning, ignore_index=True)
    if out is not None:  # one file: the sweep's rows (set 'evaluation') and the peer's tuning rows (set 'tuning')
        both = pd.concat([df.assign(set="evaluation"), tune.assign(set="tuning")], ignore_index=True)
        atomic_write(Path(out), lambda t: both.to_csv(t, index=False))
    return df, tune


def main(argv: list[str] | None = None) -> int:
    """Command line (``argv`` default: ``sys.argv[1:]``): run the sweep, write --out, print rows and ratios."""
    import os

    # the parent compiles (faster_form) before it forks the workers: inductor's compile pool does not survive a fork
    # (a worker then waits for ever), so it compiles in-process, as notebook 03's workers do
    os.environ.setdefault("TORCHINDUCTOR_COMPILE_THREADS", "1")
    from quadmppi.learning.checkpoints import get_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100, help="Table 1's first N evaluation episodes")
    ap.add_argument("--ks", default=",".join(map(str, KS)), help="comma-separated sample counts K")
    ap.add_argument("--cases", default=",".join(f"{p}:{m}" for p, m in CASES), help="comma-separated physics:model")
    ap.add_argument("--data-dir", default="data")
    ap.add_argument("--models-dir", default="models")
    ap.add_argument("--executor", default="processes", choices=("serial", "processes"))
    ap.add_argument("--out", default="experiments/recorded/pareto.csv")
    args, _ = ap.parse_known_args(argv)
    cases = [tuple(c.split(":")) for c in args.cases.split(",")]
    ks = [int(k) for k in args.ks.split(",")]
    df, _ = pareto(lambda ph, m: get_model(ph, m, args.models_dir, args.data_dir), cases, ks, args.episodes,
                   args.executor, args.out)
    cols = ["physics", "model", "impl", "K", "form", "pos_err_mean", "crash_rate", "du_mean", "ms_per_step"]
    print(df[cols].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    from quadmppi.report.findings import pareto_ratios

    print(pareto_ratios(df).to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    return 0
