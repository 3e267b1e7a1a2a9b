"""Information-theoretic MPPI (Williams et al. 2017), batched over E episodes × K samples.

:class:`MPPI` knows nothing of quadcopters: it samples control sequences within the bounds it is
given, rolls them out through a dynamics model and scores them with a :class:`~quadmppi.control.cost.RolloutCost`.
:func:`quadmppi.control.quad.quad_mppi` builds it for the Crazyflie (RPM in [0, MAX_RPM], nominal
HOVER_RPM, the paper's eq. (3) cost).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt
import torch

from quadmppi.control.cost import RolloutCost
from quadmppi.control.error_estimate import (
    GainBank,
    SlopeEstimate,
    blend_error,
    gain_candidates,
    observed_error,
    one_step,
    sloped_mask,
)
from quadmppi.core.devices import resolve_device
from quadmppi.core.errors import ConfigError
from quadmppi.core.validation import check_fields

NOMINALS = ("plain", "feedforward")
"""Allowed ``MPPIConfig.nominal`` values."""


@dataclass(frozen=True)
class MPPIConfig:
    """The sampler's settings; the paper's symbols K, T, λ (the cost's Q lives in the cost object)."""

    K: int = 512
    """Sampled control sequences per episode and step."""
    T: int = 16
    """Horizon in 48 Hz steps (16 = 0.33 s; chosen by the tuning runs of notebook 03)."""
    lam: float = 1.0
    """Temperature λ of the weights softmax(−S/λ) (cost units); with ``ess`` set it is adapted per
    step and λ·1e-6 is only its lower bound."""
    ess: float | None = 20.0
    """Target effective sample size 1/Σw²: λ is found by bisection each step (None: fixed λ)."""
    sigma: float | tuple[float, ...] = 0.05
    """Noise std per control channel as a *fraction* of the noise scale, which defaults to |u_init|
    (scalar or one per channel): for the quadcopter 0.05 = 5 % of HOVER_RPM."""
    noise_rho: float = 0.0
    """Time correlation of the sampling noise along the horizon, in [0, 1): AR(1) (low-pass, "coloured")
    noise ε_t = ρ·ε_{t−1} + √(1 − ρ²)·n_t with white n, so every step keeps the std σ and the
    autocorrelation at lag l is ρ^l (0: white noise, the paper's)."""
    du_weight: float = 0.0
    """Weight of the control-rate cost added to every sample: du_weight·Σ_t Σ_i ((δ_t,i − δ_{t−1,i})/scale_i)²
    over the horizon, δ_t = u_t − u_ff,t the departure from the feed-forward ('plain': from 0, so
    δ = u), δ_{−1} that of the command applied last (cost units; scale = the noise scale; 0: none).
    The feed-forward's own changes are not penalised."""
    nominal: str = "plain"
    """'plain': the paper's form, the shifted nominal sequence is filled with ``u_init`` (hover);
    'feedforward': the nominal is the feed-forward ``u_ff`` passed to ``command`` plus MPPI's
    correction, which is carried (shifted) from step to step."""
    error_gain: float = 0.0
    """Gain β ∈ [0, 1) of the model-error estimate ("offset-free" MPPI; 0: none). After each step the
    observed components (``MPPI(observe=...)``) of the measured state are compared with the model's
    one-step prediction from the last state and command, d ← (1 − β)·d + β·(x − f(x_prev, u_prev)),
    and every rollout step adds d to them: a constant or slowly varying model error (an unmodelled
    drag, a wrong mass) is then cancelled the way a PID's integral cancels it. Time constant
    ≈ dt/β (β = 0.2 at 48 Hz: 0.1 s)."""
    error_gain_min: float | None = None
    """With a value in (0, ``error_gain``]: the estimate's gain is chosen online, per observed component and drone,
    among gains from ``error_gain`` down to it — the one whose estimates best predict the errors of the next steps
    (:class:`~quadmppi.control.error_estimate.GainBank`): a noisy state estimate gets a small gain that averages the
    noise away, a clean one keeps β (None: β fixed)."""
    error_slope: float = 0.0
    """Rate γ ∈ [0, 1) of the regression that lets the estimate vary along the horizon (0: d constant).
    Per sloped component (``MPPI(sloped=...)``: by default every observed one; for the quadcopter the
    velocities), the one-step error is regressed on the component's own value z at the step's start,
    forgetting at γ per step (memory ≈ 1/γ steps): slope
    c = cov(z, e) / (var(z) + :data:`SLOPE_RIDGE`), clipped to [:data:`SLOPE_MIN`, 0] (an unmodelled damping
    or drag takes energy out). A rollout step from a state whose component is z then adds d + c·(z − z₀),
    z₀ its value now. Needs ``error_gain`` > 0."""
    include_nominal: bool = True
    """Sample 0 of every episode is the unperturbed nominal sequence."""
    sigma_floor: float = 1.0
    """Exploration that follows the tracking error, in (0, 1] (1: a constant σ, the paper's). An episode whose
    position error is e samples with σ·(floor + (1 − floor)·min(1, e / ``sigma_full_error``)): close on a smooth
    reference, where the feed-forward is nearly right, the weighted average of fewer, smaller perturbations jitters
    less; off it, MPPI explores as wide as before. Applied by :class:`~quadmppi.control.tracker.MPPITracker`
    (``MPPI.command(sigma_scale=...)`` takes any per-episode factor)."""
    sigma_full_error: float = 0.02
    """Position error (m) at and above which the full σ is sampled (with ``sigma_floor`` < 1)."""
    seed: int = 0
    """Base seed; episode e draws its noise from seed + e."""

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("K", "T"):
            if getattr(self, name) < 1:
                raise ConfigError(f"MPPIConfig.{name}={getattr(self, name)!r} must be an integer ≥ 1")
        if not self.lam > 0:
            raise ConfigError(f"MPPIConfig.lam={self.lam!r} (λ) must be a finite number > 0")
        if self.ess is not None and not (1.0 <= self.ess <= self.K):
            raise ConfigError(f"MPPIConfig.ess={self.ess!r} must be None or in [1, K={self.K}]")
        sig = np.asarray(self.sigma, dtype=float)
        if sig.ndim > 1 or sig.size == 0 or (sig < 0).any():
            raise ConfigError(f"MPPIConfig.sigma={self.sigma!r} must be ≥ 0 (a fraction of the noise scale, "
                              "|u_init| by default), a scalar or one value per control channel")
        if not 0.0 <= self.noise_rho < 1.0:
            raise ConfigError(f"MPPIConfig.noise_rho={self.noise_rho!r} must be in [0, 1) (0: white noise)")
        if not self.du_weight >= 0.0:
            raise ConfigError(f"MPPIConfig.du_weight={self.du_weight!r} must be ≥ 0 (0: no control-rate cost)")
        if not 0.0 <= self.error_gain < 1.0:
            raise ConfigError(f"MPPIConfig.error_gain={self.error_gain!r} must be in [0, 1) (0: no model-error "
                              "estimate)")
        if not 0.0 <= self.error_slope < 1.0:
            raise ConfigError(f"MPPIConfig.error_slope={self.error_slope!r} must be in [0, 1) (0: a constant "
                              "estimate over the horizon)")
        if self.error_gain_min is not None and not 0.0 < self.error_gain_min <= self.error_gain:
            raise ConfigError(f"MPPIConfig.error_gain_min={self.error_gain_min!r} must be None or in (0, error_gain="
                              f"{self.error_gain}] (the smallest gain the estimate may choose)")
        if self.error_slope and not self.error_gain:
            raise ConfigError(f"MPPIConfig.error_slope={self.error_slope!r} needs error_gain > 0 (the slope "
                              "refines the model-error estimate, which is off)")
        if self.nominal not in NOMINALS:
            raise ConfigError(f"MPPIConfig.nominal={self.nominal!r} unknown; allowed: {NOMINALS}")
        if not 0.0 < self.sigma_floor <= 1.0:
            raise ConfigError(f"MPPIConfig.sigma_floor={self.sigma_floor!r} must be in (0, 1] (1: a constant σ)")
        if not self.sigma_full_error > 0.0:
            raise ConfigError(f"MPPIConfig.sigma_full_error={self.sigma_full_error!r} must be a length > 0 (m)")


def _per_channel(name: str, value: npt.ArrayLike | torch.Tensor, allow_inf: bool = False) -> np.ndarray:
    """A scalar or 1-D bound / fill value as a float64 array (shape () or (n,)), validated."""
    if isinstance(value, bool | str):
        raise ConfigError(f"{name}={value!r} must be a number or one number per control channel")
    try:
        arr = np.asarray(value.detach().cpu() if torch.is_tensor(value) else value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}={value!r} must be a number or one number per control channel") from None
    if arr.ndim > 1 or arr.size == 0 or np.isnan(arr).any() or (not allow_inf and np.isinf(arr).any()):
        what = "number other than NaN" if allow_inf else "finite number"
        raise ConfigError(f"{name}={value!r} must be a {what} or one per control channel")
    return arr


@contextmanager
def flush_denormal() -> Iterator[None]:
    """Flush float32 subnormals to zero inside the block, then restore the previous setting.

    torch has no getter for the flag, so it is probed: 1e-39 (a subnormal) reads 0 when flushing is on.
    The flag is per CPU thread (it acts on the calling thread, and torch's intra-op pool inherits it
    only partly), so with 2 threads it helps less than with 1; ``torch.compile``'s fused tanh rounds
    tiny activations to 0 by itself.
    """
    was_on = torch.tensor([1e-37]).mul_(0.01).item() == 0.0
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        if not was_on:
            torch.set_flush_denormal(False)


def ess_temperature(costs: torch.Tensor, target: float, iters: int = 30) -> torch.Tensor:
    """λ (E,) per row of costs (E, K) (already shifted so each row's min is 0) giving 1/Σw² ≈ target.

    ESS grows monotonically with λ, so bisection in log λ converges; rows whose costs are all equal
    get any λ (uniform weights).
    """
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


class RolloutModel(Protocol):
    """What :class:`MPPI` asks of a dynamics model (structure-of-arrays layout).

    ``for_inference()`` (returning the model to roll out) is used when the model has it.
    """

    def step_soa(self, s: list[torch.Tensor], u: list[torch.Tensor]) -> list[torch.Tensor]:
        """The next state's n_x tensors from lists of n_x state and n_u control tensors."""
        ...


CUDA_CHUNK = 10
"""Horizon steps per compiled call on CUDA by default: one CUDA graph for every 10 steps (T = 30: 3 launches)."""


def compile_options(device: torch.device | str, T: int, chunk: int | None = None) -> tuple[dict[str, str], int]:
    """torch.compile's keyword options for MPPI's rollout on ``device`` and its horizon steps per compiled call.

    CPU: Inductor's default mode and by default 1 step per call (the shortest compile; longer chunks
    gained ≤ 14 % here at 5–17× the compile time). CUDA: ``mode='reduce-overhead'``, each call
    captured once and then replayed as one CUDA graph, by default :data:`CUDA_CHUNK` steps per call,
    so a rollout of T = 30 is 3 graph launches instead of 30 × (model + cost) kernel launches, and
    horizons that are multiples of it share one compiled graph (a whole-horizon graph would compile
    once per T, each one longer). ``chunk`` is capped at T.
    """
    cuda = torch.device(device).type == "cuda"
    steps = chunk if chunk is not None else (CUDA_CHUNK if cuda else 1)
    return ({"mode": "reduce-overhead"} if cuda else {}), min(T, steps)


class MPPI:
    """MPPI over any dynamics model and any rollout cost, for E independent episodes at once.

    The cost is a :class:`~quadmppi.control.cost.RolloutCost`.

    ``command(x, ref)`` takes states (E, n_x) and the references of the next T steps (E, T, n_ref)
    and returns the controls (E, n_u) to apply now; it then shifts the nominal sequence one step,
    appending ``u_init``.

    Args:
        model: dynamics with ``step_soa(s, u)`` (lists of n_x state and n_u control tensors → the
            next state's n_x tensors); ``for_inference()`` is used when the model has it.
        cost: the :class:`RolloutCost` scoring each rollout.
        cfg: the sampler's settings.
        u_min, u_max: control bounds, scalars or one per channel (±inf: unbounded); sampled and
            nominal controls are clamped to them.
        u_init: the nominal fill value, scalar or per channel: the initial nominal sequence and what
            is appended after each shift.
        n_episodes: E.
        device: where the rollouts run.
        seeds: noise seed per episode (default cfg.seed + e).
        compile / chunk: see below.
        noise_scale: what ``cfg.sigma`` is a fraction of, scalar or per channel (default |u_init|):
            the noise std is ``cfg.sigma · noise_scale``.
        observe: the state components (indices into n_x) whose model error is estimated and added
            in the rollouts when ``cfg.error_gain`` > 0 (for the quadcopter: the velocities and
            body rates); required then.
        sloped: the observed components whose estimate gets a slope with ``cfg.error_slope`` (default all;
            for the quadcopter the velocities).

    The number of control channels n_u is the length of whichever of u_min, u_max, u_init,
    noise_scale and cfg.sigma is per channel (they must agree; at least one must be).

    The rollout keeps the state as n_x tensors of shape (E, K) (structure of arrays) and the noise
    time-major (T, n_u, E, K), so every operation is a contiguous vector op over all samples of all
    episodes (on CPU a model with a network, ``rollout_block``, in blocks of episodes: :meth:`blocks`); with
    ``compile=True`` each run of ``chunk`` horizon steps (model + cost step) is fused by ``torch.compile`` (one
    graph with a symbolic E for every batch and block size above 1; cached on disk by PyTorch); a longer chunk
    spreads the per-call overhead over more steps but compiles proportionally longer. On CUDA
    (:func:`compile_options`) each compiled call is captured as a CUDA graph (``mode='reduce-overhead'``) of
    :data:`CUDA_CHUNK` steps by default, so a rollout is a few graph launches; the noise is drawn on the device by
    per-episode generators.
    """

    def __init__(
        self,
        model: RolloutModel,
        cost: RolloutCost,
        cfg: MPPIConfig,
        u_min: float | Sequence[float] | np.ndarray | torch.Tensor,
        u_max: float | Sequence[float] | np.ndarray | torch.Tensor,
        u_init: float | Sequence[float] | np.ndarray | torch.Tensor,
        n_episodes: int = 1,
        device: str | torch.device = "cpu",
        seeds: list[int] | None = None,
        compile: bool = False,
        chunk: int | None = None,
        noise_scale: float | Sequence[float] | np.ndarray | torch.Tensor | None = None,
        observe: Sequence[int] | None = None,
        sloped: Sequence[int] | None = None,
    ) -> None:
        if isinstance(n_episodes, bool) or not isinstance(n_episodes, int) or n_episodes < 1:
            raise ConfigError(f"n_episodes={n_episodes!r} must be an integer ≥ 1")
        if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1):
            raise ConfigError(f"chunk={chunk!r} must be None or an integer ≥ 1 (horizon steps per compiled call)")
        if not isinstance(cfg, MPPIConfig):
            raise ConfigError(f"cfg={cfg!r} must be an MPPIConfig")
        obs = [] if observe is None else [int(i) for i in observe]
        if cfg.error_gain and (not obs or len(set(obs)) != len(obs) or min(obs) < 0):
            raise ConfigError(f"MPPIConfig.error_gain={cfg.error_gain} needs observe= distinct state indices "
                              f"≥ 0 (the components whose model error is estimated); got {observe!r}")
        self.observe = obs
        self._sloped = sloped_mask(obs, sloped)
        if not isinstance(cost, RolloutCost):
            raise ConfigError(f"cost={cost!r} must implement RolloutCost (step(s, ref, dead) and terminal(last, dead))")
        lo, hi = _per_channel("u_min", u_min, allow_inf=True), _per_channel("u_max", u_max, allow_inf=True)
        init = _per_channel("u_init", u_init)
        scale = np.abs(init) if noise_scale is None else _per_channel("noise_scale", noise_scale)
        sig = np.asarray(cfg.sigma, dtype=float)
        sizes = {a.size for a in (lo, hi, init, scale, sig) if a.ndim == 1}
        if len(sizes) != 1:
            raise ConfigError(f"the control dimension is unclear: u_min {lo.shape}, u_max {hi.shape}, u_init "
                              f"{init.shape}, noise_scale {scale.shape}, cfg.sigma {sig.shape} must be scalars or "
                              "of one common length, and at least one of them per channel")
        nu = sizes.pop()
        lo, hi, init, scale, sig = (np.broadcast_to(a, (nu,)).copy() for a in (lo, hi, init, scale, sig))
        if not ((lo < hi).all() and (lo <= init).all() and (init <= hi).all()):
            raise ConfigError(f"bounds u_min={lo.tolist()} < u_max={hi.tolist()} must hold, with "
                              f"u_init={init.tolist()} between them")
        if (scale < 0).any():
            raise ConfigError(f"noise_scale={noise_scale!r} must be ≥ 0")
        self.model = model.for_inference() if hasattr(model, "for_inference") else model
        # state components the model carries after the measured ones (models.history)
        self.extra_dim = int(getattr(self.model, "extra_dim", 0))
        self.cost, self.cfg, self.E, self.nu = cost, cfg, int(n_episodes), nu
        self.device = resolve_device(device)
        self.dtype = torch.float32
        # the noise std σ·scale, and the bounds / fill value on the device (float32); float64 copies
        # clip the returned controls exactly
        self.sigma = torch.as_tensor(sig * scale, dtype=self.dtype, device=self.device)
        # the control-rate cost measures Δu in units of the noise scale (1 where a channel's scale is 0)
        self._du_scale = torch.as_tensor(np.where(scale > 0, scale, 1.0), dtype=self.dtype, device=self.device)
        self.u_min = torch.as_tensor(lo, dtype=self.dtype, device=self.device)
        self.u_max = torch.as_tensor(hi, dtype=self.dtype, device=self.device)
        self.u_init = torch.as_tensor(init, dtype=self.dtype, device=self.device)
        self._lo64, self._hi64 = lo, hi
        options, self.chunk = compile_options(self.device, cfg.T, chunk)
        # episodes per rollout block (0: the whole batch): on CPU a model's ``rollout_block`` samples
        samples = int(getattr(self.model, "rollout_block", 0)) if self.device.type == "cpu" else 0
        self.block = max(1, samples // cfg.K) if samples else 0
        # torch.compile's mode of the rollout ('default'; 'reduce-overhead' on CUDA); None: eager
        self.compile_mode = options.get("mode", "default") if compile else None
        # the batch size E is marked dynamic on a rollout's first compiled call (each block's, where it holds more than
        # one episode), so one graph serves the whole batch, every block and every size retain_episodes() leaves; a
        # static first graph and its symbolic recompile at the first retain_episodes() cost a second compile (~20 s
        # cold) for the same numbers (bit-identical, tests/test_mppi.py)
        self._steps = self._horizon_steps
        if compile:
            # every controller instance and batch size adds a guarded entry for the same code; PyTorch's
            # default limit (8) would silently fall back to eager in a long evaluation
            dcfg = torch._dynamo.config
            dcfg.recompile_limit = max(dcfg.recompile_limit, 256)
            dcfg.accumulated_recompile_limit = max(dcfg.accumulated_recompile_limit, 4096)
            self._steps = torch.compile(self._horizon_steps, dynamic=None, **options)
        self.reset(seeds)

    def reset(self, seeds: list[int] | None = None) -> None:
        """Nominal sequence back to u_init; noise generators re-seeded (episode e: seeds[e])."""
        seeds = seeds if seeds is not None else [self.cfg.seed + e for e in range(self.E)]
        if len(seeds) != self.E:
            raise ConfigError(f"{len(seeds)} seeds given for n_episodes={self.E}")
        self.gens = [torch.Generator(device=self.device).manual_seed(int(s)) for s in seeds]
        # plain: U is the nominal sequence (T, n_u, E); feedforward: U is the correction added to u_ff
        fill = self.u_init if self.cfg.nominal == "plain" else torch.zeros_like(self.u_init)
        self.U = fill[None, :, None].repeat(self.cfg.T, 1, self.E)
        # the last command's departure from its feed-forward (n_u, E); 'plain': the command itself
        self.dev_last = (self.u_init if self.cfg.nominal == "plain" else torch.zeros_like(self.u_init))[:, None] \
            .repeat(1, self.E)
        self.last_ess = torch.zeros(self.E)
        self.nonfinite = torch.zeros(self.E, dtype=torch.int64)
        # the model-error estimate d (n_obs, E); the last rollout state (E, n_x + extra) and command (E, n_u)
        # that it and the model's carried extra state (``extra_dim``) are predicted from
        self.d = torch.zeros(len(self.observe), self.E, dtype=self.dtype, device=self.device)
        self.gain_bank = (GainBank(gain_candidates(self.cfg.error_gain, self.cfg.error_gain_min), len(self.observe),
                                   self.E, self.device, self.dtype) if self.cfg.error_gain_min is not None else None)
        self.slope = (SlopeEstimate(self.cfg.error_slope, len(self.observe), self.E, self.device, self.dtype,
                                    active=self._sloped) if self.cfg.error_slope else None)
        self._x_prev: torch.Tensor | None = None
        self._u_prev: torch.Tensor | None = None
        self._x_now: torch.Tensor | None = None  # this step's rollout start state, once _advance has built it

    def retain_episodes(self, idx: Sequence[int] | np.ndarray | torch.Tensor) -> None:
        """Go on with the episodes ``idx`` (indices into the current batch) only.

        Their nominal sequences and noise generators carry on, so each continues exactly as if run alone.
        """
        idx = [int(i) for i in np.asarray(idx).reshape(-1)]
        if not idx or any(not 0 <= i < self.E for i in idx) or len(set(idx)) != len(idx):
            raise ConfigError(f"retain_episodes({idx}) needs distinct indices in [0, {self.E})")
        sel = torch.as_tensor(idx, device=self.device)
        self.U = self.U[:, :, sel].contiguous()
        self.dev_last = self.dev_last[:, sel].contiguous()
        self.gens = [self.gens[i] for i in idx]
        self.last_ess = self.last_ess[sel.cpu()]
        self.nonfinite = self.nonfinite[sel.cpu()]
        self.d = self.d[:, sel].contiguous()
        if self.gain_bank is not None:
            self.gain_bank.select(sel)
        if self.slope is not None:
            self.slope.select(sel)
        if self._x_prev is not None:
            self._x_prev, self._u_prev = self._x_prev[sel], self._u_prev[sel]
        if self._x_now is not None:
            self._x_now = self._x_now[sel]
        self.E = len(idx)

    @property
    def nominal(self) -> torch.Tensor:
        """The nominal control sequence (E, T, n_u) ('feedforward': the correction added to u_ff)."""
        return self.U.permute(2, 0, 1)

    def sample_noise(self, sigma_scale: torch.Tensor | None = None) -> torch.Tensor:
        """Noise ε (T, n_u, E, K), independent per episode; sample 0 is zero if include_nominal.

        With ``sigma_scale`` (E,) each episode's noise std is σ times its factor.
        """
        K, T = self.cfg.K, self.cfg.T
        eps = torch.stack([torch.randn(T, self.nu, K, generator=g, device=self.device, dtype=self.dtype)
                           for g in self.gens], dim=2)
        rho = self.cfg.noise_rho
        if rho:  # AR(1) along the horizon: stationary, unit variance at every step
            c = float(np.sqrt(1.0 - rho * rho))
            for t in range(1, T):
                eps[t] = rho * eps[t - 1] + c * eps[t]
        eps.mul_(self.sigma[None, :, None, None])
        if sigma_scale is not None:
            eps.mul_(sigma_scale[None, None, :, None])
        if self.cfg.include_nominal:
            eps[..., 0] = 0.0
        return eps

    def _horizon_steps(self, x: torch.Tensor, v: torch.Tensor, refs: torch.Tensor, dead: torch.Tensor,
                       S: torch.Tensor, d: torch.Tensor | None
                       ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``len(v)`` consecutive horizon steps (the unit ``torch.compile`` fuses).

        The steps start from states x (n_x, E, K) under v (n, n_u, E, K) with refs (n, n_ref, E, 1);
        d (n_obs, E, 1) is the model-error estimate added to the observed components after every model
        step (None: none); with ``cfg.error_slope`` it is (3, n_obs, E, 1): the estimate, its slope c and
        the components' values z₀ now, and a step from z adds d + c·(z − z₀). Few, stacked arguments keep
        the per-call guard cost small. Returns the states, the cost's flags, the accumulated cost and the last
        terminal candidate.
        """
        s, c = list(x.unbind(0)), S
        sloped = d is not None and d.dim() == 4
        # the components whose slope is in use (a constant per controller: inactive ones skip the multiply-add)
        use = [sloped and a for a in self._sloped]
        for t in range(v.shape[0]):
            before = [s[i] if u else None for i, u in zip(self.observe, use, strict=True)]
            s = self.model.step_soa(s, list(v[t].unbind(0)))
            if d is not None:
                for j, i in enumerate(self.observe):
                    if use[j]:
                        s[i] = s[i] + (d[0, j] + d[1, j] * (before[j] - d[2, j]))
                    else:
                        s[i] = s[i] + (d[0, j] if sloped else d[j])
            step_cost, dead, c = self.cost.step(s, list(refs[t].unbind(0)), dead)
            S = S + step_cost
        return torch.stack(s, 0), dead, S, c

    def rollout_costs(self, x0: torch.Tensor, v: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        """Total cost S (E, K) of controls v (T, n_u, E, K) from states x0 (E, n_x), refs (E, T, n_ref).

        A non-finite total (the model produced NaN/inf along that sample) counts as 1e30, so the sample
        gets no weight, and is counted per episode in ``self.nonfinite`` (since ``reset``), so that a
        model that diverges inside the rollouts is reported instead of hidden. The episodes are rolled out
        in blocks of ``self.block`` (:meth:`blocks`), each block's whole horizon before the next; every
        sample's cost is the same as in one batch (its arithmetic does not depend on the others).
        """
        T, _, E, K = v.shape
        nx = x0.shape[-1]
        s = x0.T[:, :, None].expand(nx, E, K)
        refs = ref.permute(1, 2, 0).unsqueeze(-1)  # (T, n_ref, E, 1)
        d = self.d[:, :, None] if self.cfg.error_gain else None
        if self.slope is not None:  # (3, n_obs, E, 1): d, its slope c and the components' values now
            d = torch.stack([d, self.slope.slope[:, :, None], x0[:, self.observe].T[:, :, None]])
        out = [self._block_costs(s[:, b].contiguous(), v[:, :, b].contiguous(), refs[:, :, b].contiguous(),
                                 None if d is None else d[..., b, :].contiguous()) for b in self.blocks(E)]
        S = out[0] if len(out) == 1 else torch.cat(out, 0)
        finite = torch.isfinite(S)
        self.nonfinite += (~finite).sum(-1).cpu()
        return torch.where(finite, S, torch.full_like(S, 1e30))

    def blocks(self, E: int) -> list[slice]:
        """The episode ranges of a batch of E, rolled out one after the other.

        ⌈E / block⌉ ranges of near-equal size, fewer where that would leave one episode alone in a larger batch
        (a lone episode compiles a graph of its own); one range when ``block`` is 0.
        """
        n = min(-(-E // self.block), max(1, E // 2)) if self.block else 1
        edges = [E * i // n for i in range(n + 1)]
        return [slice(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)]

    def _block_costs(self, s: torch.Tensor, v: torch.Tensor, refs: torch.Tensor, d: torch.Tensor | None
                     ) -> torch.Tensor:
        """Cost (n, K) of one block's rollouts: states s (n_x, n, K), v (T, n_u, n, K), refs (T, n_ref, n, 1), d."""
        T, _, n, K = v.shape
        dead = torch.zeros(n, K, dtype=torch.bool, device=self.device)
        S = torch.zeros(n, K, dtype=self.dtype, device=self.device)
        dyn = self.compile_mode is not None and n > 1  # one graph for every batch size (see __init__)
        for t in range(0, T, self.chunk):
            args = (s, v[t:t + self.chunk], refs[t:t + self.chunk], dead, S, d)
            if dyn and t == 0:  # E's dimension in each argument (later calls match the symbolic graph's guards)
                for a, dim in zip(args, (1, 2, 2, 0, 0, None if d is None else d.dim() - 2), strict=True):
                    if dim is not None:
                        torch._dynamo.mark_dynamic(a, dim)
            s, dead, S, c = self._steps(*args)
        terminal = self.cost.terminal(c, dead)
        return S if terminal is None else S + terminal

    def _total_cost(self, x0: torch.Tensor, v: torch.Tensor, ref: torch.Tensor,
                    base: torch.Tensor | None) -> torch.Tensor:
        """Rollout cost plus the control-rate cost of the departures v − base (T, n_u, E, K) (base None: v)."""
        S = self.rollout_costs(x0, v, ref)
        if self.cfg.du_weight:
            S = S + self.rate_cost(v if base is None else v - base[..., None])
        return S

    def rate_cost(self, dev: torch.Tensor) -> torch.Tensor:
        """du_weight·Σ_t Σ_i (Δδ_t,i / scale_i)² (E, K) of departures δ = dev (T, n_u, E, K), Δδ_0 from the last one."""
        prev = torch.cat([self.dev_last[None, :, :, None].expand(1, -1, -1, dev.shape[-1]), dev[:-1]], 0)
        d = (dev - prev) / self._du_scale[None, :, None, None]
        return self.cfg.du_weight * (d * d).sum((0, 1))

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
    def command(self, x: np.ndarray | torch.Tensor, ref: np.ndarray | torch.Tensor,
                u_ff: np.ndarray | torch.Tensor | None = None,
                sigma_scale: npt.ArrayLike | torch.Tensor | None = None) -> np.ndarray:
        """Controls (E, n_u) for states x (E, n_x) and references ref (E, T, n_ref) of the next T steps.

        ``u_ff`` (E, T, n_u): the feed-forward controls of the next T steps, required with
        ``cfg.nominal='feedforward'`` (the samples are drawn around u_ff + the carried correction) and
        refused otherwise. ``sigma_scale`` (E,), each in (0, 1]: this step's noise std of each episode as a
        fraction of σ (None: σ; MPPITracker passes the one ``cfg.sigma_floor`` asks for). Runs with float32
        subnormals flushed to zero (restored afterwards): a
        poorly trained network's subnormal activations made an eager rollout 18× slower without it
        (docs/decisions.md).
        """
        with flush_denormal():
            return self._command(x, ref, u_ff, sigma_scale)

    def _command(self, x: np.ndarray | torch.Tensor, ref: np.ndarray | torch.Tensor,
                 u_ff: np.ndarray | torch.Tensor | None, sigma_scale: npt.ArrayLike | torch.Tensor | None = None
                 ) -> np.ndarray:
        x = torch.as_tensor(x, dtype=self.dtype, device=self.device)
        ref = torch.as_tensor(ref, dtype=self.dtype, device=self.device)
        feedforward = self.cfg.nominal == "feedforward"
        if feedforward != (u_ff is not None):
            raise ConfigError(f"u_ff {'is required' if feedforward else 'is only used'} with "
                              f"MPPIConfig.nominal='feedforward' (this controller's nominal is {self.cfg.nominal!r}); "
                              "quadmppi.control.MPPITracker does the feed-forward, the plan and the estimates itself")
        base = None  # the feed-forward (T, n_u, E); None in the plain form
        if feedforward:
            u_ff = torch.as_tensor(u_ff, dtype=self.dtype, device=self.device)
            if u_ff.shape != (self.E, self.cfg.T, self.nu) or not torch.isfinite(u_ff).all():
                raise ConfigError(f"u_ff {tuple(u_ff.shape)} must be finite, of shape "
                                  f"({self.E}, {self.cfg.T}, {self.nu})")
            base = u_ff.permute(1, 2, 0)  # (T, n_u, E)
        nx, nr = getattr(self.cost, "state_dim", None), getattr(self.cost, "ref_dim", None)
        if (x.ndim != 2 or ref.ndim != 3 or x.shape[0] != self.E or ref.shape[:2] != (self.E, self.cfg.T)
                or (nx is not None and x.shape[1] != nx) or (nr is not None and ref.shape[2] != nr)):
            raise ConfigError(f"x {tuple(x.shape)} / ref {tuple(ref.shape)} must be ({self.E}, {nx or 'n_x'}) / "
                              f"({self.E}, {self.cfg.T}, {nr or 'n_ref'})")
        if not (torch.isfinite(x).all() and torch.isfinite(ref).all()):
            raise ConfigError("x or ref contains NaN or inf")
        scale = None
        if sigma_scale is not None:
            scale = torch.as_tensor(sigma_scale, dtype=self.dtype, device=self.device)
            if scale.shape != (self.E,) or not ((scale > 0) & (scale <= 1)).all():
                raise ConfigError(f"sigma_scale {tuple(scale.shape)} must hold one factor in (0, 1] per episode "
                                  f"({self.E},)")
        x = self._x_now if self._x_now is not None else self._advance(x)
        self._x_now = None
        lo, hi = self.u_min[:, None], self.u_max[:, None]
        U = self.U if base is None else self.U + base
        eps = self.sample_noise() if scale is None else self.sample_noise(scale)
        v = torch.clamp(U[..., None] + eps, lo[..., None], hi[..., None])
        S = self._total_cost(x, v, ref, base)
        w = self.weights(S)
        du = torch.einsum("ek,tiek->tie", w, v - U[..., None])
        U = torch.clamp(U + du, lo, hi)
        action = U[0].T.clone()
        self.dev_last = U[0].clone() if base is None else U[0] - base[0]
        self.U = torch.roll(U if base is None else U - base, -1, dims=0)
        self.U[-1] = 0.0 if feedforward else self.u_init[:, None]
        out = np.clip(action.cpu().numpy().astype(np.float64), self._lo64, self._hi64)
        if self.cfg.error_gain or self.extra_dim:
            self._x_prev = x.clone()
            self._u_prev = torch.as_tensor(out, dtype=self.dtype, device=self.device)
        return out

    @property
    def last_state(self) -> torch.Tensor | None:
        """The last command's rollout start state (E, n_x + extra_dim), measured + carried parts (or None).

        None before the first command, or when neither the estimate nor a history needs it.
        """
        return self._x_prev

    def update_estimate(self, x: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Update the model-error estimate from this step's measured states x (E, n_x) and return it (n_obs, E).

        For a caller that shapes this step's reference or feed-forward by the estimate; the ``command``
        that follows uses it without updating it again. Needs ``cfg.error_gain`` > 0.
        """
        if not self.cfg.error_gain:
            raise ConfigError("update_estimate needs MPPIConfig.error_gain > 0 (the model-error estimate is off)")
        x = torch.as_tensor(x, dtype=self.dtype, device=self.device)
        if x.ndim != 2 or x.shape[0] != self.E or not torch.isfinite(x).all():
            raise ConfigError(f"x {tuple(x.shape)} must be finite, of shape ({self.E}, n_x)")
        self._x_now = self._advance(x)
        return self.d

    def _advance(self, x: torch.Tensor) -> torch.Tensor:
        """This step's rollout start state from the measured x (E, n_x).

        The model's one-step prediction from the last state and command gives the carried extra state
        (``models.history``) and the model error that the estimate d is updated with (``error_gain``).
        """
        if not (self.cfg.error_gain or self.extra_dim):
            return x
        if self._x_prev is None:
            return torch.cat([x, self.model.initial_extra(x)], -1) if self.extra_dim else x
        pred = one_step(self.model, self._x_prev, self._u_prev)
        if self.cfg.error_gain:
            err, ok = observed_error(x, pred, self.observe)
            self.d = (blend_error(self.d, err, ok, self.cfg.error_gain) if self.gain_bank is None
                      else self.gain_bank.update(err, ok))
            if self.slope is not None:
                self.slope.update(self._x_prev[:, self.observe].T, err, ok)
        if self.extra_dim:
            extra = torch.stack(pred[x.shape[1]:], -1)
            if getattr(self.model, "observes", False):  # the model's estimate, updated at measured steps only
                extra = self.model.observe(self._x_prev, self._u_prev, extra)
            x = torch.cat([x, extra], -1)
        return x
