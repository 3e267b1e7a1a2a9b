"""The tuning sweep (quadmppi.evaluation.sweep): its grid and its loop over run_table."""

from __future__ import annotations

import pandas as pd
import pytest

from quadmppi.control.mppi import MPPIConfig
from quadmppi.core.errors import ConfigError
from quadmppi.evaluation import sweep
from quadmppi.evaluation.runner import Setup
from quadmppi.evaluation.sweep import SWEEP_COLUMNS, SWEEP_SETUP, run_sweep, sweep_grid
from quadmppi.models.analytical import AnalyticalModel


def test_sweep_grid_one_knob_at_a_time():
    assert sweep_grid(512) == [("K", 256), ("K", 512), ("K", 1024), ("T", 8), ("T", 24), ("sigma", 0.005),
                               ("sigma", 0.02), ("ess", 5.0), ("ess", 50.0), ("noise_rho", 0.0), ("du_weight", 0.0)]
    assert sweep_grid(64, T=(4,), sigma=(), ess=(), noise_rho=(), du_weight=()) == \
        [("K", 32), ("K", 64), ("K", 128), ("T", 4)]
    for bad in (1, 0, 2.5, True):
        with pytest.raises(ConfigError, match="K="):
            sweep_grid(bad)


def test_sweep_setup_is_mppi_analytical_explicit_controlled():
    assert SWEEP_SETUP == Setup("explicit", "analytical", "mppi", "controlled")


def _fake_run_table(calls):
    def run_table(setups, load_model, n_episodes, mppi_cfg, seed, **kw):
        calls.append({"setups": setups, "n": n_episodes, "cfg": mppi_cfg, "seed": seed, "kw": kw})
        ep = pd.DataFrame({"pos_err": [mppi_cfg.K * 1.0, mppi_cfg.K * 3.0], "rot_err": [0.1, 0.3],
                           "crashed": [False, True], "du_mean": [10.0, 30.0],
                           "ms_per_step": [2.0, 4.0]}).iloc[:n_episodes]
        return ep, pd.DataFrame()
    return run_table


def test_run_sweep_replaces_one_knob_and_passes_the_rest(monkeypatch):
    calls = []
    monkeypatch.setattr(sweep, "run_table", _fake_run_table(calls))
    base = MPPIConfig(K=64, T=6, sigma=0.05, ess=20.0, seed=3)
    grid = [("K", 32), ("T", 8), ("sigma", 0.08), ("ess", 5.0)]
    out = run_sweep(grid, "LOADER", 2, base, seed=7, device="cpu", max_duration_s=0.5, progress=False)
    assert list(out.columns) == SWEEP_COLUMNS
    assert list(zip(out.knob, out.value, strict=True)) == grid
    cfgs = [c["cfg"] for c in calls]
    assert [(c.K, c.T, c.sigma, c.ess) for c in cfgs] == [(32, 6, 0.05, 20.0), (64, 8, 0.05, 20.0),
                                                          (64, 6, 0.08, 20.0), (64, 6, 0.05, 5.0)]
    assert all(c.seed == 3 and c.lam == base.lam for c in cfgs)  # everything else as given
    assert all(c["setups"] == [SWEEP_SETUP] and c["n"] == 2 and c["seed"] == 7 for c in calls)
    assert all(c["kw"] == {"device": "cpu", "max_duration_s": 0.5, "progress": False, "cache": None,
                           "setup_lines": False} for c in calls)
    first = out.iloc[0]
    assert first.pos_err_mean == pytest.approx(64.0) and first.rot_err_mean == pytest.approx(0.2)
    assert first.du_mean == pytest.approx(20.0)
    assert first.crash_rate == pytest.approx(0.5) and first.ms_per_step == pytest.approx(3.0)
    assert (out.n_episodes == 2).all()


def test_run_sweep_zero_episodes_is_an_empty_table(monkeypatch):
    calls = []
    monkeypatch.setattr(sweep, "run_table", _fake_run_table(calls))
    out = run_sweep(sweep_grid(64), None, 0, MPPIConfig(K=64), seed=0)
    assert calls == [] and out.empty and list(out.columns) == SWEEP_COLUMNS


def test_run_sweep_bad_inputs(monkeypatch):
    monkeypatch.setattr(sweep, "run_table", _fake_run_table([]))
    with pytest.raises(ConfigError, match="'lam'"):
        run_sweep([("lam", 2.0)], None, 1, MPPIConfig(K=64), seed=0)
    with pytest.raises(ConfigError, match="n_episodes"):
        run_sweep([("K", 32)], None, -1, MPPIConfig(K=64), seed=0)


def test_run_sweep_flies_for_real():
    """Two grid points of a tiny real sweep (explicit physics, analytical model, 1 short episode)."""
    loads = []

    def load(physics, name):
        loads.append((physics, name))
        return AnalyticalModel()

    out = run_sweep([("K", 16), ("T", 3)], load, 1, MPPIConfig(K=24, T=4, ess=8.0), seed=1, max_duration_s=0.3,
                    progress=False)
    assert loads == [("explicit", "analytical")] * 2
    assert list(out.knob) == ["K", "T"] and (out.n_episodes == 1).all()
    assert out.pos_err_mean.between(0, 1).all() and (out.crash_rate == 0).all() and (out.ms_per_step > 0).all()
