"""The model-error estimate of MPPI: how far a dynamics model's one-step prediction is off, per drone.

After each control step the measured state is compared with the model's prediction from the last state and
command; the low-passed error d (``MPPIConfig.error_gain``) and, optionally, its slope along the velocity
(``MPPIConfig.error_slope``, :class:`SlopeEstimate`) are added to every rollout step, so a constant or slowly
varying model error (an unmodelled drag, a wrong mass) is cancelled the way a PID's integral cancels it.
:class:`ErrorEstimate` runs the same estimate outside MPPI (the feed-forward's), and
:class:`ReferencePlusTransient` is the model it compares with when MPPI's model carries a history.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch

from quadmppi.core.errors import ConfigError

if TYPE_CHECKING:
    from quadmppi.control.mppi import RolloutModel


def one_step(model: RolloutModel, x: torch.Tensor, u: torch.Tensor) -> list[torch.Tensor]:
    """The model's next state as component tensors (N,) from states x (N, n_x) and controls u (N, n_u)."""
    return [c[:, 0] for c in model.step_soa([c[:, None] for c in x.unbind(1)], [c[:, None] for c in u.unbind(1)])]


def blend_error(d: torch.Tensor, err: torch.Tensor, ok: torch.Tensor, gain: float) -> torch.Tensor:
    """(1 − gain)·d + gain·err (n_obs, N) for the one-step errors ``err`` of :func:`observed_error`.

    A drone outside ``ok`` (N,) (its prediction not finite — a crash, a diverging model — or not measured) keeps d.
    """
    return torch.where(ok, (1.0 - gain) * d + gain * err, d)


GAIN_CANDIDATES = 5
"""Gains a :class:`GainBank` runs side by side: geometric from the largest to the smallest."""
GAIN_HORIZON = 8
"""Control steps ahead on which each candidate's estimate is scored (≈ half MPPI's horizon, which holds d)."""
GAIN_MEMORY = 0.02
"""Forgetting rate per step of the candidates' scores (memory ≈ 50 steps ≈ 1 s)."""


def gain_candidates(largest: float, smallest: float) -> tuple[float, ...]:
    """:data:`GAIN_CANDIDATES` gains from ``largest`` down to ``smallest``, geometrically spaced."""
    if not 0.0 < smallest <= largest < 1.0:
        raise ConfigError(f"gains must satisfy 0 < smallest={smallest!r} ≤ largest={largest!r} < 1")
    return tuple(float(g) for g in np.geomspace(largest, smallest, GAIN_CANDIDATES))


class GainBank:
    """The model-error estimate with its gain chosen online: the candidate that predicts the coming errors best.

    Every candidate gain β_j low-passes the one-step errors as :func:`blend_error` does. Each estimate is kept for
    :data:`GAIN_HORIZON` steps and scored against the errors that follow it, (e_{k+h} − d_j,k)² for h = 1 … H,
    exponentially forgotten at :data:`GAIN_MEMORY`; per observed component and drone the estimate is the best
    scored candidate's. Where the errors are measurement noise a small gain wins (its estimate averages the noise
    away); where they are a disturbance that persists, a large one (it follows it sooner). Before any score exists,
    and on ties, the largest gain's (the first candidate). Shapes: d (n_obs, N); drones are addressed by index.
    """

    def __init__(self, gains: Sequence[float], n_obs: int, n: int, device: torch.device | str = "cpu",
                 dtype: torch.dtype = torch.float32) -> None:
        if not gains or any(not 0.0 < g < 1.0 for g in gains):
            raise ConfigError(f"gains={tuple(gains)!r} must be one or more numbers in (0, 1)")
        G, H = len(gains), GAIN_HORIZON
        self.gains = torch.as_tensor([float(g) for g in gains], dtype=dtype, device=device)[:, None, None]
        self.candidates = torch.zeros(G, n_obs, n, dtype=dtype, device=device)  # each gain's estimate
        self.past = torch.zeros(H, G, n_obs, n, dtype=dtype, device=device)  # [h − 1]: the estimates h steps ago
        self.score = torch.zeros(G, n_obs, n, dtype=dtype, device=device)
        self.count = torch.zeros(n, dtype=torch.int64, device=device)  # updates seen per drone (capped at H)
        self.d = torch.zeros(n_obs, n, dtype=dtype, device=device)

    def update(self, err: torch.Tensor, ok: torch.Tensor, sel: torch.Tensor | None = None) -> torch.Tensor:
        """One step's errors (n_obs, n) of drones ``sel`` (indices; None: all N, in order); their estimates.

        Drones where ``ok`` (n,) is False keep their state.
        """
        idx = slice(None) if sel is None else sel
        cand, past, score, count = (self.candidates[:, :, idx], self.past[:, :, :, idx], self.score[:, :, idx],
                                    self.count[idx])
        H = past.shape[0]
        # score the estimates of the last H steps on this error (only those that exist)
        have = (torch.arange(1, H + 1, device=count.device)[:, None] <= count[None, :])[:, None, None, :]  # (H,1,1,n)
        sq = torch.where(have, (err[None, None] - past) ** 2, torch.zeros_like(past)).sum(0)
        n_have = have.sum(0).clamp(min=1)
        new_score = torch.where((count > 0)[None, None], (1 - GAIN_MEMORY) * score + GAIN_MEMORY * sq / n_have, score)
        new_cand = (1.0 - self.gains) * cand + self.gains * err[None]
        new_past = torch.cat([new_cand[None], past[:-1]], 0)
        keep = ok[None, None]
        cand = torch.where(keep, new_cand, cand)
        past = torch.where(keep[None], new_past, past)
        score = torch.where(keep, new_score, score)
        count = torch.where(ok, (count + 1).clamp(max=H), count)
        best = score.argmin(0, keepdim=True)  # (1, n_obs, n): ties → the first, the largest gain
        d = cand.gather(0, best)[0]
        if sel is None:
            self.candidates, self.past, self.score, self.count, self.d = cand, past, score, count, d
        else:
            self.candidates[:, :, sel], self.past[:, :, :, sel], self.score[:, :, sel] = cand, past, score
            self.count[sel], self.d[:, sel] = count, d
        return d

    @property
    def gain(self) -> torch.Tensor:
        """The gain in use (n_obs, N) per component and drone."""
        return self.gains[:, 0, 0][self.score.argmin(0)]

    def select(self, sel: torch.Tensor) -> None:
        """Keep the drones ``sel`` (indices) only."""
        self.candidates, self.past = self.candidates[:, :, sel].contiguous(), self.past[:, :, :, sel].contiguous()
        self.score, self.count = self.score[:, :, sel].contiguous(), self.count[sel]
        self.d = self.d[:, sel].contiguous()


SLOPE_RIDGE = 0.05
"""Ridge added to var(z) in the estimate's slope regression ((m/s)² for velocities, (rad/s)² for body rates):
a component that varied by less than ≈ 0.2 m/s (rad/s) within the regression's memory gets a slope near 0."""
SLOPE_MIN = -0.2
"""The steepest slope allowed (per control step: an error of −20 % of the component's departure per step)."""


class SlopeEstimate:
    """How the one-step model error changes with the state: e ≈ a + c·z per observed component and drone.

    An exponentially forgotten regression (rate γ per step) of the error e on the component's own value z
    at the step's start; ``slope`` c = cov(z, e) / (var(z) + :data:`SLOPE_RIDGE`), clipped to
    [:data:`SLOPE_MIN`, 0]: a damping or drag the model lacks removes energy, so only c ≤ 0 is believed.
    A drone's first update only sets its means. Shapes (n_obs, N); ``active`` (n_obs,): the components whose
    slope is used (the others' slope is 0; default all).
    """

    def __init__(self, rate: float, n_obs: int, n: int, device: torch.device | str = "cpu",
                 dtype: torch.dtype = torch.float32, active: Sequence[bool] | None = None) -> None:
        if not 0.0 < rate < 1.0:
            raise ConfigError(f"rate={rate!r} must be in (0, 1) (the regression's forgetting per step)")
        if active is not None and len(active) != n_obs:
            raise ConfigError(f"active has {len(active)} entries for {n_obs} observed components")
        self.rate = float(rate)
        self.active = torch.as_tensor([True] * n_obs if active is None else [bool(a) for a in active],
                                      device=device)[:, None]
        self.stats = torch.zeros(4, n_obs, n, dtype=dtype, device=device)  # mean z, mean e, var z, cov(z, e)
        self.started = torch.zeros(n, dtype=torch.bool, device=device)

    def update(self, z: torch.Tensor, e: torch.Tensor, ok: torch.Tensor, sel: torch.Tensor | None = None) -> None:
        """One step's values z and errors e (n_obs, n) of drones ``sel`` (indices; None: all N, in order).

        Drones where ``ok`` (n,) is False keep their state.
        """
        stats, started = (self.stats, self.started) if sel is None else (self.stats[:, :, sel], self.started[sel])
        g = self.rate
        mz, me, vz, cze = stats
        dz, de = z - mz, e - me
        new = torch.stack([mz + g * dz, me + g * de, (1 - g) * (vz + g * dz * dz), (1 - g) * (cze + g * dz * de)])
        new = torch.where(started, new, torch.stack([z, e, torch.zeros_like(z), torch.zeros_like(z)]))
        stats, started = torch.where(ok, new, stats), started | ok
        if sel is None:
            self.stats, self.started = stats, started
        else:
            self.stats[:, :, sel], self.started[sel] = stats, started

    @property
    def slope(self) -> torch.Tensor:
        """The slopes c (n_obs, N), per control step (0 on inactive components)."""
        c = torch.clamp(self.stats[3] / (self.stats[2] + SLOPE_RIDGE), SLOPE_MIN, 0.0)
        return torch.where(self.active, c, torch.zeros_like(c))

    def select(self, sel: torch.Tensor) -> None:
        """Keep the drones ``sel`` (indices) only."""
        self.stats, self.started = self.stats[:, :, sel].contiguous(), self.started[sel]


def sloped_mask(observe: Sequence[int], sloped: Sequence[int] | None) -> list[bool]:
    """Which of the ``observe`` components get a slope: those in ``sloped`` (state indices; None: all)."""
    if sloped is None:
        return [True] * len(observe)
    want = {int(i) for i in sloped}
    extra = sorted(want - set(observe))
    if extra:
        raise ConfigError(f"sloped={list(sloped)} must be observed components; {extra} are not in "
                          f"observe={list(observe)}")
    return [i in want for i in observe]


def observed_error(x: torch.Tensor, pred: list[torch.Tensor], observe: Sequence[int]
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """The one-step error x − pred on the ``observe`` components (n_obs, N) and where it is finite (N,)."""
    err = torch.stack([x[:, i] - pred[i] for i in observe], 0)
    return err, torch.isfinite(err).all(0)


class ReferencePlusTransient:
    """A reference model plus the transient a history model predicts: f_ref(x, u) + f(x̃, u) − f(hold(x̃, u), u).

    What the feed-forward's error estimate compares each step with when MPPI's model carries a history
    (motor speeds, past commands): the feed-forward inverts the lag-free ``reference`` (the analytical model),
    so the motors' transient — which ``model`` predicts and MPPI's rollouts handle — must not enter its
    estimate as a disturbance. ``hold`` is ``model.held_extra``: the extra state after u had been held long.
    For states x̃ (13 + extra_dim components) and 4 commands; returns 13 components.
    """

    def __init__(self, reference: RolloutModel, model: RolloutModel) -> None:
        if not getattr(model, "extra_dim", 0):
            raise ConfigError(f"ReferencePlusTransient needs a model with a history (extra_dim > 0); "
                              f"{getattr(model, 'name', type(model).__name__)!r} has extra_dim="
                              f"{getattr(model, 'extra_dim', 0)} (a Markov model: use its plain ErrorEstimate)")
        self.reference, self.model = reference, model

    def step_soa(self, s: list[torch.Tensor], u: list[torch.Tensor]) -> list[torch.Tensor]:
        """The 13 kinematic components of f_ref(x, u) + f(x̃, u) − f(hold(x̃, u), u)."""
        kin = list(s[:13])
        ref = self.reference.step_soa(kin, u)
        now = self.model.step_soa(list(s), u)
        held = self.model.step_soa(kin + list(self.model.held_extra(s[13:], u)), u)
        return [ref[i] + now[i] - held[i] for i in range(13)]


class ErrorEstimate:
    """The low-passed one-step error of a model on some state components, for N drones.

    d ← (1 − β)·d + β·(x − f(x_prev, u_prev)) on the ``observe`` components, per drone (with ``gain_min``, β chosen
    online in [gain_min, gain] by a :class:`GainBank`); a drone whose prediction is not finite keeps its estimate;
    with ``slope`` > 0 a :class:`SlopeEstimate` of the ``sloped`` components runs beside it (``slopes``).
    ``applied`` records the state a command was computed at and the command; ``update`` measures the next state.
    Drones are addressed by index (a batch may shrink as episodes end).
    """

    def __init__(self, model: RolloutModel, observe: Sequence[int], gain: float, n: int, slope: float = 0.0,
                 sloped: Sequence[int] | None = None, gain_min: float | None = None) -> None:
        if not 0.0 < gain < 1.0:
            raise ConfigError(f"gain={gain!r} must be in (0, 1)")
        self.model, self.observe, self.gain = model, [int(i) for i in observe], float(gain)
        self.d = torch.zeros(len(self.observe), n)
        # with gain_min the gain is chosen online in [gain_min, gain] (MPPIConfig.error_gain_min)
        self.bank = (GainBank(gain_candidates(self.gain, gain_min), len(self.observe), n)
                     if gain_min is not None else None)
        # with slope > 0 also how the error changes with the ``sloped`` components (MPPIConfig.error_slope)
        self.slope = (SlopeEstimate(slope, len(self.observe), n, active=sloped_mask(self.observe, sloped))
                      if slope else None)
        self._x: torch.Tensor | None = None  # (n, n_x) and (n, n_u), sized by the first ``applied``
        self._u: torch.Tensor | None = None
        self._seen = torch.zeros(n, dtype=torch.bool)

    def applied(self, x: torch.Tensor, u: np.ndarray | torch.Tensor, idx: np.ndarray) -> None:
        """Drones ``idx`` got commands u (n, n_u) at states x (n, ≥ 13)."""
        x = torch.as_tensor(x, dtype=torch.float32)
        u = torch.as_tensor(u, dtype=torch.float32)
        if self._x is None:
            self._x = torch.zeros(self.d.shape[1], x.shape[1])
            self._u = torch.zeros(self.d.shape[1], u.shape[1])
        sel = torch.as_tensor(idx)
        self._x[sel], self._u[sel], self._seen[sel] = x, u, True

    def update(self, x: torch.Tensor, idx: np.ndarray) -> torch.Tensor:
        """Measure the states x (n, ≥ 13) of drones ``idx``; their estimates (n_obs, n)."""
        sel = torch.as_tensor(idx)
        seen = self._seen[sel]
        if seen.any():
            pred = one_step(self.model, self._x[sel], self._u[sel])
            err, ok = observed_error(x, pred, self.observe)
            if self.bank is not None:
                self.d[:, sel] = self.bank.update(err, ok & seen, sel)
            else:
                self.d[:, sel] = blend_error(self.d[:, sel], err, ok & seen, self.gain)
            if self.slope is not None:
                self.slope.update(self._x[sel][:, self.observe].T, err, ok & seen, sel)
        return self.d[:, sel]

    def slopes(self, idx: np.ndarray) -> torch.Tensor:
        """The slopes c (n_obs, n) of drones ``idx`` (zeros without a slope regression)."""
        sel = torch.as_tensor(idx)
        if self.slope is None:
            return torch.zeros(len(self.observe), len(sel))
        return self.slope.slope[:, sel]
