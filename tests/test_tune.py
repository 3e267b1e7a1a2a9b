"""The MPPI search (quadmppi.tune): its space, its Q, a tiny Ray Tune + Optuna run on a local Ray."""

from __future__ import annotations

import json
from collections.abc import Callable

import numpy as np
import pytest

from quadmppi.control.cost import Q_PRESETS
from quadmppi.core.errors import ConfigError
from quadmppi.models.base import DynamicsModel
from quadmppi.tune import search

pytest.importorskip("ray")
pytest.importorskip("optuna")


def _loader() -> Callable[[str, str], DynamicsModel]:
    def load(physics: str, name: str) -> DynamicsModel:  # nested: Ray ships it by value
        from quadmppi.models.analytical import AnalyticalModel

        return AnalyticalModel()

    return load


def test_q_diagonal_scales_each_block_of_the_base_preset():
    cfg = {"q_pos": 2.0, "q_rpy": 0.5, "q_vel": 1.0, "q_rate": 4.0}
    base = Q_PRESETS["hand-tuned"]
    q = search.q_diagonal(cfg, "hand-tuned")
    assert q == [2 * v for v in base[:3]] + [0.5 * v for v in base[3:6]] + list(base[6:9]) + [4 * v for v in base[9:]]
    with pytest.raises(ConfigError, match=r"base='wild' unknown; allowed"):
        search.q_diagonal(cfg, "wild")


def test_chunks_grow_and_cover_every_episode():
    assert search._chunks(8) == [2, 2, 4] and search._chunks(2) == [1, 1] and sum(search._chunks(11)) == 11


def test_bad_settings_are_named():
    with pytest.raises(ConfigError, match="n_trials=0 must be an integer ≥ 1"):
        search.tune_mppi("explicit", "analytical", load_model=_loader(), n_trials=0)
    with pytest.raises(ConfigError, match=r"k_choices=\(0,\) must be integers ≥ 1"):
        search.search_space(k_choices=(0,))


def test_the_ranges_bound_the_space_and_a_degenerate_one_holds_its_value():
    space = search.search_space(k_choices=(256, 512), t_range=(10, 16), sigma_range=(0.004, 0.015),
                                ess_range=(20.0, 20.0), q_range=(0.5, 2.0))
    assert space["ess"] == 20.0  # lo = hi: a constant, not a domain
    assert (space["sigma"].lower, space["sigma"].upper) == (0.004, 0.015)
    assert all((space[f"q_{b}"].lower, space[f"q_{b}"].upper) == (0.5, 2.0) for b in search.BLOCKS)
    assert space["K"].categories == [256, 512] and (space["T"].lower, space["T"].upper) == (10, 17)  # randint: hi open
    for name, bad, msg in (("q_range", (2.0, 1.0), "must be .lo, hi. with 0 < lo ≤ hi"),
                           ("sigma_range", (0.0, 0.01), "must be .lo, hi. with 0 < lo ≤ hi"),
                           ("ess_range", ("a", 3), "must be a pair .lo, hi. of numbers")):
        with pytest.raises(ConfigError, match=rf"{name}=.*{msg}"):
            search.search_space(**{name: bad})


def test_a_start_point_outside_the_space_is_recognised():
    hand = search.hand_point()  # K 512, T 16, EXTENDED_MPPI' σ and ESS, every scale 1
    assert search.in_space(hand) and search.in_space(hand, q_range=(0.5, 2.0), t_range=(10, 16))
    assert not search.in_space(hand, k_choices=(256,)) and not search.in_space(hand, t_range=(8, 15))
    assert not search.in_space(hand, q_range=(1.5, 2.0)) and not search.in_space(hand, sigma_range=(0.01, 0.02))
    assert not search.in_space(hand, ess_range=(5.0, 19.0))


def test_the_command_line_passes_the_ranges(monkeypatch):
    got = {}
    monkeypatch.setattr(search, "tune_mppi", lambda *a, **kw: got.update(kw) or {"physics": "x", "model": "y",
                                                                                  "best": {}, "metrics": {}})
    search.main(["--k-choices", "256,512", "--t-range", "10", "16", "--q-range", "0.5", "2", "--sigma-range",
                 "0.004", "0.015", "--ess-range", "10", "40"])
    assert got["k_choices"] == (256, 512) and got["t_range"] == (10, 16) and got["q_range"] == (0.5, 2.0)
    assert got["sigma_range"] == (0.004, 0.015) and got["ess_range"] == (10.0, 40.0)
    with pytest.raises(ConfigError, match="k_choices='256,x' must be comma-separated integers"):
        search.main(["--k-choices", "256,x"])


def test_over_budget_trial_is_not_flown():
    got = []
    out = search.trial({"K": 64, "T": 10}, "explicit", "analytical", _loader(), 2, 0.2, 0.1, budget=100,
                       base="hand-tuned", report=got.append)
    assert out["over_budget"] and out["objective"] == search.OVER_BUDGET and got == [out]


@pytest.mark.slow
def test_tiny_search_writes_the_best_config_with_provenance(tmp_path, monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)  # a local Ray of its own
    r = search.tune_mppi("explicit", "analytical", load_model=_loader(), n_trials=2, n_episodes=2,
                         max_duration_s=0.3, k_choices=(16,), t_range=(3, 4), budget=64, num_cpus=2,
                         out_dir=tmp_path, compile=False)
    import ray

    assert not ray.is_initialized()  # the search shut down the Ray it started
    saved = json.loads((tmp_path / "explicit-analytical.json").read_text())
    assert saved["best"]["K"] == 16 and saved["best"]["T"] in (3, 4) and len(saved["best"]["q_diag"]) == 12
    assert len(saved["trials"]) == 2
    for k in ("objective", "pos_err", "rot_err", "crash_rate", "ms_per_step"):
        assert saved["metrics"][k] is not None
    assert saved["metrics"]["objective"] == pytest.approx(saved["metrics"]["pos_err"]
                                                          + 0.1 * saved["metrics"]["rot_err"])
    assert {"git_commit", "ray", "optuna", "torch", "created_utc"} <= set(saved["provenance"])
    assert saved["search"]["task_set"] == f"eval_tasks(seed={search.TUNE_SEED})"
    assert saved["search"]["compile"] is False
    assert saved["search"]["q_range"] == list(search.Q_RANGE) and saved["search"]["t_range"] == [3, 4]
    assert r["best"] == saved["best"]
    from quadmppi.control.quad import EXTENDED_MPPI  # the settings the search held fixed, so its row can fly them later
    assert saved["fixed"]["du_weight"] == EXTENDED_MPPI.du_weight and saved["fixed"]["nominal"] == EXTENDED_MPPI.nominal
    assert set(saved["fixed"]).isdisjoint({"K", "T", "sigma", "ess", "seed"})


@pytest.mark.slow
def test_the_hand_tuned_setting_is_the_first_trial(tmp_path, monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    r = search.tune_mppi("explicit", "analytical", load_model=_loader(), n_trials=1, n_episodes=1,
                         max_duration_s=0.2, k_choices=(512,), t_range=(16, 16), budget=8192, num_cpus=1,
                         out_dir=tmp_path, compile=False)
    (only,) = r["trials"]
    assert only["hand"] and only["config"]["K"] == 512 and only["config"]["T"] == 16
    assert only["config"]["sigma"] == pytest.approx(search.EXTENDED_MPPI.sigma)
    assert r["best"]["q_diag"] == pytest.approx(list(Q_PRESETS["controlled"]))  # base: Table 1's main preset


@pytest.mark.slow
def test_a_previous_best_is_the_second_trial(tmp_path, monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    prev = {"physics": "explicit", "model": "analytical", "search": {"base_preset": "controlled"},
            "best": {"K": 512, "T": 16, "sigma": 0.02, "ess": 30.0,
                     "q_scale": {"pos": 2.0, "rpy": 0.5, "vel": 1.0, "rate": 1.0}}}
    (tmp_path / "prev.json").write_text(json.dumps(prev))
    r = search.tune_mppi("explicit", "analytical", load_model=_loader(), n_trials=2, n_episodes=1,
                         max_duration_s=0.2, k_choices=(512,), t_range=(16, 16), budget=8192, num_cpus=1,
                         out_dir=None, compile=False, start_from=tmp_path / "prev.json")
    hand, second = r["trials"]
    assert hand["hand"] and not hand["previous"]
    assert second["previous"] and second["config"]["sigma"] == pytest.approx(0.02)
    assert second["config"]["q_pos"] == pytest.approx(2.0) and r["search"]["started_from"].endswith("prev.json")


def test_a_bad_previous_result_is_named(tmp_path):
    with pytest.raises(ConfigError, match="start_from=.*missing.json.* is not a search result"):
        search.previous_point(tmp_path / "missing.json", "explicit", "analytical", "controlled")
    other = {"physics": "pybullet", "model": "analytical", "search": {"base_preset": "hand-tuned"},
             "best": {"K": 8, "T": 4, "sigma": 0.01, "ess": 5.0, "q_scale": dict.fromkeys(search.BLOCKS, 1.0)}}
    (tmp_path / "o.json").write_text(json.dumps(other))
    with pytest.raises(ConfigError, match="search of pybullet-analytical around 'hand-tuned', not explicit-analytical"):
        search.previous_point(tmp_path / "o.json", "explicit", "analytical", "controlled")
    assert search.previous_point(tmp_path / "o.json", "pybullet", "analytical", "hand-tuned")["K"] == 8


def test_trimmed_objective_by_hand():
    scores = np.array([0.01, 0.02, 0.03, 0.04, 1.0])  # one hard episode
    none = np.zeros(5, dtype=bool)
    assert search.trimmed_objective(scores, none, 0.0, 1.0) == pytest.approx(1.10 / 5)  # the plain mean
    assert search.trimmed_objective(scores, none, 0.2, 1.0) == pytest.approx(0.10 / 4)  # the worst 1 of 5 left out
    assert search.trimmed_objective(scores, none, 0.1, 1.0) == pytest.approx(0.10 / 4)  # ⌊0.5 + ½⌋ = 1 left out
    assert search.trimmed_objective(scores, none, 0.05, 1.0) == pytest.approx(1.10 / 5)  # ⌊0.25 + ½⌋ = 0
    one = np.array([0, 0, 0, 0, 1], dtype=bool)  # crash rate 0.2
    assert search.trimmed_objective(scores, one, 0.2, 0.2) == pytest.approx(0.025)  # at the limit: no penalty
    assert search.trimmed_objective(scores, one, 0.2, 0.1) == pytest.approx(0.025 + search.CRASH_PENALTY)


def test_bad_robustness_settings_are_named():
    with pytest.raises(ConfigError, match=r"trim=0.5 must be in \[0, 0.5\)"):
        search.check_robustness(0.5, 1.0)
    with pytest.raises(ConfigError, match=r"max_crash_rate=-0.1 must be in \[0, 1\]"):
        search.tune_mppi("explicit", "analytical", load_model=_loader(), max_crash_rate=-0.1)


def test_a_trial_reports_the_trimmed_objective_and_the_plain_means():
    got = []
    out = search.trial({"K": 16, "T": 3, "sigma": 0.01, "ess": 5.0, **{f"q_{b}": 1.0 for b in search.BLOCKS}},
                       "explicit", "analytical", _loader(), 4, 0.3, 0.1, budget=64, base="hand-tuned",
                       report=got.append, trim=0.25)
    assert [r["episodes"] for r in got] == [1, 2, 4]
    assert not out["over_budget"] and np.isfinite(out["pos_err"])
    assert out["objective"] <= out["pos_err"] + 0.1 * out["rot_err"] + 1e-12  # the worst episode left out
