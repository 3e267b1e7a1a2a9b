"""The quality-per-ms sweep (``quadmppi.bench.pareto``): pytorch_mppi as a Controller, the ratios, the figure.

Also ``evaluate`` with a Controller object, which is how the sweep flies the peer.
"""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from quadmppi.bench.pareto import TABLE1_MPPI, TUNE_SEED, PeerTracker, pareto
from quadmppi.control.cost import CRASH_COST, TrackingCost
from quadmppi.control.pid import default_gains
from quadmppi.control.tracker import PIDTracker
from quadmppi.core.errors import ConfigError
from quadmppi.core.state import DroneState
from quadmppi.evaluation.runner import EVAL_SEED, evaluate, task_set_trajectories
from quadmppi.models import AnalyticalModel
from quadmppi.pipeline.runner import notebook_parameters
from quadmppi.report.findings import pareto_ratios as ratios
from quadmppi.sim import get_physics, make_sim
from quadmppi.tasks.trajectories import Hover, Line, reference

ROOT = Path(__file__).resolve().parents[1]


def test_the_sweep_flies_table_1s_mppi_setting():
    nb = notebook_parameters(ROOT / "notebooks" / "03_evaluate.ipynb")
    cfg = asdict(TABLE1_MPPI)
    for name in ("K", "T", "sigma", "ess", "nominal", "noise_rho", "du_weight", "error_gain", "error_slope",
                 "error_gain_min", "sigma_floor", "sigma_full_error"):
        assert cfg[name] == nb[name], name


def test_evaluate_flies_a_controller_object_as_it_flies_its_name():
    trajs, _ = task_set_trajectories("eval", 3, 12345, "explicit")
    by_name = evaluate("explicit", "pid", trajs, progress=False, max_duration_s=1.0)
    sim = make_sim("explicit", 1)
    obj = PIDTracker(sim.params, default_gains(get_physics("explicit").pid_inner_hz))
    by_object = evaluate("explicit", obj, trajs, progress=False, max_duration_s=1.0)
    pd.testing.assert_frame_equal(by_name.episodes, by_object.episodes, check_exact=True)
    with pytest.raises(ConfigError, match="neither 'pid', 'mppi' nor a Controller"):
        evaluate("explicit", object(), trajs)


def test_pytorch_mppi_with_our_model_and_cost_holds_a_hover():
    """Its nominal starts at hover (MPPI_Batched's own starts as noise around 0 RPM: the drone would drop)."""
    pytest.importorskip("pytorch_mppi")
    trajs = [Hover((0.0, 0.0, 1.0), 1.0), Hover((1.0, 0.0, 0.5), 1.0)]
    peer = PeerTracker(AnalyticalModel(), K=64, T=8, sigma=0.02, lam=0.001, seed=1)
    res = evaluate("explicit", peer, trajs, progress=False, max_duration_s=0.5)
    assert not res.episodes.crashed.any()
    assert (res.episodes.pos_err < 0.03).all()  # 24 steps from rest at the point: it stays there
    assert len(peer.step_ms) == 24 and np.isfinite(res.episodes.ms_per_step).all()
    # the same seed, the same flight
    again = evaluate("explicit", PeerTracker(AnalyticalModel(), K=64, T=8, sigma=0.02, lam=0.001, seed=1), trajs,
                     progress=False, max_duration_s=0.5)
    np.testing.assert_array_equal(res.flight.states, again.flight.states)


def test_pytorch_mppi_tracker_refuses_what_it_cannot_fly():
    class WithHistory(AnalyticalModel):
        extra_dim = 8

    with pytest.raises(ConfigError, match="needs a Markov model"):
        PeerTracker(WithHistory(), K=64)
    with pytest.raises(ConfigError, match="K=0 must be an integer"):
        PeerTracker(AnalyticalModel(), K=0)
    with pytest.raises(ConfigError, match="lam=-1"):
        PeerTracker(AnalyticalModel(), K=8, lam=-1)
    with pytest.raises(ConfigError, match="q='soft' unknown"):
        PeerTracker(AnalyticalModel(), K=8, q="soft")
    with pytest.raises(ConfigError, match="call reset"):
        PeerTracker(AnalyticalModel(), K=8).command(DroneState.hover(np.zeros((1, 3)), np.zeros(1)), 0.0)


def _curve(impl, ks, ms, err):
    return pd.DataFrame({"physics": "explicit", "model": "analytical", "impl": impl, "K": ks, "ms_per_step": ms,
                         "pos_err_mean": err})


def test_ratios_read_our_curve_at_the_peers_best_error_and_at_its_compute():
    ours = _curve("quadmppi", [64, 128, 256], [1.0, 2.0, 4.0], [0.04, 0.02, 0.01])
    peer = _curve("pytorch_mppi", [64, 128, 256], [2.0, 4.0, 8.0], [0.05, 0.03, 0.02])
    r = ratios(pd.concat([ours, peer])).iloc[0]
    # the peer's best: 0.02 m at 8 ms; ours reaches 0.02 m at exactly 2 ms (a point of its curve)
    assert r.peer_best_err == 0.02 and r.peer_best_K == 256 and r.peer_ms == 8.0
    assert r.ours_ms_at_peer_err == pytest.approx(2.0) and r.compute_ratio == pytest.approx(4.0)
    assert r.compute_bound == ""
    # 8 ms is beyond our largest point: our error there is read at 4 ms (0.01 m), a bound
    assert r.ours_err_at_peer_ms == pytest.approx(0.01) and r.error_ratio == pytest.approx(2.0)
    assert r.error_bound == "≥"
    # between points: log-log interpolation; ours reaches 0.03 m between 1 and 2 ms
    peer2 = _curve("pytorch_mppi", [64], [1.5], [0.03])
    r2 = ratios(pd.concat([ours, peer2])).iloc[0]
    f = math.log(0.03 / 0.04) / math.log(0.02 / 0.04)
    assert r2.ours_ms_at_peer_err == pytest.approx(math.exp(f * math.log(2.0)))
    assert r2.ours_err_at_peer_ms == pytest.approx(math.exp(np.interp(math.log(1.5), np.log([1, 2, 4]),
                                                                      np.log([0.04, 0.02, 0.01]))))
    # ours better already at its smallest K: a lower bound on the compute ratio
    r3 = ratios(pd.concat([ours, _curve("pytorch_mppi", [64], [3.0], [0.05])])).iloc[0]
    assert r3.compute_bound == "≥" and r3.compute_ratio == pytest.approx(3.0)


def test_the_quality_per_ms_figure_has_both_curves():
    from quadmppi.report.summary_figures import quality_per_ms

    rows = []
    for impl, scale in (("quadmppi", 1.0), ("pytorch_mppi", 2.0)):
        for K in (64, 128):
            rows.append({"physics": "explicit", "model": "analytical", "impl": impl, "K": K, "form": "eager",
                         "ms_per_step": K / 64 * scale, "pos_err_mean": 0.02 * scale * 64 / K,
                         "pos_err_ci_lo": 0.015 * scale * 64 / K, "pos_err_ci_hi": 0.025 * scale * 64 / K,
                         "crash_rate": 0.0})
    fig = quality_per_ms(pd.DataFrame(rows))
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["ours (Table 1's MPPI, compiled)",
                                                                   "pytorch_mppi (eager)"]
    assert ax.get_xscale() == "log"
    with pytest.raises(ConfigError, match="no rows"):
        quality_per_ms(pd.DataFrame(rows).iloc[:0])


def test_the_peers_cost_is_our_eq_3_on_the_window_after_the_state():
    """At step k the peer's window is r(t_{k+1} … t_{k+T}); its running cost at t equals TrackingCost.step's there."""
    pytest.importorskip("pytorch_mppi")
    import torch

    from quadmppi.core.params import DT_CTRL

    trajs = [Line((0.0, 0.0, 1.0), (2.0, 1.0, 1.5), 1.0), Line((1.0, 0.0, 0.5), (0.0, 1.0, 1.0), 1.0)]
    E, K, T = 2, 3, 4
    peer = PeerTracker(AnalyticalModel(), K=K, T=T, sigma=0.02, lam=0.01, seed=0)
    start = DroneState.hover(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.5]]), np.zeros(E))
    peer.reset(start, trajs)
    peer.command(start, 0.0)
    peer.command(start, DT_CTRL)  # now k = 1: the window holds r(t_2 … t_5)
    want = np.stack([reference(tr, np.arange(2, 2 + T) * DT_CTRL) for tr in trajs])
    np.testing.assert_allclose(peer._window.numpy(), want, rtol=0, atol=1e-6)
    rng = np.random.default_rng(0)
    x = torch.as_tensor(np.concatenate([start.as_array()[:, None].repeat(K, 1)
                                        + rng.normal(0, 0.05, (E, K, 13)), np.zeros((E, K, 1))], -1),
                        dtype=torch.float32)
    x[..., 3:7] /= x[..., 3:7].norm(dim=-1, keepdim=True)
    x[1, 2, 2] = -0.5  # one sample under the ground: crashed
    x[1, 2, 13] = 1.0
    ours = TrackingCost("controlled", collision_half_height=0.5 * peer.params.collision_height)
    for t in range(T):
        c_peer = peer.peer._running_cost_fn(x.reshape(E * K, 14), torch.zeros(E * K, 4), t).reshape(E, K)
        ref = torch.as_tensor(want[:, t], dtype=torch.float32)[:, None].expand(E, K, 12)
        alive = torch.zeros(E, K, dtype=torch.bool)
        c_ours, _, _ = ours.step(list(x[..., :13].unbind(-1)), list(ref.unbind(-1)), alive)
        factor = 2.0 if t == T - 1 else 1.0  # the terminal φ = q(x_T) + crash term on the last step
        torch.testing.assert_close(c_peer, factor * c_ours, rtol=1e-5, atol=1e-3)
    assert c_peer[1, 2] >= CRASH_COST


def test_the_peers_tuning_set_is_not_the_evaluation_set():
    assert TUNE_SEED != EVAL_SEED


def test_ratio_bounds_where_the_peer_lies_beyond_our_curve():
    ours = _curve("quadmppi", [64, 128, 256], [1.0, 2.0, 4.0], [0.04, 0.02, 0.01])
    # the peer's best error is below ours everywhere: our ms is at least our largest point's
    r = ratios(pd.concat([ours, _curve("pytorch_mppi", [64], [0.5], [0.005])])).iloc[0]
    assert r.compute_bound == "≤" and r.ours_ms_at_peer_err == pytest.approx(4.0)
    # and it is faster than our smallest K: our error there is read at our smallest point (0.04 m), a bound
    assert r.error_bound == "≤" and r.ours_err_at_peer_ms == pytest.approx(0.04)


def test_the_sweep_runs_end_to_end_on_a_tiny_grid(tmp_path):
    pytest.importorskip("pytorch_mppi")
    out = tmp_path / "pareto.csv"
    df, tune = pareto(lambda ph, m: AnalyticalModel(), [("explicit", "analytical")], [24, 32], 2, "serial", out,
                      tune_episodes=1, tune_k=8, forms=("eager",), compile_ours=False)
    assert list(zip(df.impl, df.K, strict=True)) == [("quadmppi", 24), ("pytorch_mppi", 24), ("quadmppi", 32),
                                                     ("pytorch_mppi", 32)]
    assert (df.n_episodes == 2).all() and np.isfinite(df.ms_per_step).all()
    assert len(tune) == 9 and set(tune.n_episodes) == {1}
    back = pd.read_csv(out)
    assert sorted(set(back["set"])) == ["evaluation", "tuning"] and len(back) == 4 + 9
    chosen = df[df.impl == "pytorch_mppi"].iloc[0]
    best = tune.loc[(tune.pos_err_mean + tune.crash_rate).idxmin()]
    assert (chosen.sigma, chosen.lam) == (best.sigma, best.lam)
