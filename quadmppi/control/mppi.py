"""Information-theoretic MPPI (Williams et al. 2017), batched over E episodes × K samples."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from quadmppi.control.cost import CRASH_COST, quadratic_cost, resolve_q, soa_cost, soa_crashed, soa_error
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import QuadParams, cf2x
from quadmppi.models.base import DynamicsModel


@dataclass(frozen=True)
class MPPIConfig:
    """MPPI settings; the paper's symbols K, T, λ, Q."""

    K: int = 512
    """Sampled control sequences per episode and step."""
    T: int = 16
    """Horizon in 48 Hz steps (16 = 0.33 s; chosen by the tuning runs of notebook 03)."""
    lam: float = 1.0
    """Temperature λ of the weights softmax(−S/λ) (cost units); with ``ess`` set it is adapted per
    step and λ·1e-6 is only its lower bound."""
    ess: float | None = 20.0
    """Target effective sample size 1/Σw²: λ is found by bisection each step (None: fixed λ)."""
    sigma: float | tuple[float, float, float, float] = 0.05
    """Noise std per motor as a fraction of HOVER_RPM (scalar or one per motor)."""
    q: str | tuple[float, ...] = "controlled"
    """Q preset name ('controlled', 'aggressive', 'tuned') or a 12-vector diagonal."""
    crash_cost: float = CRASH_COST
    terminal_weight: float = 1.0
    """Weight of the terminal cost φ(x_T) = q(x_T) (the paper: the running cost again)."""
    smoothing: float = 0.0
    """Exponential smoothing of the nominal update along the horizon, in [0, 1) (0: none)."""
    include_nominal: bool = True
    """Sample 0 of every episode is the unperturbed nominal sequence."""
    seed: int = 0
    """Base seed; episode e draws its noise from seed + e."""

    def __post_init__(self) -> None:
        for name in ("K", "T"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"{name}={v!r} must be an integer ≥ 1")
        if not (isinstance(self.lam, int | float) and math.isfinite(self.lam) and self.lam > 0):
            raise ConfigError(f"lam={self.lam!r} (λ) must be a finite number > 0")
        if self.ess is not None and not (1.0 <= self.ess <= self.K):
            raise ConfigError(f"ess={self.ess!r} must be None or in [1, K={self.K}]")
        sig = np.broadcast_to(np.asarray(self.sigma, dtype=float), (4,))
        if not (np.isfinite(sig).all() and (sig >= 0).all()):
            raise ConfigError(f"sigma={self.sigma!r} must be ≥ 0 (fraction of HOVER_RPM), scalar or 4 values")
        if not 0.0 <= self.smoothing < 1.0:
            raise ConfigError(f"smoothing={self.smoothing} must be in [0, 1)")
        if self.crash_cost < 0 or self.terminal_weight < 0:
            raise ConfigError("crash_cost and terminal_weight must be ≥ 0")
        resolve_q(self.q if isinstance(self.q, str) else list(self.q))


def ess_temperature(costs: torch.Tensor, target: float, iters: int = 30) -> torch.Tensor:
    """λ (E,) per row of costs (E, K) (already shifted so each row's min is 0) giving 1/Σw² ≈ target.

    ESS grows monotonically with λ, so bisection in log λ converges; rows whose costs are all equal
    get any λ (uniform weights)."""
    spread = costs.amax(-1).clamp(min=1e-12)
    lo, hi = torch.log(spread * 1e-12), torch.log(spread * 1e3)
    for _ in range(iters):
        mid = (lo + hi) / 2
        w = torch.softmax(-costs / torch.exp(mid)[:, None], -1)
        ess = 1.0 / (w * w).sum(-1)
        too_small = ess < target
        lo = torch.where(too_small, mid, lo)
        hi = torch.where(too_small, hi, mid)
    return torch.exp((lo + hi) / 2)


class MPPI:
    """MPPI over any dynamics model, for E independent episodes at once.

    ``command(x, ref)`` takes states (E, 13) and the desired 12-vectors of the next T steps
    (E, T, 12) and returns the RPM (E, 4) to apply now; it then shifts the nominal sequence one
    step, appending HOVER_RPM.

    The rollout keeps the state as 13 tensors of shape (E, K) (structure of arrays) and the noise
    time-major (T, 4, E, K), so every operation is a contiguous vector op over all samples of all
    episodes; with ``compile=True`` each run of ``chunk`` horizon steps (model + cost) is fused by
    ``torch.compile`` (static shapes until ``keep`` changes E, then once more with a symbolic E;
    cached on disk by PyTorch); a longer chunk spreads the per-call overhead over more steps but
    compiles proportionally longer.
    """

    def __init__(
        self,
        model: DynamicsModel,
        cfg: MPPIConfig = MPPIConfig(),
        n_episodes: int = 1,
        params: QuadParams | None = None,
        device: str | torch.device = "cpu",
        seeds: list[int] | None = None,
        compile: bool = False,
        chunk: int = 1,
    ) -> None:
        if isinstance(n_episodes, bool) or not isinstance(n_episodes, int) or n_episodes < 1:
            raise ConfigError(f"n_episodes={n_episodes!r} must be an integer ≥ 1")
        if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
            raise ConfigError(f"chunk={chunk!r} must be an integer ≥ 1 (horizon steps per compiled call)")
        self.model, self.cfg, self.E = model.for_inference(), cfg, int(n_episodes)
        self.params = params or cf2x()
        self.device = torch.device(device)
        self.dtype = torch.float32
        q = resolve_q(cfg.q if isinstance(cfg.q, str) else list(cfg.q))
        self.q_full = torch.as_tensor(q.copy(), dtype=self.dtype, device=self.device)
        # a diagonal Q as its (12,) diagonal, a graph input of the compiled step; else None
        self.q_diag = torch.as_tensor(np.diag(q).copy(), dtype=self.dtype, device=self.device) \
            if np.allclose(q, np.diag(np.diag(q))) else None
        hover, mx = self.params.hover_rpm, self.params.max_rpm
        self.sigma = torch.as_tensor(np.broadcast_to(np.asarray(cfg.sigma, float), (4,)).copy() * hover,
                                     dtype=self.dtype, device=self.device)
        self.u_max = mx
        self.hover = hover
        self._half_h = 0.5 * self.params.collision_height
        self.chunk = min(cfg.T, chunk)
        # dynamic=None: static shapes first; after keep() changes E PyTorch recompiles once with a
        # symbolic batch size and reuses that for every later size.
        self._steps = self._horizon_steps
        if compile:
            # every controller instance and batch size adds a guarded entry for the same code; PyTorch's
            # default limit (8) would silently fall back to eager in a long evaluation
            dcfg = torch._dynamo.config
            dcfg.recompile_limit = max(dcfg.recompile_limit, 256)
            dcfg.accumulated_recompile_limit = max(dcfg.accumulated_recompile_limit, 4096)
            self._steps = torch.compile(self._horizon_steps, dynamic=None)
        self.reset(seeds)

    def reset(self, seeds: list[int] | None = None) -> None:
        """Nominal sequence back to hover; noise generators re-seeded (episode e: seeds[e])."""
        seeds = seeds if seeds is not None else [self.cfg.seed + e for e in range(self.E)]
        if len(seeds) != self.E:
            raise ConfigError(f"{len(seeds)} seeds given for n_episodes={self.E}")
        self.gens = [torch.Generator(device=self.device).manual_seed(int(s)) for s in seeds]
        self.U = torch.full((self.cfg.T, 4, self.E), self.hover, dtype=self.dtype, device=self.device)
        self.last_ess = torch.zeros(self.E)

    def keep(self, idx) -> None:
        """Go on with the episodes ``idx`` (indices into the current batch) only: their nominal
        sequences and noise generators carry on, so each continues exactly as if run alone."""
        idx = [int(i) for i in np.asarray(idx).reshape(-1)]
        if not idx or any(not 0 <= i < self.E for i in idx) or len(set(idx)) != len(idx):
            raise ConfigError(f"keep({idx}) needs distinct indices in [0, {self.E})")
        sel = torch.as_tensor(idx, device=self.device)
        self.U = self.U[:, :, sel].contiguous()
        self.gens = [self.gens[i] for i in idx]
        self.last_ess = self.last_ess[sel.cpu()]
        self.E = len(idx)

    @property
    def nominal(self) -> torch.Tensor:
        """The nominal RPM sequence (E, T, 4)."""
        return self.U.permute(2, 0, 1)

    def sample_noise(self) -> torch.Tensor:
        """Noise ε (T, 4, E, K) (RPM), independent per episode; sample 0 is zero if include_nominal."""
        K, T = self.cfg.K, self.cfg.T
        eps = torch.stack([torch.randn(T, 4, K, generator=g, device=self.device, dtype=self.dtype)
                           for g in self.gens], dim=2)
        eps.mul_(self.sigma[None, :, None, None])
        if self.cfg.include_nominal:
            eps[..., 0] = 0.0
        return eps

    def _horizon_step(self, s: list, u: list, ref: list, dead: torch.Tensor):
        """One step of all rollouts: next state, running cost q(x) + crash term, crash flags, q(x)."""
        s = self.model.step_soa(s, u)
        if self.q_diag is not None:
            c = soa_cost(s, ref, self.q_diag)
        else:
            err = soa_error(s, ref, [True] * 12)
            c = quadratic_cost(torch.stack(err, -1), self.q_full)
        dead = dead | soa_crashed(s, self._half_h)
        return s, c + self.cfg.crash_cost * dead.to(c.dtype), dead, c

    def _horizon_steps(self, x: torch.Tensor, v: torch.Tensor, refs: torch.Tensor, dead: torch.Tensor,
                       S: torch.Tensor):
        """``len(v)`` consecutive horizon steps (the unit ``torch.compile`` fuses) from states x
        (13, E, K) under v (n, 4, E, K) with refs (n, 12, E, 1); few, stacked arguments keep the
        per-call guard cost small. Returns the states, crash flags, accumulated cost and the last q(x)."""
        s, c = list(x.unbind(0)), S
        for t in range(v.shape[0]):
            s, step_cost, dead, c = self._horizon_step(s, list(v[t].unbind(0)), list(refs[t].unbind(0)), dead)
            S = S + step_cost
        return torch.stack(s, 0), dead, S, c

    def rollout_costs(self, x0: torch.Tensor, v: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        """Total cost S (E, K) of controls v (T, 4, E, K) from states x0 (E, 13), refs (E, T, 12)."""
        T, _, E, K = v.shape
        s = x0.T[:, :, None].expand(13, E, K).contiguous()
        refs = ref.permute(1, 2, 0).unsqueeze(-1).contiguous()  # (T, 12, E, 1)
        dead = torch.zeros(E, K, dtype=torch.bool, device=self.device)
        S = torch.zeros(E, K, dtype=self.dtype, device=self.device)
        for t in range(0, T, self.chunk):
            s, dead, S, c = self._steps(s, v[t:t + self.chunk], refs[t:t + self.chunk], dead, S)
        if self.cfg.terminal_weight:
            S = S + self.cfg.terminal_weight * (c + self.cfg.crash_cost * dead.to(c.dtype))
        return torch.where(torch.isfinite(S), S, torch.full_like(S, 1e30))

    def weights(self, S: torch.Tensor) -> torch.Tensor:
        """softmax(−(S − min S)/λ) per episode (E, K); λ from the ESS target when set."""
        S = S - S.amin(-1, keepdim=True)
        if self.cfg.ess is not None:
            lam = torch.clamp(ess_temperature(S, self.cfg.ess), min=self.cfg.lam * 1e-6)
        else:
            lam = torch.full((S.shape[0],), self.cfg.lam, dtype=S.dtype, device=S.device)
        w = torch.softmax(-S / lam[:, None], -1)
        self.last_ess = 1.0 / (w * w).sum(-1)
        return w

    @torch.inference_mode()
    def command(self, x, ref) -> np.ndarray:
        """RPM (E, 4) for states x (E, 13) and references ref (E, T, 12) of the next T steps."""
        x = torch.as_tensor(x, dtype=self.dtype, device=self.device)
        ref = torch.as_tensor(ref, dtype=self.dtype, device=self.device)
        if x.shape != (self.E, 13) or ref.shape != (self.E, self.cfg.T, 12):
            raise ConfigError(f"x {tuple(x.shape)} / ref {tuple(ref.shape)} must be ({self.E}, 13) / "
                              f"({self.E}, {self.cfg.T}, 12)")
        if not (torch.isfinite(x).all() and torch.isfinite(ref).all()):
            raise ConfigError("x or ref contains NaN or inf")
        eps = self.sample_noise()
        v = torch.clamp(self.U[..., None] + eps, 0.0, self.u_max)
        S = self.rollout_costs(x, v, ref)
        w = self.weights(S)
        du = torch.einsum("ek,tiek->tie", w, v - self.U[..., None])
        if self.cfg.smoothing:
            a = self.cfg.smoothing
            for t in range(1, self.cfg.T):
                du[t] = a * du[t - 1] + (1 - a) * du[t]
        self.U = torch.clamp(self.U + du, 0.0, self.u_max)
        action = self.U[0].T.clone()
        self.U = torch.roll(self.U, -1, dims=0)
        self.U[-1] = self.hover
        return np.clip(action.cpu().numpy().astype(np.float64), 0.0, self.u_max)
