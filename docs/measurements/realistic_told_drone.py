"""Issue 13: is not knowing its drone what keeps the twelve-motion network 2.9× the per-drone oracle? (session 19).

A diagnostic upper bound, not a deployable model: the twelve-motion network's recipe (4 commands + 12 motions,
noise-trained, `TrainConfig.default`, seed 0, session 16's `realistic-random` dataset) with the drone's **true**
draws as eight more inputs — τ_m, latency, mass, Ixx = Iyy and Izz, kf factors, steady wind x, y (what
`Simulator.draws` records) — carried constant in its state. Trained on the dataset's drones (episode e, drone i draws
from `[0, e, 0, i]`, recomputed here from the family, checked against a simulator), flown with each evaluation
drone's own draws. If this "told" network stays far from the oracle, estimating the drone online cannot close the
gap either; if it comes close, an estimator is the next step. No setting is chosen: it flies `OURS` on the
evaluation set (seed 12345, 100 episodes) on the default drones (sim seed 0: paired with the per-drone oracle and
the twelve-motion network of sessions 16–17) and on drones no dataset drew (sim seed 1: paired with session 18's
rows). The model class lives here (a subclass of `MLPResidual`, trained by `train_model(model=...)`; the training
rows get their drone's context by wrapping `learning.training._states`), its weights in the work folder only.
Run: `.venv/bin/python docs/measurements/realistic_told_drone.py [work_dir]` (output in realistic_told_drone.txt).
"""
import copy
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

import quadmppi.evaluation.runner as R
import quadmppi.learning.training as training
from quadmppi.control.quad import OURS
from quadmppi.core.io import atomic_write
from quadmppi.core.params import cf2x
from quadmppi.core.threads import configure_threads
from quadmppi.data.dataset import load_dataset
from quadmppi.evaluation.stats import paired_from_episodes
from quadmppi.learning.prediction import prediction_error
from quadmppi.models.learned import MLPConfig, MLPResidual
from quadmppi.sim import get_physics, make_sim
from quadmppi.sim.effects import DroneStreams, describe

PH, NAME, N = "realistic-random", "told", 100
CONTEXT = ("tau_m_s", "latency_substeps", "mass_factor", "ixx_factor", "izz_factor", "kf_factor", "wind_x", "wind_y")
HERE = Path(__file__).parent
t0 = time.perf_counter()


def log(msg: str) -> None:
    """Print msg after the seconds since the start."""
    print(f"[{time.perf_counter() - t0:5.0f} s] {msg}", flush=True)


def drone_context(seed: int, episode: int, ids: list[int]) -> np.ndarray:
    """The CONTEXT values (len(ids), 8) of drones ``ids`` of ``episode`` under simulator seed ``seed``."""
    drones = get_physics(PH).effects.draw(DroneStreams((seed, episode, 0), ids), len(ids), cf2x())
    return np.array([[describe(e)[c] for c in CONTEXT] for e in drones], dtype=np.float32)


class ToldResidual(MLPResidual):
    """mlp-residual whose state ends with the drone's CONTEXT values (constant; the network sees them /MAX_RPM).

    ``MLPResidual.features`` and ``step_soa`` scale the state's tail after the motions so. ``start_context`` (E, 8):
    the values a flight's drones start with (``initial_extra``); the training rows get
    theirs from the dataset's drones (``told_states``).
    """

    C = len(CONTEXT)

    def __init__(self, cfg: MLPConfig, params: object = None) -> None:
        super().__init__(cfg, params)
        self.extra_dim += self.C
        self.start_context: torch.Tensor | None = None

    @property
    def n_in(self) -> int:
        """The twelve-motion network's inputs and the eight context values."""
        return super().n_in + self.C

    def initial_extra(self, x: torch.Tensor) -> torch.Tensor:
        """A hover start, the context the flight's drones were given (zeros when none: the training's rows)."""
        out = super().initial_extra(x)
        out[..., -self.C:] = 0.0 if self.start_context is None else self.start_context.to(out)
        return out

    def held_extra(self, extra: list[torch.Tensor], u: list[torch.Tensor]) -> list[torch.Tensor]:
        """MLPResidual's, the context kept."""
        return super().held_extra(extra, u) + list(extra[-self.C:])

    def _next_extra(self, now: list[torch.Tensor], extra: list[torch.Tensor], u: list[torch.Tensor],
                    feats: list[torch.Tensor] | None = None) -> list[torch.Tensor]:
        """MLPResidual's, the context kept."""
        return super()._next_extra(now, extra, u, feats) + list(extra[-self.C:])


def context_table(ds: object) -> dict[tuple[int, int], np.ndarray]:
    """The CONTEXT values of every (episode, drone) of a `realistic-random` dataset (drawn from its seed)."""
    cfg = ds.meta["config"]
    return {(e, i): row for e in range(cfg["n_episodes"])
            for i, row in enumerate(drone_context(cfg["seed"], e, list(range(cfg["n_drones"]))))}


def check_context() -> None:
    """drone_context equals a simulator's own draws (seeds 0 and 1, episode 0, three drones)."""
    for seed in (0, 1):
        sim = make_sim(PH, 3, seed=seed)
        try:
            got = np.array([[describe(fx)[c] for c in CONTEXT] for fx in sim.drone_effects], dtype=np.float32)
        finally:
            sim.close()
        assert np.array_equal(got, drone_context(seed, 0, [0, 1, 2])), (got, drone_context(seed, 0, [0, 1, 2]))


def give_contexts(table: dict[tuple[int, int], np.ndarray]) -> None:
    """Wrap ``learning.training._states`` so that a ToldResidual's rows carry their drone's true context."""
    orig = training._states

    def told_states(df: pd.DataFrame, model: object) -> torch.Tensor:
        x = orig(df, model)
        if type(model) is ToldResidual:
            keys = zip(df["episode"].to_numpy().tolist(), df["drone"].to_numpy().tolist(), strict=True)
            x[:, -model.C:] = torch.from_numpy(np.stack([table[k] for k in keys]))
        return x

    training._states = told_states


def train_with(make: object, ds: object, cfg: MLPConfig) -> torch.nn.Module:
    """``learning.training.train_model`` of mlp-residual's recipe (noise-trained) on the model ``make(cfg, None)``.

    Built after ``torch.manual_seed(seed)``, as ``train_model`` builds its own.
    """
    tcfg = dataclasses.replace(training.TrainConfig.default("mlp-residual"), input_noise=True)
    torch.manual_seed(tcfg.seed)
    net, hist = training.train_model("mlp-residual", ds, tcfg, cfg, progress=False, model=make(cfg, None))
    log(f"trained ({len(hist)} epochs/blocks; {tcfg})")
    return net


def flights(net: torch.nn.Module, name: str, n: int, seed: int, sim_seed: int, path: Path,
            context: bool = True, executor: str = "processes") -> pd.DataFrame:
    """``net``'s rows (as ``name``) on n tasks of ``seed``, drones of ``sim_seed``; cached in ``path``.

    With ``context`` each drone is told its draws (``start_context``).
    """
    if path.exists():
        return pd.read_parquet(path)
    ctx = torch.from_numpy(drone_context(sim_seed, 0, list(range(n))))

    def get(ph: str, _name: str) -> torch.nn.Module:
        m = copy.deepcopy(net)
        if context:
            m.start_context = ctx
        return m

    eps, _ = R.run_table([R.Setup(PH, name, "mppi", "controlled")], get, n, OURS, seed=seed, compile=True,
                         progress=False, executor=executor, sim_seed=sim_seed)
    atomic_write(path, eps.to_parquet)
    return eps


def fly_many(jobs: list[tuple]) -> list[pd.DataFrame]:
    """:func:`flights` of each job (its arguments), those not cached side by side, one worker each."""
    from quadmppi.core.executor import ProcessExecutor

    todo = [j for j in jobs if not Path(j[5]).exists()]
    if todo:
        ProcessExecutor().map(lambda j: flights(*j, executor="serial") is None, todo, [f"{j[1]} {j[4]}" for j in todo])
    return [flights(*j) for j in jobs]


def ratio(eps: pd.DataFrame, a: str, b: str, metric: str = "pos_err") -> str:
    """The ratio of means b / a and its 95 % paired bootstrap interval."""
    r = paired_from_episodes(eps, PH, a, b, metric=metric, n_boot=5000)
    return f"{r.mean_b / r.mean_a:.3f} [{1 - r.rel_ci[1]:.3f}, {1 - r.rel_ci[0]:.3f}]"


def report(name: str, new: pd.DataFrame, seed: int, work: Path) -> None:
    """Print ``name``'s rows on the evaluation set beside the peers flown on the same drones, paired."""
    cols = ["model", "pos_err_mean", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_mean", "crash_rate", "tilt_max"]
    if seed == 0:
        peers = pd.concat([pd.read_parquet(work / f) for f in ("realistic_motions12_episodes.parquet",
                                                              "realistic_random_oracle_episodes.parquet",
                                                              "realistic_rows16_episodes.parquet")])
    else:
        peers = pd.read_csv(HERE / "realistic_unseen_drones_episodes.csv")
    eps = pd.concat([peers[peers.physics == PH], new], ignore_index=True)  # a peer's missing columns: NaN
    log(f"sim seed {seed}:\n" + R.summarize(eps)[cols].round(4).to_string())
    print("crashed episodes:", {m: g.episode[g.crashed].tolist() for m, g in eps.groupby("model")})
    for a in ("motions12", "told", "oracle", "analytical", "none"):
        if a in set(eps.model) and a != name:
            print(f"{name} / {a}: pos {ratio(eps, a, name)}  rot {ratio(eps, a, name, 'rot_err')}")


def main() -> None:
    """Train (or load) the told network and fly it on both drone sets."""
    work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic16")
    configure_threads()
    torch.set_flush_denormal(True)
    ds = load_dataset(work / "data" / f"{PH}.parquet")
    check_context()
    give_contexts(context_table(ds))
    log("context of the dataset's drones recomputed (matches the simulator's draws)")
    cfg = MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=12)
    ck = work / "models" / f"{PH}-{NAME}.pt"
    net = ToldResidual(cfg)
    if ck.exists():
        net.load_state_dict(torch.load(ck))
    else:
        net = train_with(ToldResidual, ds, cfg)
        atomic_write(ck, lambda tmp: torch.save(net.state_dict(), tmp))
    net.eval()
    pe = prediction_error(net, ds.split("test"))
    log(f"{NAME}: prediction pos err (m) {pe.set_index('horizon_s').pos_err_m.round(4).to_dict()} (motions12: "
        "{0.1: 0.0012, 0.25: 0.0072, 0.5: 0.0396, 1.0: 0.3205})")
    runs = fly_many([(net, NAME, N, R.EVAL_SEED, seed, work / f"realistic_told_drone_seed{seed}.parquet")
                     for seed in (0, 1)])
    for seed, told in zip((0, 1), runs, strict=True):
        report(NAME, told, seed, work)
        rows = told.assign(sim_seed=seed)
        atomic_write(HERE / f"realistic_told_drone_seed{seed}_episodes.csv",
                     lambda tmp, rows=rows: rows.to_csv(tmp, index=False))
    log("done")


if __name__ == "__main__":
    main()
