"""Learned dynamics: the paper's MLP ("mlp-paper") and the improved residual MLP ("mlp-residual")."""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass, fields

import torch
from torch import nn

from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, SUBSTEPS, QuadParams, cf2x
from quadmppi.core.validation import check_fields
from quadmppi.models.analytical import AnalyticalModel, DroneFactors
from quadmppi.models.base import DynamicsModel
from quadmppi.models.estimate import DRAWS, DroneEstimator
from quadmppi.models.folded import FoldedMLP, IdentityNorm, fold_mlp
from quadmppi.models.history import lagged_step
from quadmppi.models.norm import Affine
from quadmppi.sim.effects import EstimateNoise
from quadmppi.sim.effects_state import add_estimate_noise

LEARNED_MODELS = ("mlp-paper", "mlp-residual")
IDENTIFIED_EFFECTS = ("ground_effect", "drag")
"""The aerodynamic formulas of an estimated base (``MLPConfig.estimated_base``; PyBullet's damping: the net's)."""
IDENTIFIED_BOUNDS = {"tau_m_s": (0.01, 0.3), "latency_substeps": (0.0, 9.0), "factor": (0.5, 2.0)}
"""The range the estimated base clamps ĉ's draws to: τ_m (s), latency (substeps: two past commands), the factors."""


@dataclass(frozen=True)
class MLPConfig:
    """Architecture of a learned model (saved in its checkpoint; loading checks it)."""

    kind: str = "mlp-paper"
    """'mlp-paper' (the paper's network, inputs and eq. (1) update) or 'mlp-residual'."""
    hidden: int = 64
    """Units per hidden layer."""
    layers: int = 2
    """Number of hidden layers."""
    batch_norm: bool = True
    """Batch normalisation after each hidden linear layer (the paper: yes)."""
    substeps: int = 5
    """Integration steps per control step of the analytical part (mlp-residual only)."""
    history: int = 0
    """Past commands the model's state carries and its network sees (mlp-residual only; 0: Markov).
    With k > 0 the state is [13 kinematic values, u_{t−1}, …, u_{t−k}] (``models.history``)."""
    state_history: int = 0
    """Past measured motions j the state carries after the commands (mlp-residual only; 0: none): [v_{t−1}
    (world, m/s), ω_{t−1} (body, rad/s), …, v_{t−j}, ω_{t−j}], 6 per step; the network sees their step-to-step
    changes (the recent accelerations, velocities in today's body frame), from which it can tell a drone's
    motor lag and latency apart."""
    motor_taus: tuple[float, ...] = ()
    """Time constants τ (s, each > 0) of motor-speed estimates the state carries after the motions (mlp-residual
    only; (): none): per τ the commands filtered as first-order motors would follow them, m ← u + (m − u)·e^(−Δt/τ)
    over each control step (4 RPM per τ, hover at a start); the network sees m/MAX_RPM. A bank of τ spanning a
    family's motor lags summarises every past command, where k past commands reach back only k steps."""
    estimate_drone: bool = False
    """An online estimate of the flying drone's draws (``models.estimate``: τ_m, latency, mass, inertia, kf,
    steady wind) carried last in the state, ĉ (8, the draws' units) and log P (8, its precision), and seen by the
    network (mlp-residual only; train on a randomised family's dataset, e.g. 'realistic-random')."""
    estimated_base: bool = False
    """The residual's base is the analytical model of the *estimated* drone (needs ``estimate_drone``, ``history`` ≥ 2
    and ``substeps`` = 5): first-order motors with τ̂_m, the latency d̂ over the carried commands (whole 240 Hz
    substeps, interpolated between them for a fractional d̂), mass, inertia, kf and steady wind from ĉ, with the
    drag and ground-effect formulas. The state carries the motor speeds ω̂ (4, RPM) it integrates, after the motor
    estimates; the network sees them /MAX_RPM, φ does not."""

    def __post_init__(self) -> None:
        check_fields(self)
        if self.kind not in LEARNED_MODELS:
            raise ConfigError(f"kind={self.kind!r} unknown; allowed: {LEARNED_MODELS}")
        for name in ("hidden", "layers", "substeps"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"{name}={v!r} must be an integer ≥ 1")
        if not isinstance(self.batch_norm, bool):
            raise ConfigError(f"batch_norm={self.batch_norm!r} must be True or False")
        if isinstance(self.history, bool) or not isinstance(self.history, int) or self.history < 0:
            raise ConfigError(f"history={self.history!r} must be an integer ≥ 0 (past commands; 0: Markov)")
        if isinstance(self.state_history, bool) or not isinstance(self.state_history, int) or self.state_history < 0:
            raise ConfigError(f"state_history={self.state_history!r} must be an integer ≥ 0 (past motions; 0: none)")
        taus = self.motor_taus
        if isinstance(taus, list):  # a checkpoint's plain data stores the tuple as a list
            object.__setattr__(self, "motor_taus", taus := tuple(taus))
        if not isinstance(taus, tuple) or len(taus) > 8 or any(
                isinstance(t, bool) or not isinstance(t, int | float) or not 0 < t < 10 for t in taus):
            raise ConfigError(f"motor_taus={taus!r} must be a tuple of at most 8 time constants in (0, 10) s")
        if not isinstance(self.estimate_drone, bool):
            raise ConfigError(f"estimate_drone={self.estimate_drone!r} must be True or False")
        if not isinstance(self.estimated_base, bool):
            raise ConfigError(f"estimated_base={self.estimated_base!r} must be True or False")
        for name in ("history", "state_history", "motor_taus", "estimate_drone", "estimated_base"):
            if getattr(self, name) and self.kind != "mlp-residual":
                raise ConfigError(f"{name}={getattr(self, name)} is for 'mlp-residual' only; {self.kind!r} is the "
                                  "paper's Markov network")
        if self.estimated_base and not (self.estimate_drone and self.history >= 2 and self.substeps == SUBSTEPS):
            raise ConfigError(f"estimated_base=True needs estimate_drone=True, history ≥ 2 and substeps={SUBSTEPS} "
                              f"(its base steps the estimated drone's motors and latency at 240 Hz); got "
                              f"estimate_drone="
                              f"{self.estimate_drone}, history={self.history}, substeps={self.substeps}")

    @classmethod
    def default(cls, kind: str) -> MLPConfig:
        """The paper's setting for 'mlp-paper'; no batch norm (standardised inputs) for 'mlp-residual'."""
        return cls(kind=kind, batch_norm=(kind == "mlp-paper"))

    def as_dict(self) -> dict:
        """Plain str/int/bool fields (what a checkpoint stores)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> MLPConfig:
        """The inverse of ``as_dict``; refuses unknown keys (naming them and the allowed ones)."""
        allowed = [f.name for f in fields(cls)]
        if not isinstance(d, dict):
            raise ConfigError(f"model config must be a dict with keys {allowed}, not {type(d).__name__}")
        unknown = sorted(str(k) for k in d if k not in allowed)
        if unknown:
            raise ConfigError(f"model config key(s) {unknown} unknown; allowed: {allowed}")
        return cls(**d)


def make_mlp(n_in: int, n_out: int, cfg: MLPConfig) -> nn.Sequential:
    """Fully connected tanh network; Linear → (BatchNorm) → tanh per hidden layer."""
    mods: list[nn.Module] = []
    width = n_in
    for _ in range(cfg.layers):
        mods.append(nn.Linear(width, cfg.hidden))
        if cfg.batch_norm:
            mods.append(nn.BatchNorm1d(cfg.hidden))
        mods.append(nn.Tanh())
        width = cfg.hidden
    mods.append(nn.Linear(width, n_out))
    return nn.Sequential(*mods)


class LearnedModel(DynamicsModel):
    """Common machinery: features → normalise → MLP → de-normalise → integrate."""

    n_in: int
    n_out: int = 6
    norm_mode: str
    rollout_block = 4096
    """64 hidden units × 4096 samples × 4 B: 1 MiB per layer's activations, which stay in the caches. Measured (AVX2 AMD
    EPYC, 1 thread, the Makefile's malloc settings, 100 episodes × K 512, 0.5 s, median of 5 interleaved runs),
    blocks of 0 (the whole batch) / 4096 / 8192 samples: explicit mlp-residual 12.8 / 11.0 / 11.4 s, realistic-random
    mlp-residual 24.3 / 22.3 / 23.1 s; 2048 was slower than the whole batch."""

    def __init__(self, cfg: MLPConfig, params: QuadParams | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        self.params = params or cf2x()
        self.name = cfg.kind
        self.net = make_mlp(self.n_in, self.n_out, cfg)
        self.in_norm = Affine(self.n_in)
        self.out_norm = Affine(self.n_out)

    # subclasses define these three
    def features(self, x: torch.Tensor, rpm: torch.Tensor) -> torch.Tensor:
        """Network inputs (…, n_in) of states x (…, 13) under rpm (…, 4), before normalisation."""
        raise NotImplementedError

    def targets(self, x: torch.Tensor, rpm: torch.Tensor, x_next: torch.Tensor) -> torch.Tensor:
        """Training labels (…, 6) for transitions x → x_next under rpm."""
        raise NotImplementedError

    def integrate(self, x: torch.Tensor, rpm: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
        """Next state (…, 13) from x (…, 13), rpm (…, 4) and the de-normalised network output (…, 6)."""
        raise NotImplementedError

    def predict(self, x: torch.Tensor, rpm: torch.Tensor) -> torch.Tensor:
        """De-normalised network output (…, 6)."""
        f = self.in_norm(self.features(x, rpm))
        lead = f.shape[:-1]
        y = self.net(f.reshape(-1, f.shape[-1])).reshape(*lead, self.n_out)
        return self.out_norm.inverse(y)

    def predict_soa(self, f: list[torch.Tensor]) -> list[torch.Tensor]:
        """The de-normalised network outputs (6 tensors) of the feature components ``f`` (n_in tensors, one shape).

        A folded inference copy runs feature-major (``FoldedMLP.forward_fm``: the components are the
        rows of its input and the outputs its rows, with no transposing copy); otherwise the
        components are stacked into (…, n_in) rows as in ``predict``.
        """
        if isinstance(self.net, FoldedMLP):
            x = torch.stack(f, 0)
            return list(self.net.forward_fm(x.reshape(self.n_in, -1)).reshape(self.n_out, *x.shape[1:]).unbind(0))
        x = torch.stack(f, -1)
        out = self.out_norm.inverse(self.net(self.in_norm(x).reshape(-1, self.n_in)))
        return list(out.reshape(*x.shape[:-1], self.n_out).unbind(-1))

    def observed(self, x: torch.Tensor, noise: EstimateNoise, gen: torch.Generator, kinematics: bool = True
                 ) -> torch.Tensor:
        """States x (M, state_dim) as a controller with this estimate noise sees them (a new tensor).

        The noise of ``sim.effects.EstimateNoise`` (white, drawn from ``gen``) on the 13 kinematic values
        (position, attitude as q ⊗ exp(δθ), velocity, body rates) when ``kinematics``, and on every part
        of the history that was measured rather than commanded (``measured_history``).
        """
        std = {k: torch.tensor(getattr(noise, k), dtype=x.dtype) for k in ("pos", "att", "vel", "ang_vel")}

        def draw() -> torch.Tensor:
            return torch.randn((x.shape[0], 3), generator=gen, dtype=x.dtype)

        out = add_estimate_noise(x, std, draw) if kinematics else x.clone()
        for start, kind in self.measured_history():
            out[:, start:start + 3] += std[kind] * draw()
        return out

    def measured_history(self) -> list[tuple[int, str]]:
        """(first column, 'vel' | 'ang_vel') of each measured triple in the state's history (none here)."""
        return []

    def step(self, x: torch.Tensor, rpm: torch.Tensor) -> torch.Tensor:
        """Next state (…, 13): ``integrate`` of the ``predict``-ed output; no input checks."""
        return self.integrate(x, rpm, self.predict(x, rpm))

    def for_inference(self) -> LearnedModel:
        """A frozen copy for control: batch norm and normalisers folded into the linear layers.

        Folded by :func:`~quadmppi.models.folded.fold_mlp`: the same predictions to float32 rounding, several
        times faster on CPU. It cannot be trained or saved; train and save the original. A frozen copy returns
        itself.
        """
        if getattr(self, "frozen", False):
            return self
        fast = copy.deepcopy(self).eval()
        fast.net = fold_mlp(self.net.eval(), self.in_norm, self.out_norm)
        fast.in_norm, fast.out_norm = IdentityNorm(), IdentityNorm()
        fast.frozen = True
        return fast.requires_grad_(False)

    def train(self, mode: bool = True) -> LearnedModel:
        """``nn.Module.train``; refuses training mode on a frozen inference copy (ConfigError)."""
        if mode and getattr(self, "frozen", False):
            raise ConfigError("this is a frozen inference copy (for_inference()); train the original model")
        return super().train(mode)

    def fit_normalisers(self, x: torch.Tensor, rpm: torch.Tensor, x_next: torch.Tensor,
                        x_in: torch.Tensor | None = None) -> None:
        """Fit input and output normalisation on training transitions.

        The inputs' from ``x_in`` when given (the states as the network sees them, e.g. with estimate noise).
        """
        with torch.no_grad():
            self.in_norm.fit(self.features(x if x_in is None else x_in, rpm), self.norm_mode)
            self.out_norm.fit(self.targets(x, rpm, x_next), self.norm_mode)


class MLPPaper(LearnedModel):
    """The paper's model: world accelerations from attitude, velocities and RPM, integrated by eq. (1).

    Inputs [sin rpy, cos rpy, v_world, ω_world, rpm/MAX_RPM] (16), min–max scaled to [−1, 1];
    outputs world linear and angular accelerations, min–max scaled; next state by eq. (1) on
    [pos, rpy, v, ω_world] (explicit Euler, Euler angles advanced by ω_world·Δt).
    """

    n_in = 16
    norm_mode = "minmax"

    def features(self, x: torch.Tensor, rpm: torch.Tensor) -> torch.Tensor:
        """[sin rpy, cos rpy, v_world, ω_world, rpm/MAX_RPM] (…, 16)."""
        q = x[..., 3:7]
        rpy = rotations.quat_to_rpy(q)
        w_world = rotations.rotate(q, x[..., 10:13])
        return torch.cat([torch.sin(rpy), torch.cos(rpy), x[..., 7:10], w_world, rpm / self.params.max_rpm], -1)

    def targets(self, x: torch.Tensor, rpm: torch.Tensor, x_next: torch.Tensor) -> torch.Tensor:
        """World linear and angular accelerations (…, 6) by finite differences over Δt."""
        w0 = rotations.rotate(x[..., 3:7], x[..., 10:13])
        w1 = rotations.rotate(x_next[..., 3:7], x_next[..., 10:13])
        return torch.cat([x_next[..., 7:10] - x[..., 7:10], w1 - w0], -1) / self.dt

    def integrate(self, x: torch.Tensor, rpm: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
        """Eq. (1): explicit Euler on [pos, rpy, v, ω_world], Euler angles advanced by ω_world·Δt."""
        dt = self.dt
        q, v = x[..., 3:7], x[..., 7:10]
        rpy = rotations.quat_to_rpy(q)
        w_world = rotations.rotate(q, x[..., 10:13])
        pos = x[..., 0:3] + v * dt
        q1 = rotations.rpy_to_quat(rpy + w_world * dt)
        v1 = v + out[..., 0:3] * dt
        w1 = rotations.rotate_inverse(q1, w_world + out[..., 3:6] * dt)
        return torch.cat([pos, q1, v1, w1], -1)

    def step_soa(self, s: list[torch.Tensor], u: list[torch.Tensor]) -> list[torch.Tensor]:
        """``step`` on 13 component tensors (MPPI's layout): the same features, network and eq. (1)."""
        px, py, pz, qx, qy, qz, qw, vx, vy, vz, wx, wy, wz = s
        r = rotations.quat_to_matrix_parts(qx, qy, qz, qw)
        rpy = rotations.quat_to_rpy_parts(qx, qy, qz, qw)
        ww = [r[0] * wx + r[1] * wy + r[2] * wz, r[3] * wx + r[4] * wy + r[5] * wz,
              r[6] * wx + r[7] * wy + r[8] * wz]
        inv = 1.0 / self.params.max_rpm
        ax, ay, az, bx, by, bz = self.predict_soa([*[torch.sin(a) for a in rpy], *[torch.cos(a) for a in rpy],
                                                   vx, vy, vz, *ww, *[ui * inv for ui in u]])
        dt = self.dt
        q1 = rotations.rpy_to_quat_parts(*[a + w * dt for a, w in zip(rpy, ww, strict=True)])
        r1 = rotations.quat_to_matrix_parts(*q1)
        w1 = [ww[0] + bx * dt, ww[1] + by * dt, ww[2] + bz * dt]
        return [px + vx * dt, py + vy * dt, pz + vz * dt, *q1, vx + ax * dt, vy + ay * dt, vz + az * dt,
                r1[0] * w1[0] + r1[3] * w1[1] + r1[6] * w1[2], r1[1] * w1[0] + r1[4] * w1[1] + r1[7] * w1[2],
                r1[2] * w1[0] + r1[5] * w1[1] + r1[8] * w1[2]]


class MLPResidual(LearnedModel):
    """Improved model: acceleration = analytical + learned residual.

    Inputs (14), standardised per channel: body-frame gravity direction Rᵀe_z (continuous attitude,
    yaw-invariant), body-frame velocity, body rates, rpm/MAX_RPM, and a height feature
    0.1/(max(z, 0)+0.1) for ground proximity; with ``cfg.history`` = k also the k past commands
    /MAX_RPM carried in its state (the motors' lag and latency live there), with ``cfg.state_history`` = j
    the j last changes of velocity (rotated into today's body frame) and body rates, with ``cfg.motor_taus``
    (F time constants) F motor-speed estimates /MAX_RPM, the commands filtered by first-order motors
    (14 + 4k + 6j + 4F inputs), with ``cfg.estimate_drone`` the drone estimate ĉ and log P (16 more, updated by
    :meth:`observe`, held in rollouts; ``models.estimate``).
    Outputs: a residual linear acceleration in the body frame at t and a residual body angular
    acceleration, held over the step and integrated inside the analytical model's substeps (quaternion
    exponential map).
    """

    norm_mode = "standard"

    def __init__(self, cfg: MLPConfig, params: QuadParams | None = None) -> None:
        super().__init__(cfg, params)
        self.base = AnalyticalModel(self.params, substeps=cfg.substeps)
        self.n_cmd, self.n_motion, self.n_filter = 4 * cfg.history, 6 * cfg.state_history, 4 * len(cfg.motor_taus)
        self.n_est = 2 * len(DRAWS) if cfg.estimate_drone else 0
        self.n_motor = 4 if cfg.estimated_base else 0
        self.extra_dim = self.n_cmd + self.n_motion + self.n_filter + self.n_motor + self.n_est
        self.decays = tuple(math.exp(-self.dt / tau) for tau in cfg.motor_taus)
        self.observes = cfg.estimate_drone
        if cfg.estimated_base:
            self.base = AnalyticalModel(self.params, substeps=SUBSTEPS, effects=IDENTIFIED_EFFECTS)
        # φ sees the network's other inputs (its own estimate and the motor speeds integrated with it excluded)
        self.phi = DroneEstimator(self.n_phi_in) if cfg.estimate_drone else None

    @property
    def n_in(self) -> int:
        """Network inputs: 14, 4 per past command, 6 per past motion, 4 per motor estimate, 4 + 16 (see below).

        The last: an estimated base's motor speeds, the drone estimate.
        """
        return (14 + 4 * self.cfg.history + 6 * self.cfg.state_history + 4 * len(self.cfg.motor_taus)
                + 4 * self.cfg.estimated_base + (2 * len(DRAWS) if self.cfg.estimate_drone else 0))

    @property
    def n_phi_in(self) -> int:
        """φ's inputs: the first ``n_phi_in`` network inputs (all but the base's motor speeds and ĉ, log P)."""
        return self.n_in - self.n_est - 4 * self.cfg.estimated_base

    def measured_history(self) -> list[tuple[int, str]]:
        """The past motions: v_{t−i} at 13 + 4k + 6(i − 1), ω_{t−i} three columns after."""
        first = 13 + self.n_cmd
        return [(first + 6 * i + 3 * j, ("vel", "ang_vel")[j]) for i in range(self.cfg.state_history) for j in (0, 1)]

    def held_extra(self, extra: list[torch.Tensor], u: list[torch.Tensor]) -> list[torch.Tensor]:
        """Past commands u, motions kept, motor estimates and motor speeds settled at u, estimate kept (``held_extra``).

        The motor speeds: an estimated base's (``cfg.estimated_base``).
        """
        c, n = self.n_cmd, self.n_motion
        est = list(extra[len(extra) - self.n_est:]) if self.n_est else []
        return (list(u) * self.cfg.history + list(extra[c:c + n])
                + list(u) * (len(self.decays) + self.cfg.estimated_base)
                + est)

    def initial_extra(self, x: torch.Tensor) -> torch.Tensor:
        """A hover start: past commands and motor estimates at hover, past motions today's, the estimate the prior."""
        out = x.new_full((*x.shape[:-1], self.extra_dim), self.params.hover_rpm)
        if self.n_motion:
            out[..., self.n_cmd:self.n_cmd + self.n_motion] = x[..., 7:13].repeat(*([1] * (x.dim() - 1)),
                                                                                  self.cfg.state_history)
        if self.n_est:
            c = len(DRAWS)
            out[..., -2 * c:-c] = self.phi.prior_mean.to(out)
            out[..., -c:] = self.phi.prior_logp.to(out)
        return out

    def observe(self, x: torch.Tensor, rpm: torch.Tensor, extra: torch.Tensor) -> torch.Tensor:
        """``extra`` with the drone estimate updated by φ of this measured step's inputs (``models.estimate``).

        Without ``cfg.estimate_drone``: ``extra`` unchanged.
        """
        if not self.n_est:
            return extra
        c = len(DRAWS)
        z = self.features(x, rpm)[..., :self.n_phi_in]
        c_hat, logp = self.phi.update(x[..., -2 * c:-c], x[..., -c:], z)
        return torch.cat([extra[..., :-2 * c], c_hat, logp], -1)

    def _motion_changes(self, now: list[torch.Tensor], past: list[torch.Tensor],
                        rot_t: list[torch.Tensor]) -> list[torch.Tensor]:
        """The j changes [Rᵀ(v_{t−i} − v_{t−i−1}), ω_{t−i} − ω_{t−i−1}] (6j components).

        From today's v, ω (6) and the past motions (6j); ``rot_t`` is Rᵀ (9 components, row-major).
        """
        out, cur = [], now
        for i in range(self.cfg.state_history):
            prev = past[6 * i:6 * i + 6]
            d = [c - p for c, p in zip(cur, prev, strict=True)]
            out += [rot_t[3 * r] * d[0] + rot_t[3 * r + 1] * d[1] + rot_t[3 * r + 2] * d[2] for r in range(3)] + d[3:]
            cur = prev
        return out

    def _next_extra(self, now: list[torch.Tensor], extra: list[torch.Tensor], u: list[torch.Tensor],
                    feats: list[torch.Tensor] | None = None, motor: list[torch.Tensor] | None = None
                    ) -> list[torch.Tensor]:
        """The extra state after a step.

        u and the commands shifted, today's v, ω (6) and the motions shifted, each motor estimate
        m ← u + (m − u)·e^(−Δt/τ), an estimated base's motor speeds ``motor`` (4, from :meth:`_estimated_base_step`),
        the drone estimate held (:meth:`observe` updates it at measured steps).
        ``feats``: the step's network inputs (``step_soa``'s components; None from ``integrate``), for a subclass
        whose extra state is updated from them (unused here).
        """
        k, c, n = self.cfg.history, self.n_cmd, self.n_motion
        cmds = (list(u) + list(extra[:c - 4])) if k else []
        motion = (list(now) + list(extra[c:c + n - 6])) if n else []
        filt = [u[j] + (extra[c + n + 4 * i + j] - u[j]) * a for i, a in enumerate(self.decays) for j in range(4)]
        if self.n_motor and motor is None:
            raise ConfigError("an estimated base's motor speeds are stepped by _estimated_base_step; pass them as "
                              "motor")
        est = list(extra[c + n + self.n_filter + self.n_motor:]) if self.n_est else []
        return cmds + motion + filt + (list(motor) if self.n_motor else []) + est

    def _estimated_base_step(self, s: list[torch.Tensor], u: list[torch.Tensor], extra: list[torch.Tensor] | None
                         ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """The estimated base's control step (``cfg.estimated_base``): next 13 kinematic values and motor speeds ω̂ (4).

        From the full state ``s`` (state_dim components): ĉ's drone (clamped to ``IDENTIFIED_BOUNDS``), ω̂ and the
        last two commands, stepped by ``models.history.lagged_step`` (τ̂, a fractional latency d̂, no battery);
        ``extra`` (6) are added accelerations.
        """
        c, n = self.n_cmd, self.n_motion
        i = 13 + c + n + self.n_filter
        motor, est = s[i:i + 4], s[len(s) - self.n_est:]
        lo, hi = IDENTIFIED_BOUNDS["factor"]
        tau = torch.clamp(est[0], *IDENTIFIED_BOUNDS["tau_m_s"])
        d = torch.clamp(est[1], *IDENTIFIED_BOUNDS["latency_substeps"])
        drone = DroneFactors(*[torch.clamp(v, lo, hi) for v in est[2:6]], est[6], est[7])
        decay = torch.exp(-DT_CTRL / SUBSTEPS / tau)
        kin, motor, _ = lagged_step(self.base, s[:13], motor, u, s[13:17], s[17:21], decay, d, drone, extra=extra)
        return kin, motor

    def features(self, x: torch.Tensor, rpm: torch.Tensor) -> torch.Tensor:
        """The network inputs before normalisation (…, n_in).

        [Rᵀe_z, v_body, ω_body, rpm/MAX_RPM, 0.1/(max(z, 0)+0.1), past commands/MAX_RPM, motion changes, motor
        estimates/MAX_RPM, drone estimate ĉ and log P]. A subclass's further state between the motor estimates and
        the drone estimate is seen /MAX_RPM too.
        """
        rot = rotations.quat_to_matrix(x[..., 3:7])
        g_body = rot[..., 2, :]
        v_body = (x[..., 7:10].unsqueeze(-2) @ rot).squeeze(-2)
        height = 0.1 / (torch.clamp(x[..., 2:3], min=0.0) + 0.1)
        m = self.params.max_rpm
        c, n = self.n_cmd, self.n_motion
        parts = [g_body, v_body, x[..., 10:13], rpm / m, height, x[..., 13:13 + c] / m]
        if n:
            rot_t = list(rot.transpose(-1, -2).reshape(*rot.shape[:-2], 9).unbind(-1))
            ch = self._motion_changes(list(x[..., 7:13].unbind(-1)), list(x[..., 13 + c:13 + c + n].unbind(-1)),
                                      rot_t)
            parts.append(torch.stack(ch, -1))
        e = x.shape[-1] - self.n_est  # the motor estimates (and a subclass's further state) /MAX_RPM, then ĉ, log P
        if e > 13 + c + n:
            parts.append(x[..., 13 + c + n:e] / m)
        if self.n_est:
            parts.append(x[..., e:])
        return torch.cat(parts, -1)

    def targets(self, x: torch.Tensor, rpm: torch.Tensor, x_next: torch.Tensor) -> torch.Tensor:
        """Residual accelerations (…, 6) of x_next over the analytical step: linear (body frame at t), angular.

        The angular residual is in the body frame.
        """
        if self.n_motor:  # the estimated base steps from the whole state (its motor speeds, commands and ĉ)
            base_next = torch.stack(self._estimated_base_step(list(x.unbind(-1)), list(rpm.unbind(-1)), None)[0], -1)
        else:
            base_next = self.base.step(x[..., :13], rpm)
        x, x_next = x[..., :13], x_next[..., :13]
        rot = rotations.quat_to_matrix(x[..., 3:7])
        dv_world = (x_next[..., 7:10] - base_next[..., 7:10]) / self.dt
        dv_body = (dv_world.unsqueeze(-2) @ rot).squeeze(-2)
        dw = (x_next[..., 10:13] - base_next[..., 10:13]) / self.dt
        return torch.cat([dv_body, dw], -1)

    def integrate(self, x: torch.Tensor, rpm: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
        """The analytical step with the residual accelerations ``out`` added inside its substeps.

        The history shifts by one: ``rpm`` becomes u_{t−1}, today's v, ω the last motion.
        """
        rot = rotations.quat_to_matrix(x[..., 3:7])
        extra_acc = (rot @ out[..., 0:3].unsqueeze(-1)).squeeze(-1)
        motor = None
        if self.n_motor:
            kin, motor = self._estimated_base_step(list(x.unbind(-1)), list(rpm.to(x.dtype).unbind(-1)),
                                               list(torch.cat([extra_acc, out[..., 3:6]], -1).unbind(-1)))
            nxt = torch.stack(kin, -1)
        else:
            nxt = self.base.step(x[..., :13], rpm, extra_acc=extra_acc, extra_ang_acc=out[..., 3:6])
        if not self.extra_dim:
            return nxt
        ex = self._next_extra(list(x[..., 7:13].unbind(-1)), list(x[..., 13:].unbind(-1)),
                              list(rpm.to(nxt.dtype).unbind(-1)), **({"motor": motor} if self.n_motor else {}))
        return torch.cat([nxt, torch.stack(ex, -1)], -1)

    def step_soa(self, s: list[torch.Tensor], u: list[torch.Tensor]) -> list[torch.Tensor]:
        """The MPPI layout: features from the components, residual added inside the substeps."""
        px, py, pz, qx, qy, qz, qw, vx, vy, vz, wx, wy, wz = s[:13]
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotations.quat_to_matrix_parts(qx, qy, qz, qw)
        ubx, uby, ubz = r00 * vx + r10 * vy + r20 * vz, r01 * vx + r11 * vy + r21 * vz, r02 * vx + r12 * vy + r22 * vz
        inv = 1.0 / self.params.max_rpm
        height = 0.1 / (torch.clamp(pz, min=0.0) + 0.1)
        c, n = self.n_cmd, self.n_motion
        feats = [r20, r21, r22, ubx, uby, ubz, wx, wy, wz, u[0] * inv, u[1] * inv, u[2] * inv, u[3] * inv, height,
                 *[v * inv for v in s[13:13 + c]]]
        if n:
            feats += self._motion_changes(s[7:13], s[13 + c:13 + c + n], [r00, r10, r20, r01, r11, r21, r02, r12, r22])
        e = len(s) - self.n_est
        feats += [v * inv for v in s[13 + c + n:e]] + list(s[e:])
        ox, oy, oz, dx, dy, dz = self.predict_soa(feats)
        extra = [r00 * ox + r01 * oy + r02 * oz, r10 * ox + r11 * oy + r12 * oz, r20 * ox + r21 * oy + r22 * oz,
                 dx, dy, dz]
        if self.n_motor:
            kin, motor = self._estimated_base_step(s, u, extra)
            return kin + self._next_extra(s[7:13], s[13:], u, feats, motor)
        return self.base.step_soa(s[:13], u, extra) + self._next_extra(s[7:13], s[13:], u, feats)


def build_learned(kind: str, cfg: MLPConfig | None = None, params: QuadParams | None = None) -> LearnedModel:
    """A fresh (untrained) learned model of ``kind``."""
    cfg = cfg or MLPConfig.default(kind)
    if cfg.kind != kind:
        raise ConfigError(f"config kind={cfg.kind!r} does not match model {kind!r}")
    return (MLPPaper if kind == "mlp-paper" else MLPResidual)(cfg, params)
