"""Controllers as objects a user flies in any loop: ``reset`` to a batch of references, then ``command`` each step.

A :class:`Controller` tracks E trajectories with E drones at the control rate (48 Hz, ``DT_CTRL``)::

    ctrl.reset(state, trajectories)               # state: DroneState of the E drones at t = 0
    for k in range(n_steps):
        rpm = ctrl.command(state, k * DT_CTRL)    # (E, 4) RPM to hold from t_k to t_{k+1}
        state = my_simulator.step(rpm)

:class:`PIDTracker` is the cascaded PID (``quadmppi.control.pid``), :class:`MPPITracker` our MPPI with all of
its per-step work inside: the flatness plan re-solved for the estimated model error, the two error estimates
and their updates, the slopes along the horizon, the warm start. ``quadmppi.evaluation.evaluate`` flies
these objects and nothing else, so a loop written by a user gets its numbers bit for bit
(tests/test_tracker.py).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt
import torch

from quadmppi.control.error_estimate import ErrorEstimate, ReferencePlusTransient
from quadmppi.control.feedforward import FlatPlan, feedforward_rpm
from quadmppi.control.mppi import MPPI, MPPIConfig, RolloutModel
from quadmppi.control.pid import PIDController, PIDGains, default_gains
from quadmppi.control.quad import OBSERVED, SLOPED, quad_mppi
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, QuadParams, cf2x
from quadmppi.core.state import DroneState
from quadmppi.tasks.trajectories import Trajectory, reference, stack_samples

TAIL_S = 0.5
"""Default time (s) a controller tracks past the end of each trajectory: the end of its episode."""


@runtime_checkable
class Controller(Protocol):
    """What flies a batch of E drones along E trajectories at the control rate 1/DT_CTRL (48 Hz)."""

    params: QuadParams
    """The drone the controller believes it flies (mass, coefficients, motor limits)."""

    def reset(self, state: DroneState, trajectories: Sequence[Trajectory],
              end_s: npt.ArrayLike | None = None) -> None:
        """Start an episode of E = len(trajectories) drones at ``state`` (t = 0); ``end_s`` (E,) its ends (s)."""
        ...

    def command(self, state: DroneState, t: float) -> np.ndarray:
        """Motor speeds (E, 4) (RPM) to hold from t to t + DT_CTRL, given the measured ``state`` at t (s)."""
        ...

    @property
    def inner_loop(self) -> Callable[[DroneState], np.ndarray] | None:
        """A faster attitude loop between control steps (``Simulator.step(rpm, inner=...)``), or None."""
        ...


class _Episode:
    """The reference grid and step counter of one ``reset`` (shared by both trackers)."""

    def __init__(self, state: DroneState, trajectories: Sequence[Trajectory], end_s: npt.ArrayLike | None,
                 horizon: int) -> None:
        if not isinstance(state, DroneState):
            raise ConfigError(f"state must be a DroneState, got {type(state).__name__}")
        trajectories = list(trajectories)
        if not trajectories or not all(isinstance(tr, Trajectory) for tr in trajectories):
            raise ConfigError("trajectories must be a non-empty sequence of Trajectory (one per drone)")
        self.E = len(trajectories)
        if state.n != self.E:
            raise ConfigError(f"state holds {state.n} drones; trajectories has {self.E} (one per drone)")
        if end_s is None:
            ends = np.array([tr.duration + TAIL_S for tr in trajectories])
        else:
            ends = np.asarray(end_s, dtype=float).reshape(-1) if np.ndim(end_s) else np.full(self.E, float(end_s))
            if ends.shape != (self.E,) or not np.all(np.isfinite(ends)) or np.any(ends <= 0):
                raise ConfigError(f"end_s={end_s!r:.80} must be {self.E} finite times > 0 (s), one per trajectory, "
                                  "or None (each trajectory's duration + TAIL_S)")
        self.trajectories, self.end_s = trajectories, ends
        self.n_steps = int(np.ceil(ends.max() / DT_CTRL))
        """Control steps until the last episode ends."""
        self.times = np.arange(self.n_steps + 1 + horizon) * DT_CTRL
        self.next_k = 0

    def step_of(self, t: float) -> int:
        """The control step k of time t; ConfigError unless t = k·DT_CTRL is the step after the last one."""
        if isinstance(t, bool) or not isinstance(t, int | float | np.integer | np.floating) or not math.isfinite(t):
            raise ConfigError(f"t={t!r} must be a finite time (s)")
        k = round(float(t) / DT_CTRL)
        if abs(float(t) - k * DT_CTRL) > 1e-6:
            raise ConfigError(f"t={t!r} is not on the control grid k·DT_CTRL (DT_CTRL = 1/48 s)")
        if k != self.next_k:
            raise ConfigError(f"t={t!r} is step {k}; the controller expects step {self.next_k} "
                              f"(t = {self.next_k * DT_CTRL:.6g} s): call command once per step, in order, "
                              "and reset() to start again")
        self.next_k += 1
        return k


class PIDTracker:
    """The cascaded PID (:class:`~quadmppi.control.pid.PIDController`) tracking trajectories.

    Each step it commands the reference position, velocity, acceleration and yaw at t; past the reference grid
    (``end_s``) it holds the last sample. ``inner_hz`` (Hz, None: the 48 Hz cascade) runs the attitude loop
    faster: fly it with ``inner_loop`` at every physics substep.
    """

    def __init__(self, params: QuadParams | None = None, gains: PIDGains | None = None,
                 inner_hz: float | None = None) -> None:
        self.params = params or cf2x()
        self.gains = gains or default_gains(inner_hz)
        self.inner_hz = inner_hz
        self._pid: PIDController | None = None
        self._episode: _Episode | None = None

    def reset(self, state: DroneState, trajectories: Sequence[Trajectory],
              end_s: npt.ArrayLike | None = None) -> None:
        """Start an episode: fresh integrals, the references sampled on the control grid up to ``end_s``."""
        self._episode = ep = _Episode(state, trajectories, end_s, 0)
        self._pid = PIDController(ep.E, self.params, self.gains, inner_hz=self.inner_hz)
        self._ref = stack_samples(ep.trajectories, ep.times)  # (S+1, E, ·)

    def command(self, state: DroneState, t: float) -> np.ndarray:
        """Motor speeds (E, 4) (RPM) for the measured ``state`` at step t (s) of the control grid."""
        if self._episode is None or self._pid is None:
            raise ConfigError("call reset(state, trajectories) before command")
        k = min(self._episode.step_of(t), len(self._episode.times) - 1)
        r = self._ref
        return self._pid.compute(state, r.pos[k], r.vel[k], r.acc[k], r.yaw[k])

    @property
    def inner_loop(self) -> Callable[[DroneState], np.ndarray] | None:
        """The PID's attitude loop with ``inner_hz`` (after ``reset``), else None."""
        return None if self._pid is None else self._pid.inner_loop


class MPPITracker:
    """Our MPPI tracking trajectories, with every per-step step of its configuration inside.

    ``model`` is MPPI's rollout model (bound to the drones it flies: ``DynamicsModel.for_drones``), ``cfg``
    its settings (default the paper's plain form; :data:`~quadmppi.control.quad.EXTENDED_MPPI` is ours), ``q``
    the Q of the eq. (3) cost, ``params`` the drone (motor limits, hover, the feed-forward's physics).
    ``seeds`` (E): episode e draws MPPI's sampling noise from seeds[e] (default cfg.seed + e).

    With ``cfg.nominal='feedforward'`` and ``cfg.error_gain`` > 0 each step: MPPI's own model-error estimate is
    updated from the measured state; a second estimate, of the world's departure from the analytical physics
    (plus, for a model with a history, its predicted motor transient), shifts the flatness plan: the reference
    attitude, body rates and feed-forward are re-solved for it (with ``cfg.error_slope``, varying along the
    horizon with the velocity). An episode whose end (``end_s``) has passed, or whose drone has crashed, is
    dropped from MPPI's batch and gets hover RPM. ``step_ms`` records the wall time of each step in which the
    whole batch flew; ``nonfinite`` the rollout samples with a NaN/inf cost, per episode.
    """

    def __init__(self, model: RolloutModel, cfg: MPPIConfig | None = None,
                 q: str | npt.ArrayLike = "controlled", params: QuadParams | None = None, device: str = "cpu",
                 compile: bool = False, seeds: Sequence[int] | None = None) -> None:
        self.model, self.cfg, self.q = model, cfg or MPPIConfig(), q
        self.params = params or cf2x()
        self.device, self.compile, self.seeds = device, compile, None if seeds is None else [int(s) for s in seeds]
        self.mppi: MPPI | None = None
        self.step_ms: list[float] = []
        self._episode: _Episode | None = None

    @property
    def inner_loop(self) -> None:
        """None: MPPI commands once per control step."""
        return None

    def reset(self, state: DroneState, trajectories: Sequence[Trajectory],
              end_s: npt.ArrayLike | None = None) -> None:
        """Start an episode: a fresh MPPI (warm start, noise seeds), plan and estimates for these trajectories."""
        cfg, p = self.cfg, self.params
        horizon = cfg.T
        self._episode = ep = _Episode(state, trajectories, end_s, horizon)
        E, times = ep.E, ep.times
        seeds = [cfg.seed + i for i in range(E)] if self.seeds is None else self.seeds
        if len(seeds) != E:
            raise ConfigError(f"seeds has {len(seeds)} entries; the episode flies {E} drones (one seed each)")
        ref = np.stack([reference(tr, times) for tr in ep.trajectories], axis=1)  # (S+1+T, E, 12)
        self._ref = ref
        self.mppi = mppi = quad_mppi(self.model, cfg, q=self.q, params=p, n_episodes=E, device=self.device,
                                     compile=self.compile, seeds=seeds)
        self._ref_t = torch.as_tensor(np.swapaxes(ref, 0, 1), dtype=torch.float32, device=self.device)
        self._ff_t = None  # feed-forward RPM of every control step (E, S+T, 4), for cfg.nominal='feedforward'
        self._plan = None  # with the model-error estimate on: reference attitude and feed-forward re-solved per step
        if cfg.nominal == "feedforward" and cfg.error_gain:
            self._plan = FlatPlan(ep.trajectories, times, p)
            # the feed-forward inverts the analytical physics, so its correction is the world's departure from
            # *that* model (for MPPI's own model, e.g. an oracle, MPPI keeps its own estimate for the rollouts)
            # (a model with a history predicts the motors' transient, which the lag-free feed-forward must not
            # take for a disturbance: ReferencePlusTransient)
            from quadmppi.models.analytical import AnalyticalModel

            ff_ref = AnalyticalModel(p)
            self._ff_est = ErrorEstimate(ReferencePlusTransient(ff_ref, mppi.model) if mppi.extra_dim else ff_ref,
                                         OBSERVED, cfg.error_gain, E, slope=cfg.error_slope, sloped=SLOPED,
                                         gain_min=cfg.error_gain_min)
            # where MPPI's own model is that analytical model, its estimate is the same numbers: read it, once
            self._shared = same_physics(mppi.model, ff_ref)
            self._obs_ref = [i - 1 for i in OBSERVED]  # the observed state components' columns of the reference rows
        elif cfg.nominal == "feedforward":
            ff = feedforward_rpm(ep.trajectories, times[:-1], p)
            self._ff_t = torch.as_tensor(np.swapaxes(ff, 0, 1), dtype=torch.float32, device=self.device)
        self._hover = np.full((E, 4), p.hover_rpm)
        self._active = np.arange(E)  # the episodes MPPI still controls, in batch order
        self._nonfinite = np.zeros(E, dtype=np.int64)  # rollout samples with a NaN/inf cost, per episode
        self.step_ms = []

    @property
    def nonfinite(self) -> np.ndarray:
        """Rollout samples with a NaN/inf cost so far, per episode (E,)."""
        if self.mppi is None or self._episode is None:
            raise ConfigError("call reset(state, trajectories) first")
        out = self._nonfinite.copy()
        if len(self._active):
            out[self._active] = self.mppi.nonfinite.numpy()
        return out

    def command(self, state: DroneState, t: float) -> np.ndarray:
        """Motor speeds (E, 4) (RPM) for the measured ``state`` at step t (s) of the control grid."""
        if self._episode is None or self.mppi is None:
            raise ConfigError("call reset(state, trajectories) before command")
        k = self._episode.step_of(t)
        with torch.inference_mode():
            return self._command(state, k)

    def _command(self, state: DroneState, k: int) -> np.ndarray:
        ep, mppi, cfg, horizon = self._episode, self.mppi, self.cfg, self.cfg.T
        assert ep is not None and mppi is not None
        active = self._active
        # step k moves the state to t_{k+1}; an episode whose window ended before that hovers on, and MPPI
        # drops it from its batch, as it drops a crashed one (frozen by the simulator, whatever it is sent)
        keep = (ep.end_s[active] >= (k + 1) * DT_CTRL - 1e-9) & ~state.crashed[active]
        if not keep.all():
            self._nonfinite[active[~keep]] = mppi.nonfinite[torch.as_tensor(~keep)].numpy()
            self._active = active = active[keep]
            if len(active):
                mppi.retain_episodes(np.flatnonzero(keep))
        rpm = self._hover.copy()
        if not len(active):
            return rpm
        t0 = time.perf_counter()
        now = state.as_array()[active]  # (n, 13)
        x = torch.as_tensor(now, dtype=torch.float32)
        if self._plan is not None:
            own = mppi.update_estimate(x)
            est = own if self._shared else self._ff_est.update(x, active)
            d = est.T.numpy().astype(np.float64) / DT_CTRL  # (n, 6) m/s², rad/s²
            if cfg.error_slope:  # along the reference: d + c·(z_ref(t) − z now), (n, T, 6)
                c = (mppi.slope.slope if self._shared else self._ff_est.slopes(active)).T.numpy().astype(np.float64)
                c = c / DT_CTRL
                z_ref = np.swapaxes(self._ref[k:k + horizon, active][..., self._obs_ref], 0, 1)
                z_now = now[:, OBSERVED]
                d = d[:, None] + c[:, None] * (z_ref - z_now[:, None])
            r_np, ff_np = self._plan.window(k, horizon, active, d[..., :3], d[..., 3:])
            r_k, u_ff = (torch.as_tensor(a, dtype=torch.float32, device=self.device) for a in (r_np, ff_np))
        else:
            sel = torch.as_tensor(active)
            r_k = self._ref_t[sel, k + 1:k + 1 + horizon]
            u_ff = None if self._ff_t is None else self._ff_t[sel, k:k + horizon]
        scale = None
        if cfg.sigma_floor < 1.0:  # exploration that follows the position error (MPPIConfig.sigma_floor)
            e = np.linalg.norm(now[:, :3] - self._ref[k, active, :3], axis=-1)
            scale = cfg.sigma_floor + (1.0 - cfg.sigma_floor) * np.minimum(1.0, e / cfg.sigma_full_error)
        rpm[active] = mppi.command(x, r_k, u_ff, sigma_scale=scale)
        if self._plan is not None and not self._shared:
            self._ff_est.applied(mppi.last_state if mppi.extra_dim else x, rpm[active], active)
        if len(active) == ep.E:
            self.step_ms.append((time.perf_counter() - t0) * 1e3)
        return rpm


def same_physics(model: object, reference: object) -> bool:
    """Whether ``model`` computes exactly what the plain analytical ``reference`` does.

    Same class, drone and substeps; no effects, wind or history: then their one-step predictions, and so their error
    estimates, are the same bits.
    """
    from quadmppi.models.analytical import AnalyticalModel

    return (type(model) is AnalyticalModel and type(reference) is AnalyticalModel
            and model.params == reference.params and model.substeps == reference.substeps
            and model.effects == reference.effects == () and model.wind is None and reference.wind is None
            and not getattr(model, "extra_dim", 0))


def make_controller(controller: str, model: RolloutModel | None = None, **kw: object) -> PIDTracker | MPPITracker:
    """A controller by name: 'pid' or 'mppi'.

    'pid': :class:`PIDTracker` (``kw``: params, gains, inner_hz); 'mppi': :class:`MPPITracker` over ``model``
    (``kw``: cfg, q, params, device, compile, seeds).
    """
    if controller == "pid":
        if model is not None:
            raise ConfigError("controller='pid' takes no dynamics model (model must be None)")
        return PIDTracker(**kw)  # type: ignore[arg-type]
    if controller == "mppi":
        if model is None:
            raise ConfigError("controller='mppi' needs a dynamics model")
        return MPPITracker(model, **kw)  # type: ignore[arg-type]
    raise ConfigError(f"controller={controller!r} unknown; allowed: ('pid', 'mppi')")
