"""Helpers shared by the realistic-random experiments that teach a network its drone.

The told network (`ToldResidual`: the drone's true draws as inputs), the flights of a network on the evaluation or
selection tasks (cached as parquet in a work folder), their pairing, and the estimating networks' recipe
(`ESTIMATE_CFG`, `IDENTIFIED_CFG`, `ESTIMATE_TCFG`, `train_or_load`, `estimate_quality`). Used by
`experiments.realistic_told_drone`, `experiments.realistic_estimated_drone` and
`experiments.realistic_identified_base`.
"""

import copy
import dataclasses
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

import quadmppi.evaluation.runner as R
import quadmppi.learning.training as training
from quadmppi.control.quad import EXTENDED_MPPI
from quadmppi.core.io import atomic_write
from quadmppi.core.params import cf2x
from quadmppi.evaluation.stats import paired_from_episodes
from quadmppi.learning.checkpoints import load_model, save_model
from quadmppi.models.estimate import DRAWS
from quadmppi.models.learned import MLPConfig, MLPResidual
from quadmppi.sim import get_physics, make_sim
from quadmppi.sim.effects import DroneStreams, describe

PH, NAME, N = "realistic-random", "told", 100
CONTEXT = ("tau_m_s", "latency_substeps", "mass_factor", "ixx_factor", "izz_factor", "kf_factor", "wind_x", "wind_y")
EXPERIMENTS = Path(__file__).parent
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
        out[..., -self.C :] = 0.0 if self.start_context is None else self.start_context.to(out)
        return out

    def held_extra(self, extra: list[torch.Tensor], u: list[torch.Tensor]) -> list[torch.Tensor]:
        """MLPResidual's, the context kept."""
        return super().held_extra(extra, u) + list(extra[-self.C :])

    def _next_extra(
        self,
        now: list[torch.Tensor],
        extra: list[torch.Tensor],
        u: list[torch.Tensor],
        feats: list[torch.Tensor] | None = None,
    ) -> list[torch.Tensor]:
        """MLPResidual's, the context kept."""
        return super()._next_extra(now, extra, u, feats) + list(extra[-self.C :])


def context_table(ds: object) -> dict[tuple[int, int], np.ndarray]:
    """The CONTEXT values of every (episode, drone) of a `realistic-random` dataset (drawn from its seed)."""
    cfg = ds.meta["config"]
    return {
        (e, i): row
        for e in range(cfg["n_episodes"])
        for i, row in enumerate(drone_context(cfg["seed"], e, list(range(cfg["n_drones"]))))
    }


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
            x[:, -model.C :] = torch.from_numpy(np.stack([table[k] for k in keys]))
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


def flights(
    net: torch.nn.Module,
    name: str,
    n: int,
    seed: int,
    sim_seed: int,
    path: Path,
    context: bool = True,
    executor: str = "processes",
) -> pd.DataFrame:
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

    eps, _ = R.run_table(
        [R.Setup(PH, name, "mppi", "controlled")],
        get,
        n,
        EXTENDED_MPPI,
        seed=seed,
        compile=True,
        progress=False,
        executor=executor,
        sim_seed=sim_seed,
    )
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
        peers = pd.concat(
            [
                pd.read_parquet(work / f)
                for f in (
                    "realistic_motions12_episodes.parquet",
                    "realistic_random_oracle_episodes.parquet",
                    "realistic_rows_episodes.parquet",
                )
            ]
        )
    else:
        peers = pd.read_csv(EXPERIMENTS / "realistic_unseen_drones" / "realistic_unseen_drones_episodes.csv")
    eps = pd.concat([peers[peers.physics == PH], new], ignore_index=True)  # a peer's missing columns: NaN
    log(f"sim seed {seed}:\n" + R.summarize(eps)[cols].round(4).to_string())
    print("crashed episodes:", {m: g.episode[g.crashed].tolist() for m, g in eps.groupby("model")})
    for a in ("motions12", "told", "oracle", "analytical", "none"):
        if a in set(eps.model) and a != name:
            print(f"{name} / {a}: pos {ratio(eps, a, name)}  rot {ratio(eps, a, name, 'rot_err')}")


ESTIMATE_CFG = MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=12, estimate_drone=True)
ESTIMATE_TCFG = dataclasses.replace(training.TrainConfig.default("mlp-residual"), input_noise=True)
SELECT_SEED, SELECT_SIM_SEED, SELECT_N = 777, 2, 32
"""The selection draw of the estimating networks: 32 tasks of seed 777 on the drones of sim seed 2."""
IDENTIFIED_CFG = dataclasses.replace(ESTIMATE_CFG, estimated_base=True)
"""The estimating network over the estimated drone's physics (the identified base)."""


def estimate_quality(net: torch.nn.Module, ds: object) -> None:
    """RMSE of the estimate on the test episodes at t ≥ 1 s per draw (clean and measured logs), and the prior's."""
    df = ds.split("test").sort_values(["episode", "drone", "t"], kind="stable")
    draws = ds.drone_draws().set_index(["episode", "drone"])[list(DRAWS)]
    truth = draws.loc[pd.MultiIndex.from_arrays([df.episode.to_numpy(), df.drone.to_numpy()])].to_numpy()
    late = df["t"].to_numpy() >= 1.0
    c = len(DRAWS)
    prior = np.sqrt(((truth[late] - net.phi.prior_mean.numpy()) ** 2).mean(0))
    for name, measured in (
        ("clean", None),
        ("measured", training.noisy_measurement(net, training.estimate_noise(ds), 99)),
    ):
        x = training._states(df, net, measured)
        rmse = np.sqrt(((x[:, -2 * c : -c].numpy()[late] - truth[late]) ** 2).mean(0))
        log(
            f"estimate RMSE at t >= 1 s, test episodes, {name} logs (prior's): "
            + ", ".join(f"{d} {a:.3g} ({b:.3g})" for d, a, b in zip(DRAWS, rmse, prior, strict=True))
        )


def train_or_load(ck: Path, ds: object, cfg: MLPConfig) -> tuple[torch.nn.Module, pd.DataFrame | None]:
    """The network of checkpoint ``ck`` (history None), or trained by ``ESTIMATE_TCFG`` with ``cfg`` and saved there."""
    if ck.exists():
        return load_model(ck, ds.hash).eval(), None
    torch.manual_seed(ESTIMATE_TCFG.seed)
    net, hist = training.train_model("mlp-residual", ds, ESTIMATE_TCFG, cfg, progress=False)
    save_model(ck, net, ds, ESTIMATE_TCFG, hist)
    return net.eval(), hist
