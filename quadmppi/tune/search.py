"""MPPI tuned by search: Ray Tune + Optuna's TPE over K, T, σ, ESS and a scaling of Q's four blocks.

``python -m quadmppi.tune --physics explicit --model analytical [--trials 16] [--episodes 8]`` searches our
MPPI's settings (``control.quad.EXTENDED_MPPI`` with K, T, σ, ESS and Q searched) for one physics × model on a
**tuning task set disjoint from the evaluation set**: the
evaluation's task families drawn with :data:`TUNE_SEED` instead of ``EVAL_SEED`` (at low altitude where
the physics flies there). The objective, minimised, is the mean over episodes of each episode's position
error (m) + ``rot_weight`` × rotation error (rad) — by default the plain mean; with ``trim`` > 0 the worst
``trim`` share of the episodes is left out (a trimmed mean), and with ``max_crash_rate`` < 1 a trial crashing
more often gets :data:`CRASH_PENALTY` added. (A search on 100 plain-mean episodes beat both robust forms on the
evaluation set: docs/decisions.md) Each trial also records its plain means, crash rate
and ms per MPPI step. The compute budget is
a constraint on the work, not on the clock (the clock of a shared machine is not reproducible): a trial
with K·T above ``budget`` sample-steps is not flown and gets :data:`OVER_BUDGET` as its objective. The
Q searched is the ``base`` preset's diagonal (default "controlled", Table 1's main preset) with its blocks
[pos, rpy, vel, body rates] each scaled by a factor in [1/4, 4].

Bad trials stop early: a trial flies its episodes in :data:`RUNGS` growing chunks and reports the running
objective after each (``episodes`` done), and Tune's ASHA scheduler stops those in the worse half at a
rung. Each trial is one Ray task with one CPU and one torch thread. The best trial is written to
``<out_dir>/<physics>-<model>.json`` with all trials and its provenance (commit, versions, seeds, budget);
notebook 03 flies it on the evaluation set as the row with ``q_preset`` "searched"
(``evaluation.runner.SEARCHED``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from quadmppi.control.cost import Q_PRESETS
from quadmppi.control.quad import EXTENDED_MPPI
from quadmppi.core.errors import ConfigError
from quadmppi.core.io import atomic_write
from quadmppi.evaluation.runner import eval_tasks, evaluate
from quadmppi.models.base import DynamicsModel
from quadmppi.sim import get_physics

TUNE_SEED = 54321
"""Seed of the tuning task draw (the evaluation set uses EVAL_SEED = 12345, the dataset 0)."""
BLOCKS = ("pos", "rpy", "vel", "rate")
"""Q's four blocks of three (the 12-vector [pos, rpy, vel, body rates])."""
RUNGS = 3
"""Chunks of episodes per trial; the objective is reported after each (ASHA's rungs)."""
OVER_BUDGET = 1e3
"""Objective of a trial whose K·T exceeds the budget (it is not flown)."""
CRASH_PENALTY = 1.0
"""Added to the objective of a trial whose crash rate exceeds ``max_crash_rate`` (m; above any tracking error)."""
K_CHOICES = (128, 256, 512, 1024)
SIGMA_RANGE = (0.003, 0.05)
"""σ (a fraction of hover RPM) searched around our MPPI's 0.0075 (``control.quad.EXTENDED_MPPI``)."""
T_RANGE = (8, 32)
ESS_RANGE = (5.0, 100.0)
Q_RANGE = (0.25, 4.0)
"""The factor on each of Q's blocks."""


def _range(name: str, r: tuple[float, float]) -> tuple[float, float]:
    """A (lo, hi) range of positive numbers, lo ≤ hi; ConfigError names it otherwise."""
    try:
        lo, hi = (float(v) for v in r)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{name}={r!r} must be a pair (lo, hi) of numbers") from e
    if not 0 < lo <= hi < float("inf"):
        raise ConfigError(f"{name}={r!r} must be (lo, hi) with 0 < lo ≤ hi")
    return lo, hi


def _log(lo: float, hi: float) -> Any:  # noqa: ANN401 - a Tune domain or a constant
    from ray import tune

    return lo if lo == hi else tune.loguniform(lo, hi)


def search_space(k_choices: tuple[int, ...] = K_CHOICES, t_range: tuple[int, int] = T_RANGE,
                 sigma_range: tuple[float, float] = SIGMA_RANGE, ess_range: tuple[float, float] = ESS_RANGE,
                 q_range: tuple[float, float] = Q_RANGE) -> dict[str, Any]:
    """Tune's search space: K from ``k_choices``, T in ``t_range`` (inclusive), σ, ESS, Q's block scales.

    σ, ESS and the scales are log-uniform in their ranges; a range with lo = hi holds that value.
    """
    from ray import tune

    if not k_choices or any(isinstance(k, bool) or not isinstance(k, int) or k < 1 for k in k_choices):
        raise ConfigError(f"k_choices={k_choices!r} must be integers ≥ 1")
    if len(t_range) != 2 or not 1 <= t_range[0] <= t_range[1]:
        raise ConfigError(f"t_range={t_range!r} must be (lo, hi) with 1 ≤ lo ≤ hi")
    sigma, ess, q = _range("sigma_range", sigma_range), _range("ess_range", ess_range), _range("q_range", q_range)
    space: dict[str, Any] = {"K": tune.choice(list(k_choices)), "T": tune.randint(t_range[0], t_range[1] + 1),
                             "sigma": _log(*sigma), "ess": _log(*ess)}
    space |= {f"q_{b}": _log(*q) for b in BLOCKS}
    return space


def in_space(point: dict[str, Any], k_choices: tuple[int, ...] = K_CHOICES, t_range: tuple[int, int] = T_RANGE,
             sigma_range: tuple[float, float] = SIGMA_RANGE, ess_range: tuple[float, float] = ESS_RANGE,
             q_range: tuple[float, float] = Q_RANGE) -> bool:
    """Whether a point (K, T, σ, ESS, Q scales) lies in the search space of these ranges."""
    def inside(v: float, r: tuple[float, float]) -> bool:
        return r[0] * (1 - 1e-9) <= float(v) <= r[1] * (1 + 1e-9)

    return (point["K"] in k_choices and t_range[0] <= point["T"] <= t_range[1] and inside(point["sigma"], sigma_range)
            and inside(point["ess"], ess_range) and all(inside(point[f"q_{b}"], q_range) for b in BLOCKS))


SEARCHED_FIELDS = ("K", "T", "sigma", "ess")
"""The ``MPPIConfig`` fields a search varies (with Q); the others it holds at ``EXTENDED_MPPI``'s values."""


def fixed_settings() -> dict[str, Any]:
    """The ``MPPIConfig`` fields a search holds fixed, at ``EXTENDED_MPPI``'s values (recorded as ``fixed``)."""
    from dataclasses import asdict

    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(EXTENDED_MPPI).items()
            if k not in SEARCHED_FIELDS and k != "seed"}


def previous_point(path: str | Path, physics: str, model: str, base: str) -> dict[str, Any]:
    """The best setting of the search result at ``path`` as a point of the search space (K, T, σ, ESS, Q scales).

    ConfigError names the file when it is missing, unreadable, or a search of another physics × model or base.
    """
    path = Path(path)
    try:
        res = json.loads(path.read_text())
        best, got = res["best"], (res["physics"], res["model"], res["search"]["base_preset"])
        point = {"K": int(best["K"]), "T": int(best["T"]), "sigma": float(best["sigma"]), "ess": float(best["ess"]),
                 **{f"q_{b}": float(best["q_scale"][b]) for b in BLOCKS}}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ConfigError(f"start_from={str(path)!r} is not a search result of quadmppi.tune "
                          f"({type(e).__name__}: {e})") from e
    if got != (physics, model, base):
        raise ConfigError(f"start_from={str(path)!r} is the search of {got[0]}-{got[1]} around {got[2]!r}, "
                          f"not {physics}-{model} around {base!r}")
    return point


def _same(config: dict[str, Any], point: dict[str, Any]) -> bool:
    return all(np.isclose(float(config[k]), float(v)) for k, v in point.items())


def hand_point(K: int = 512, T: int = 16) -> dict[str, Any]:
    """The hand-tuned setting as a point of the search space: K, T with ``EXTENDED_MPPI``'s σ, ESS, Q."""
    return {"K": K, "T": T, "sigma": EXTENDED_MPPI.sigma, "ess": EXTENDED_MPPI.ess, **{f"q_{b}": 1.0 for b in BLOCKS}}


def q_diagonal(config: dict[str, Any], base: str = "controlled") -> list[float]:
    """The 12-vector diagonal of Q: the ``base`` preset with block b scaled by ``config['q_<b>']``."""
    if base not in Q_PRESETS:
        raise ConfigError(f"base={base!r} unknown; allowed: {tuple(Q_PRESETS)}")
    q = np.asarray(Q_PRESETS[base], dtype=float).copy()
    for i, b in enumerate(BLOCKS):
        q[3 * i:3 * i + 3] *= float(config[f"q_{b}"])
    return q.tolist()


def _chunks(n: int, rungs: int = RUNGS) -> list[int]:
    """Growing episode counts per rung (about n/4, n/4, n/2), each ≥ 1, summing to n."""
    if n < rungs:
        return [1] * n
    first = max(1, n // 4)
    return [first, first, n - 2 * first] if rungs == 3 else [n]


def trimmed_objective(scores: np.ndarray, crashed: np.ndarray, trim: float, max_crash_rate: float) -> float:
    """The mean of the per-episode ``scores`` without the worst ⌊trim·n + ½⌋, + CRASH_PENALTY if the crash rate > max.

    Rounded to the nearest count, so that ASHA's first rungs (a quarter of the episodes) already leave one out.
    """
    scores = np.sort(np.asarray(scores, dtype=float))
    if scores.size == 0:
        raise ConfigError("trimmed_objective needs at least one episode")
    keep = scores.size - int(np.floor(trim * scores.size + 0.5))
    value = float(scores[:max(keep, 1)].mean())
    return value + (CRASH_PENALTY if float(np.mean(crashed)) > max_crash_rate + 1e-12 else 0.0)


def check_robustness(trim: float, max_crash_rate: float) -> None:
    """Refuse a ``trim`` outside [0, 0.5) or a ``max_crash_rate`` outside [0, 1], naming it."""
    if not 0.0 <= trim < 0.5:
        raise ConfigError(f"trim={trim!r} must be in [0, 0.5) (the share of worst episodes left out; 0: the mean)")
    if not 0.0 <= max_crash_rate <= 1.0:
        raise ConfigError(f"max_crash_rate={max_crash_rate!r} must be in [0, 1] (1: crashes are not penalised)")


def trial(config: dict[str, Any], physics: str, model_name: str, load_model: Callable[[str, str], DynamicsModel],
          n_episodes: int, max_duration_s: float | None, rot_weight: float, budget: int, base: str,
          report: Callable[[dict[str, Any]], None], compile: bool = False, trim: float = 0.0,
          max_crash_rate: float = 1.0) -> dict[str, Any]:
    """One trial: fly the tuning set in chunks, ``report`` the running metrics after each; returns the last.

    ``compile``: MPPI's horizon step fused by torch.compile, as Table 1 flies it (its ms per step then compare).
    ``trim`` / ``max_crash_rate``: the objective's robustness (module docstring; defaults: the plain mean).
    """
    check_robustness(trim, max_crash_rate)
    import torch

    torch.set_num_threads(1)
    K, T = int(config["K"]), int(config["T"])
    if K * T > budget:
        out = {"objective": OVER_BUDGET, "pos_err": np.nan, "rot_err": np.nan, "crash_rate": np.nan,
               "ms_per_step": np.nan, "episodes": n_episodes, "over_budget": True}
        report(out)
        return out
    # our MPPI (warm start, coloured noise, rate cost, model-error estimate) with the searched K, T, σ, ESS
    cfg = replace(EXTENDED_MPPI, K=K, T=T, sigma=float(config["sigma"]), ess=float(config["ess"]))
    tasks = eval_tasks(n_episodes, TUNE_SEED, low_altitude=get_physics(physics).low_altitude)
    trajs = [t.trajectory() for t in tasks]
    model = load_model(physics, model_name)
    q = q_diagonal(config, base)
    frames, ms, done = [], [], 0
    out: dict[str, Any] = {}
    for n in _chunks(n_episodes):
        # the chunk's episodes keep their seeds (cfg.seed + global episode index)
        chunk_cfg = replace(cfg, seed=cfg.seed + done)
        res = evaluate(physics, "mppi", trajs[done:done + n], model=model, mppi_cfg=chunk_cfg, q=q,
                       progress=False, max_duration_s=max_duration_s, compile=compile)
        done += n
        frames.append(res.episodes)
        ms.append(float(res.episodes.ms_per_step.iloc[0]))
        pos_e = np.concatenate([f.pos_err.to_numpy() for f in frames])
        rot_e = np.concatenate([f.rot_err.to_numpy() for f in frames])
        crashed = np.concatenate([f.crashed.to_numpy() for f in frames])
        pos, rot, crash = float(pos_e.mean()), float(rot_e.mean()), float(crashed.mean())
        objective = trimmed_objective(pos_e + rot_weight * rot_e, crashed, trim, max_crash_rate)
        out = {"objective": objective, "pos_err": pos, "rot_err": rot, "crash_rate": crash,
               "ms_per_step": float(np.nanmedian(ms)), "episodes": done, "over_budget": False}
        report(out)
    return out


def _tune_trainable(config: dict[str, Any], **kw: Any) -> None:  # noqa: ANN401 - Tune's keyword parameters
    from ray import tune

    trial(config, report=tune.report, **kw)


def _provenance() -> dict[str, Any]:
    import optuna
    import ray
    import torch

    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                                cwd=Path(__file__).parent).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain"], capture_output=True, text=True,
                                    cwd=Path(__file__).parent).stdout.strip())
    except (OSError, subprocess.CalledProcessError):
        commit, dirty = "", None
    return {"created_utc": datetime.now(UTC).isoformat(timespec="seconds"), "git_commit": commit,
            "git_dirty": dirty, "python": platform.python_version(), "torch": torch.__version__,
            "ray": ray.__version__, "optuna": optuna.__version__, "host_cores": os.cpu_count()}


def tune_mppi(physics: str, model: str, load_model: Callable[[str, str], DynamicsModel] | None = None,
              n_trials: int = 16, n_episodes: int = 8, max_duration_s: float | None = None, rot_weight: float = 0.1,
              budget: int = 16384, base: str = "controlled", seed: int = 0,
              out_dir: str | Path | None = "experiments/recorded/searched",
              k_choices: tuple[int, ...] = K_CHOICES, t_range: tuple[int, int] = T_RANGE,
              num_cpus: int | None = None, address: str | None = None, models_dir: str = "models",
              data_dir: str = "data", compile: bool = True, trim: float = 0.0,
              max_crash_rate: float = 1.0, start_from: str | Path | None = None,
              sigma_range: tuple[float, float] = SIGMA_RANGE, ess_range: tuple[float, float] = ESS_RANGE,
              q_range: tuple[float, float] = Q_RANGE) -> dict[str, Any]:
    """Run the search; return (and write to ``out_dir``/<physics>-<model>.json unless None) the result.

    The first trial is the hand-tuned setting (:func:`hand_point`); ``start_from``, a previous result of this
    physics × model and base preset, adds its best setting as the second (a search of the same budget then
    keeps what an earlier one found when the fixed settings change; recorded as ``search.started_from``).

    ``k_choices``, ``t_range``, ``sigma_range``, ``ess_range``, ``q_range``: the search space (:func:`search_space`;
    a start point outside it is not flown).
    ``compile``: each trial's MPPI compiled as in Table 1 (default; False: eager, for quick checks).
    ``trim`` / ``max_crash_rate``: the objective's robustness (module docstring; defaults: the plain mean).

    ``load_model(physics, name)`` default: ``learning.checkpoints.get_model`` from ``models_dir`` /
    ``data_dir``. ``seed`` seeds Optuna's TPE sampler. Ray: a running cluster at ``address`` (or
    ``$RAY_ADDRESS``), else a local one with ``num_cpus`` CPUs started here and shut down at the end.
    Trials run concurrently, so which ones finish first can change what TPE proposes next: with more
    than one CPU the search is not bit-reproducible (each trial's metrics are).
    """
    import optuna
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler
    from ray.tune.search.optuna import OptunaSearch

    for what, v in (("n_trials", n_trials), ("n_episodes", n_episodes), ("budget", budget)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ConfigError(f"{what}={v!r} must be an integer ≥ 1")
    if not rot_weight >= 0:
        raise ConfigError(f"rot_weight={rot_weight!r} must be ≥ 0 (the weight of the rotation error)")
    if max_duration_s is not None and not max_duration_s > 0:
        raise ConfigError(f"max_duration_s={max_duration_s!r} must be > 0 or None (the whole trajectories)")
    check_robustness(trim, max_crash_rate)
    space = dict(k_choices=tuple(k_choices), t_range=tuple(t_range), sigma_range=tuple(sigma_range),
                 ess_range=tuple(ess_range), q_range=tuple(q_range))
    param_space = search_space(**space)  # ConfigError naming a bad range, before Ray starts
    get_physics(physics)  # ConfigError naming an unknown physics
    q_diagonal({f"q_{b}": 1.0 for b in BLOCKS}, base)
    previous = previous_point(start_from, physics, model, base) if start_from is not None else None
    if load_model is None:
        from functools import partial

        load_model = partial(_load, models_dir=str(Path(models_dir).resolve()), data_dir=str(Path(data_dir).resolve()))
    load_model(physics, model)  # fails here, naming the model, rather than in every trial
    import ray

    started = False
    if not ray.is_initialized():
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        addr = address or os.environ.get("RAY_ADDRESS") or "local"
        local = {"num_cpus": num_cpus} if addr == "local" and num_cpus else {}
        ray.init(address=addr, include_dashboard=False, **local)
        started = True
    storage = tempfile.mkdtemp(prefix="quadmppi-tune-")
    t0 = time.perf_counter()
    try:
        sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=min(8, max(1, n_trials // 2)))
        hand = hand_point()
        # the hand-tuned setting is the first trial: the reference the search must beat (or converge to); a
        # previous result's best the second (each only where it lies in the space)
        start = [p for p in (hand, previous) if p is not None and in_space(p, **space)]
        search = OptunaSearch(sampler=sampler, metric="objective", mode="min", points_to_evaluate=start or None)
        scheduler = ASHAScheduler(time_attr="episodes", max_t=n_episodes, grace_period=_chunks(n_episodes)[0],
                                  reduction_factor=2)
        trainable = tune.with_resources(
            tune.with_parameters(_tune_trainable, physics=physics, model_name=model, load_model=load_model,
                                 n_episodes=n_episodes, max_duration_s=max_duration_s, rot_weight=rot_weight,
                                 budget=budget, base=base, compile=compile, trim=trim,
                                 max_crash_rate=max_crash_rate), {"cpu": 1})
        tuner = tune.Tuner(trainable, param_space=param_space,
                           tune_config=tune.TuneConfig(search_alg=search, scheduler=scheduler, num_samples=n_trials,
                                                       metric="objective", mode="min"),
                           run_config=tune.RunConfig(storage_path=storage, name="mppi", verbose=0))
        grid = tuner.fit()
    finally:
        if started:
            ray.shutdown()
    wall = time.perf_counter() - t0
    trials = []
    for r in grid:
        m = r.metrics or {}
        trials.append({"config": {k: (v.item() if hasattr(v, "item") else v) for k, v in r.config.items()},
                       **{k: m.get(k) for k in ("objective", "pos_err", "rot_err", "crash_rate", "ms_per_step",
                                                "episodes", "over_budget")},
                       "stopped_early": bool(m.get("episodes", 0) < n_episodes), "error": str(r.error or ""),
                       "hand": bool(start) and _same(r.config, hand),
                       "previous": previous is not None and _same(r.config, previous)})
    shutil.rmtree(storage, ignore_errors=True)
    full = [t for t in trials if not t["stopped_early"] and not t["over_budget"] and not t["error"]
            and t["objective"] is not None]
    if not full:
        raise RuntimeError(f"no trial of {physics}-{model} flew all {n_episodes} episodes within the budget "
                           f"K·T ≤ {budget}; trials: {trials}")
    best = min(full, key=lambda t: t["objective"])
    c = best["config"]
    result = {
        "physics": physics, "model": model,
        "best": {"K": int(c["K"]), "T": int(c["T"]), "sigma": float(c["sigma"]), "ess": float(c["ess"]),
                 "q_scale": {b: float(c[f"q_{b}"]) for b in BLOCKS}, "q_diag": q_diagonal(c, base)},
        "fixed": fixed_settings(),
        "metrics": {k: best[k] for k in ("objective", "pos_err", "rot_err", "crash_rate", "ms_per_step")},
        "objective": (f"pos_err + {rot_weight} * rot_err (mean over episodes)" if trim == 0 else
                      f"pos_err + {rot_weight} * rot_err per episode, mean without the worst {trim:g} of the "
                      "episodes") + (f"; + {CRASH_PENALTY} if the crash rate > {max_crash_rate:g}"
                                     if max_crash_rate < 1 else ""),
        "search": {"n_trials": n_trials, "n_episodes": n_episodes, "max_duration_s": max_duration_s,
                   "task_set": f"eval_tasks(seed={TUNE_SEED})", "rot_weight": rot_weight, "budget_K_T": budget,
                   "base_preset": base, "trim": trim, "max_crash_rate": max_crash_rate,
                   "sampler": f"optuna TPESampler(seed={seed})",
                   "scheduler": "ASHA on episodes done", "threads_per_trial": 1, "compile": compile, "wall_s": wall,
                   "k_choices": list(k_choices), "t_range": list(t_range), "sigma_range": list(sigma_range),
                   "ess_range": list(ess_range), "q_range": list(q_range),
                   "started_from": None if start_from is None else str(start_from)},
        "provenance": _provenance(),
        "trials": trials,
    }
    if out_dir is not None:
        path = Path(out_dir) / f"{physics}-{model}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps(result, indent=1, default=float)
        atomic_write(path, lambda tmp: Path(tmp).write_text(text))
        result["path"] = str(path)
    return result


def _load(physics: str, name: str, models_dir: str, data_dir: str) -> DynamicsModel:
    from quadmppi.learning.checkpoints import get_model

    return get_model(physics, name, models_dir, data_dir, "cpu")


def _ints(name: str, text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError as e:
        raise ConfigError(f"{name}={text!r} must be comma-separated integers, e.g. 256,512") from e


def main(argv: list[str] | None = None) -> int:
    """Command line (``argv`` default: ``sys.argv[1:]``)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--physics", default="explicit")
    ap.add_argument("--model", default="analytical")
    ap.add_argument("--trials", type=int, default=16)
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=0.0, help="episode length cap (0, the default: whole episodes)")
    ap.add_argument("--rot-weight", type=float, default=0.1)
    ap.add_argument("--budget", type=int, default=16384, help="max K·T (sample-steps per control step)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--base", default="controlled", help="the Q preset whose blocks are scaled")
    ap.add_argument("--num-cpus", type=int, default=None)
    ap.add_argument("--address", default=None, help="a running Ray cluster (default $RAY_ADDRESS, else local)")
    ap.add_argument("--models-dir", default="models")
    ap.add_argument("--data-dir", default="data")
    ap.add_argument("--trim", type=float, default=0.0,
                    help="share of the worst episodes left out of the objective's mean (0, the default: the mean)")
    ap.add_argument("--max-crash-rate", type=float, default=1.0,
                    help=f"a trial crashing more often gets +{CRASH_PENALTY} (1, the default: no penalty)")
    ap.add_argument("--k-choices", default=",".join(map(str, K_CHOICES)), help="K values searched, comma-separated")
    ap.add_argument("--t-range", type=int, nargs=2, default=T_RANGE, metavar=("LO", "HI"),
                    help="T searched (inclusive)")
    ap.add_argument("--sigma-range", type=float, nargs=2, default=SIGMA_RANGE, metavar=("LO", "HI"),
                    help="σ searched (a fraction of hover RPM, log-uniform)")
    ap.add_argument("--ess-range", type=float, nargs=2, default=ESS_RANGE, metavar=("LO", "HI"))
    ap.add_argument("--q-range", type=float, nargs=2, default=Q_RANGE, metavar=("LO", "HI"),
                    help="the factor on each of Q's four blocks (log-uniform)")
    ap.add_argument("--no-compile", action="store_true", help="fly the trials eagerly (default: compiled, as Table 1)")
    ap.add_argument("--start-from", default=None,
                    help="a previous search result of this physics × model × base: its best is the second trial")
    ap.add_argument("--out-dir", default="experiments/recorded/searched",
                    help="where <physics>-<model>.json goes (notebook 03 flies those in experiments/recorded/searched)")
    a = ap.parse_args(argv)
    r = tune_mppi(a.physics, a.model, n_trials=a.trials, n_episodes=a.episodes,
                  max_duration_s=a.seconds or None, rot_weight=a.rot_weight, budget=a.budget, seed=a.seed, base=a.base,
                  out_dir=a.out_dir, num_cpus=a.num_cpus, address=a.address, models_dir=a.models_dir,
                  data_dir=a.data_dir, compile=not a.no_compile, trim=a.trim, max_crash_rate=a.max_crash_rate,
                  start_from=a.start_from, k_choices=_ints("k_choices", a.k_choices), t_range=tuple(a.t_range),
                  sigma_range=tuple(a.sigma_range), ess_range=tuple(a.ess_range), q_range=tuple(a.q_range))
    print(json.dumps({k: r[k] for k in ("physics", "model", "best", "metrics")}, indent=1))
    print(f"written to {r.get('path')}")
    return 0
