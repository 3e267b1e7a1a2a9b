"""Issue 13: the drone estimated from its own flight instead of told (session 19; after realistic_told_drone.py).

Told its drone's true draws, the twelve-motion network flies `realistic-random` at 1.42× the per-drone oracle with no
crash (`realistic_told_drone.py`), against 2.87× untold: identification is what the untold network lacks. Here a
deployable version estimates the draws online (the shape of Kumar et al. 2021's adaptation module, with an explicit
estimate and a Bayesian fusion instead of a learned latent):

1. φ, a 64 × 64 tanh network, maps the twelve-motion network's inputs of one step (noisy, as the controller sees
   them) to a Gaussian over the eight draws (mean and variance per draw), trained by negative log-likelihood on the
   dataset's training rows against their drones' true draws;
2. the state carries an information filter of φ's outputs: precision P ← λP + 1/σ², estimate ĉ ← ĉ + (μ − ĉ)/(σ²P),
   λ = exp(−Δt / 2 s) (forgetting), from the family's prior (mean and variance of the dataset's drones) at a start;
3. the twelve-motion recipe with ĉ and log P as 16 more inputs, trained on the states this recursion gives along
   the logged flights (so it learns how far to trust the estimate).

The recursion is part of the model's step (``MLPResidual._next_extra``), so the logged states and MPPI's carried
state are built alike, and MPPI's rollouts carry it too. Chosen against the twelve-motion network on 32 tasks of
seed 777 on drones of simulator seed 2 (neither the dataset's nor the evaluation's), rule fixed before: fewer
crashes, then lower mean position error; only if it wins it flies the evaluation set (seed 12345, 100, `OURS`) on
the default drones (paired with the oracle, the twelve-motion and the told networks) and on sim seed 1 (session 18's
unseen drones). Run: `.venv/bin/python docs/measurements/realistic_estimated_drone.py [work_dir]` (output in
realistic_estimated_drone.txt).
"""
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).parent))
import realistic_told_drone as told  # noqa: E402  (the told network's pieces)

import quadmppi.evaluation.runner as R  # noqa: E402
import quadmppi.learning.training as training  # noqa: E402
from quadmppi.core.io import atomic_write  # noqa: E402
from quadmppi.core.params import DT_CTRL  # noqa: E402
from quadmppi.core.threads import configure_threads  # noqa: E402
from quadmppi.data.dataset import load_dataset  # noqa: E402
from quadmppi.learning.checkpoints import load_model  # noqa: E402
from quadmppi.learning.prediction import prediction_error  # noqa: E402
from quadmppi.models.learned import Affine, MLPConfig, MLPResidual  # noqa: E402

PH, NAME, C = told.PH, "estimated", len(told.CONTEXT)
FORGET_S = 2.0
"""Forgetting time of the information filter (s)."""
PHI_EPOCHS = 40
"""φ's epochs (Adam, cosine learning rate from 1e-3; the best validation epoch kept)."""
SELECT_SEED, SELECT_SIM_SEED, SELECT_N = 777, 2, 32
HERE = Path(__file__).parent
log = told.log
CFG = MLPConfig(kind="mlp-residual", batch_norm=False, history=4, state_history=12)


class Estimator(nn.Module):
    """φ: a step's network inputs (…, n) → mean (…, 8) and variance (…, 8) of the drone's draws (their units)."""

    def __init__(self, n_in: int) -> None:
        super().__init__()
        self.in_norm, self.out_norm = Affine(n_in), Affine(C)
        self.net = nn.Sequential(nn.Linear(n_in, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, 2 * C))

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(μ, σ²) in the draws' units."""
        out = self.net(self.in_norm(z))
        s = self.out_norm.scale
        return self.out_norm.inverse(out[..., :C]), torch.exp(out[..., C:].clamp(-12.0, 6.0)) * s * s


class EstimatingResidual(told.ToldResidual):
    """The twelve-motion network with the filtered estimate ĉ (8) and log P (8) of its drone's draws in its state."""

    C = 2 * C

    def __init__(self, cfg: MLPConfig, params: object = None, phi: Estimator | None = None,
                 prior: tuple[torch.Tensor, torch.Tensor] | None = None) -> None:
        super().__init__(cfg, params)
        self.phi = (phi or Estimator(MLPResidual(cfg).n_in)).requires_grad_(False)
        mean, var = prior if prior is not None else (torch.zeros(C), torch.ones(C))
        self.register_buffer("prior_mean", mean.float().clone())
        self.register_buffer("prior_logp", -torch.log(var.float()))
        self.lam = math.exp(-DT_CTRL / FORGET_S)
        self.n_base = MLPResidual.n_in.fget(self)
        self._feats: list[torch.Tensor] | None = None

    def initial_extra(self, x: torch.Tensor) -> torch.Tensor:
        """A hover start, the estimate at the family's prior."""
        out = MLPResidual.initial_extra(self, x)
        out[..., -self.C:-C] = self.prior_mean.to(out)
        out[..., -C:] = self.prior_logp.to(out)
        return out

    def integrate(self, x: torch.Tensor, rpm: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
        """MLPResidual's, the step's inputs kept for the estimate's update (the tensor path)."""
        self._feats = list(MLPResidual.features(self, x, rpm).unbind(-1))
        try:
            return super().integrate(x, rpm, out)
        finally:
            self._feats = None

    def _next_extra(self, now: list[torch.Tensor], extra: list[torch.Tensor], u: list[torch.Tensor],
                    feats: list[torch.Tensor] | None = None) -> list[torch.Tensor]:
        """MLPResidual's, then the information filter's step with φ of this step's inputs."""
        base = MLPResidual._next_extra(self, now, extra[:-self.C], u)
        f = (feats if feats is not None else self._feats)[:self.n_base]
        mu, var = self.phi(torch.stack(f, -1))
        c_hat, logp = torch.stack(extra[-self.C:-C], -1), torch.stack(extra[-C:], -1)
        p = self.lam * torch.exp(logp) + 1.0 / var
        c_new = c_hat + (mu - c_hat) / (var * p)
        return base + list(c_new.unbind(-1)) + list(torch.log(p).unbind(-1))


def train_phi(ds: object, table: dict, path: Path) -> Estimator:
    """φ by Gaussian negative log-likelihood on the training rows (noisy inputs), the best validation epoch kept."""
    model = MLPResidual(CFG)
    phi = Estimator(model.n_in)
    if path.exists():
        phi.load_state_dict(torch.load(path))
        return phi.eval()
    noise = training.estimate_noise(ds)
    gen = torch.Generator().manual_seed(0)

    def rows(split: str) -> tuple[torch.Tensor, torch.Tensor]:
        df = ds.split(split).sort_values(["episode", "drone", "t"], kind="stable")
        x = model.observed(training._states(df, model), noise, gen)
        u = torch.from_numpy(df[training.RPM_COLS].to_numpy(np.float32, copy=True))
        keys = zip(df["episode"].to_numpy().tolist(), df["drone"].to_numpy().tolist(), strict=True)
        with torch.no_grad():
            return model.features(x, u), torch.from_numpy(np.stack([table[k] for k in keys]))

    (z, y), (vz, vy) = rows("train"), rows("val")
    phi.in_norm.fit(z, "standard")
    phi.out_norm.fit(y, "standard")
    torch.manual_seed(0)
    opt = torch.optim.Adam(phi.net.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, PHI_EPOCHS)

    def nll(zb: torch.Tensor, yb: torch.Tensor) -> torch.Tensor:
        out = phi.net(phi.in_norm(zb))
        t = phi.out_norm(yb)
        lv = out[:, C:].clamp(-12.0, 6.0)
        return 0.5 * (lv + (t - out[:, :C]) ** 2 * torch.exp(-lv)).mean()

    best, best_state = math.inf, None
    for epoch in range(PHI_EPOCHS):
        perm = torch.randperm(len(z), generator=gen)
        for i in range(0, len(z) - 4095, 4096):
            b = perm[i:i + 4096]
            loss = nll(z[b], y[b])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        sched.step()
        with torch.no_grad():
            val = nll(vz, vy).item()
        if epoch % 5 == 4 or epoch == PHI_EPOCHS - 1:
            log(f"phi epoch {epoch}: validation NLL {val:.4f} (the prior alone: 0.5)")
        if val < best:
            best, best_state = val, {k: v.clone() for k, v in phi.state_dict().items()}
    phi.load_state_dict(best_state)
    atomic_write(path, lambda tmp: torch.save(phi.state_dict(), tmp))
    return phi.eval()


def estimate_quality(net: EstimatingResidual, ds: object, table: dict) -> None:
    """RMSE of the filtered estimate on the test episodes (t ≥ 1 s) per draw, against the prior's (its std)."""
    df = ds.split("test").sort_values(["episode", "drone", "t"], kind="stable")
    x = training._states(df, net)
    truth = np.stack([table[k] for k in zip(df["episode"].tolist(), df["drone"].tolist(), strict=True)])
    late = df["t"].to_numpy() >= 1.0
    err = x[:, -2 * C:-C].numpy()[late] - truth[late]
    prior = truth[late] - net.prior_mean.numpy()
    rmse = np.sqrt((err ** 2).mean(0))
    base = np.sqrt((prior ** 2).mean(0))
    log("estimate RMSE at t >= 1 s on the test episodes (prior's in brackets): " + ", ".join(
        f"{c} {a:.3g} ({b:.3g})" for c, a, b in zip(told.CONTEXT, rmse, base, strict=True)))


def main() -> None:
    """φ, the estimating network, the selection and (if it wins) the evaluation."""
    work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/realistic16")
    configure_threads()
    torch.set_flush_denormal(True)
    ds = load_dataset(work / "data" / f"{PH}.parquet")
    table = told.context_table(ds)
    phi = train_phi(ds, table, work / "models" / f"{PH}-{NAME}-phi.pt")
    truth = torch.from_numpy(np.stack(list(table.values())))
    prior = (truth.mean(0), truth.var(0))
    log(f"phi ready; prior mean {prior[0].numpy().round(3)}, variance {prior[1].numpy().round(4)}")

    def make(c: MLPConfig, params: object = None) -> EstimatingResidual:
        return EstimatingResidual(c, params, phi=phi, prior=prior)

    ck = work / "models" / f"{PH}-{NAME}.pt"
    net = make(CFG)
    if ck.exists():
        net.load_state_dict(torch.load(ck))
    else:
        net = told.train_with(make, ds, CFG)
        atomic_write(ck, lambda tmp: torch.save(net.state_dict(), tmp))
    net.eval()
    estimate_quality(net, ds, table)
    pe = prediction_error(net, ds.split("test"))
    log(f"{NAME}: prediction pos err (m) {pe.set_index('horizon_s').pos_err_m.round(4).to_dict()} (motions12: "
        "{0.1: 0.0012, 0.25: 0.0072, 0.5: 0.0396, 1.0: 0.3205}; told: {0.1: 0.0005, 0.25: 0.003, 0.5: 0.0208})")

    m12 = load_model(work / "models" / f"{PH}-motions12.pt", ds.hash)
    sel = pd.concat(told.fly_many([
        (m, name, SELECT_N, SELECT_SEED, SELECT_SIM_SEED, work / f"realistic_estimated_select_{name}.parquet", False)
        for m, name in ((m12, "motions12"), (net, NAME))]), ignore_index=True)
    s = sel.groupby("model")[["pos_err", "rot_err", "crashed"]].mean()
    log(f"selection ({SELECT_N} tasks of seed {SELECT_SEED}, drones of sim seed {SELECT_SIM_SEED}):\n"
        + s.round(4).to_string())
    atomic_write(HERE / "realistic_estimated_drone_select.csv", lambda tmp: sel.to_csv(tmp, index=False))
    wins = (s.crashed[NAME], s.pos_err[NAME]) < (s.crashed["motions12"], s.pos_err["motions12"])
    if not wins:
        log(f"{NAME} does not win the selection: the evaluation set is not flown")
        return
    out = told.fly_many([(net, NAME, told.N, R.EVAL_SEED, seed, work / f"realistic_estimated_drone_seed{seed}.parquet",
                          False) for seed in (0, 1)])
    for seed, new in zip((0, 1), out, strict=True):
        told_rows = pd.read_parquet(work / f"realistic_told_drone_seed{seed}.parquet")
        told.report(NAME, pd.concat([new, told_rows], ignore_index=True), seed, work)
    out = [new.assign(sim_seed=seed) for seed, new in zip((0, 1), out, strict=True)]
    atomic_write(HERE / "realistic_estimated_drone_episodes.csv", lambda tmp: pd.concat(out).to_csv(tmp, index=False))
    log("done")


if __name__ == "__main__":
    main()
