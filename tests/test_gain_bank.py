"""The model-error estimate with its gain chosen online (GainBank) and the exploration that follows the error."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from quadmppi.control import quad_mppi
from quadmppi.control.error_estimate import GAIN_CANDIDATES, ErrorEstimate, GainBank, blend_error, gain_candidates
from quadmppi.control.mppi import MPPIConfig
from quadmppi.control.quad import OBSERVED
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import cf2x
from quadmppi.models.analytical import AnalyticalModel

P = cf2x()
GAINS = gain_candidates(0.5, 0.05)


def run_bank(errors: np.ndarray, gains=GAINS) -> tuple[np.ndarray, np.ndarray]:
    """Feed a (steps, n_obs, n) error sequence; the estimates (steps, n_obs, n) and the final gains in use."""
    bank = GainBank(gains, errors.shape[1], errors.shape[2], dtype=torch.float64)
    ok = torch.ones(errors.shape[2], dtype=torch.bool)
    out = [bank.update(torch.as_tensor(e), ok).clone().numpy() for e in errors]
    return np.array(out), bank.gain.numpy()


def test_candidates_are_geometric_from_the_largest_to_the_smallest():
    np.testing.assert_allclose(GAINS, 0.5 * 0.1 ** (np.arange(GAIN_CANDIDATES) / (GAIN_CANDIDATES - 1)))
    assert GAINS[0] == pytest.approx(0.5) and GAINS[-1] == pytest.approx(0.05)
    for bad in ((0.5, 0.0), (0.1, 0.5), (1.0, 0.5)):
        with pytest.raises(ConfigError, match="smallest"):
            gain_candidates(*bad)
    with pytest.raises(ConfigError, match="gains="):
        GainBank((0.5, 1.2), 1, 1)


def test_white_noise_gets_the_smallest_gain_and_its_variance():
    # errors that are pure measurement noise: the best predictor of the next ones is their mean (0), which the
    # smallest gain comes closest to; an EMA of white noise of variance s² with gain β has variance β/(2 − β)·s²
    rng = np.random.default_rng(0)
    err = rng.normal(0.0, 0.01, (4000, 2, 3))
    d, gain = run_bank(err)
    np.testing.assert_allclose(gain, GAINS[-1])
    var = d[1000:].var()
    beta = GAINS[-1]
    assert var == pytest.approx(beta / (2 - beta) * 1e-4, rel=0.15)
    assert var < 0.2 * (0.5 / 1.5 * 1e-4)  # a fixed β 0.5 keeps a third of the noise's variance


def test_a_persisting_disturbance_gets_the_largest_gain():
    # a random walk (a disturbance that persists): the last error predicts the next best, the largest gain wins
    rng = np.random.default_rng(1)
    err = np.cumsum(rng.normal(0.0, 0.01, (2000, 2, 3)), axis=0)
    _, gain = run_bank(err)
    np.testing.assert_allclose(gain, GAINS[0])


def test_before_any_score_and_on_ties_the_largest_gain_and_ok_false_keeps_the_state():
    bank = GainBank(GAINS, 2, 3)
    e = torch.tensor([[1.0, 2.0, 3.0], [-1.0, 0.0, 0.5]])
    d = bank.update(e, torch.ones(3, dtype=torch.bool))
    torch.testing.assert_close(d, blend_error(torch.zeros(2, 3), e, torch.ones(3, dtype=torch.bool), GAINS[0]))
    before = [t.clone() for t in (bank.candidates, bank.past, bank.score, bank.count, bank.d)]
    d2 = bank.update(torch.full((2, 3), 9.0), torch.tensor([False, False, False]))
    torch.testing.assert_close(d2, d)
    for a, b in zip(before, (bank.candidates, bank.past, bank.score, bank.count, bank.d), strict=True):
        torch.testing.assert_close(a, b)
    # errors of zero: every candidate predicts them exactly, the scores tie, the largest gain is the one in use
    bank = GainBank(GAINS, 1, 1)
    for _ in range(3):
        bank.update(torch.zeros(1, 1), torch.ones(1, dtype=torch.bool))
    assert float(bank.gain) == pytest.approx(GAINS[0])


def test_drones_by_index_match_a_bank_of_that_drone_alone_and_select_keeps_them():
    rng = np.random.default_rng(2)
    err = torch.as_tensor(rng.normal(0.0, 0.01, (60, 2, 3)), dtype=torch.float32)
    ok = torch.ones(3, dtype=torch.bool)
    full, alone = GainBank(GAINS, 2, 3), GainBank(GAINS, 2, 1)
    for k in range(60):
        full.update(err[k][:, [0, 2]], ok[:2], torch.tensor([0, 2]))  # drone 1 is not flown
        alone.update(err[k][:, [2]], ok[:1])
    torch.testing.assert_close(full.d[:, [2]], alone.d)
    torch.testing.assert_close(full.score[:, :, [2]], alone.score)
    assert torch.equal(full.d[:, 1], torch.zeros(2)) and int(full.count[1]) == 0
    full.select(torch.tensor([2]))
    torch.testing.assert_close(full.d, alone.d)
    torch.testing.assert_close(full.update(err[0][:, [2]], ok[:1]), alone.update(err[0][:, [2]], ok[:1]))


def test_mppi_and_the_feedforward_estimate_use_the_bank_with_gain_min():
    cfg = MPPIConfig(K=8, T=4, ess=None, error_gain=0.5, error_gain_min=0.05, nominal="plain")
    m = quad_mppi(AnalyticalModel(P), cfg, n_episodes=2)
    assert m.gain_bank is not None and m.gain_bank.gains.numel() == GAIN_CANDIDATES
    assert quad_mppi(AnalyticalModel(P), MPPIConfig(error_gain=0.5), n_episodes=2).gain_bank is None
    m.retain_episodes([1])
    assert m.gain_bank.d.shape == (len(OBSERVED), 1)
    est = ErrorEstimate(AnalyticalModel(P), OBSERVED, 0.5, 3, gain_min=0.05)
    assert est.bank is not None and ErrorEstimate(AnalyticalModel(P), OBSERVED, 0.5, 3).bank is None


def test_options_are_checked_naming_the_field():
    for kw, field in (({"error_gain": 0.2, "error_gain_min": 0.3}, "error_gain_min"),
                      ({"error_gain": 0.2, "error_gain_min": 0.0}, "error_gain_min"),
                      ({"sigma_floor": 0.0}, "sigma_floor"), ({"sigma_floor": 1.5}, "sigma_floor"),
                      ({"sigma_full_error": 0.0}, "sigma_full_error")):
        with pytest.raises(ConfigError, match=f"MPPIConfig.{field}="):
            MPPIConfig(**kw)
    m = quad_mppi(AnalyticalModel(P), MPPIConfig(K=8, T=4, ess=None, nominal="plain"), n_episodes=2)
    x, ref = np.tile(np.r_[0, 0, 1, 1, 0, 0, 0, np.zeros(6)], (2, 1)), np.zeros((2, 4, 12))
    for bad in ([0.5], [0.0, 0.5], [0.5, 1.2]):
        with pytest.raises(ConfigError, match="sigma_scale"):
            m.command(x, ref, sigma_scale=bad)


def test_sigma_scale_multiplies_each_episodes_noise():
    cfg = MPPIConfig(K=16, T=4, ess=None, nominal="plain", seed=3)
    a, b = (quad_mppi(AnalyticalModel(P), cfg, n_episodes=2) for _ in range(2))
    full, scaled = a.sample_noise(), b.sample_noise(torch.tensor([1.0, 0.25]))
    torch.testing.assert_close(scaled[:, :, 0], full[:, :, 0])
    torch.testing.assert_close(scaled[:, :, 1], 0.25 * full[:, :, 1])
    x, ref = np.tile(np.r_[0, 0, 1, 1, 0, 0, 0, np.zeros(6)], (2, 1)), np.zeros((2, 4, 12))
    a, b = (quad_mppi(AnalyticalModel(P), cfg, n_episodes=2) for _ in range(2))
    np.testing.assert_array_equal(a.command(x, ref), b.command(x, ref, sigma_scale=[1.0, 1.0]))


def test_the_tracker_scales_sigma_with_the_position_error(monkeypatch):
    from quadmppi.control.mppi import MPPI
    from quadmppi.evaluation.runner import evaluate
    from quadmppi.tasks.trajectories import Hover

    seen = []
    original = MPPI.command

    def spy(self, x, ref, u_ff=None, sigma_scale=None):
        seen.append((np.asarray(x)[:, :3].copy(), None if sigma_scale is None else np.asarray(sigma_scale)))
        return original(self, x, ref, u_ff, sigma_scale=sigma_scale)

    monkeypatch.setattr(MPPI, "command", spy)
    cfg = MPPIConfig(K=16, T=4, nominal="feedforward", error_gain=0.5, sigma_floor=0.3, sigma_full_error=0.02,
                     ess=None)
    trajs = [Hover((0.0, 0.0, 1.0), 0.3), Hover((0.5, 0.0, 1.0), 0.3)]
    evaluate("explicit", "mppi", trajs, model=AnalyticalModel(P), mppi_cfg=cfg, progress=False, tail_s=0.0)
    scales = np.concatenate([s for _, s in seen])
    assert scales.min() >= 0.3 - 1e-12 and scales.max() <= 1.0
    # at the start every drone hovers on its reference: the floor
    np.testing.assert_allclose(seen[0][1], 0.3, atol=1e-6)
    seen.clear()
    evaluate("explicit", "mppi", trajs, model=AnalyticalModel(P), mppi_cfg=MPPIConfig(K=16, T=4, ess=None),
             progress=False, tail_s=0.0)
    assert all(s is None for _, s in seen)  # sigma_floor 1: a constant σ, no scale passed
