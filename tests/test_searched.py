"""Search results flown in Table 1 (the "searched" rows) and shown in the report."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from quadmppi.control.cost import Q_PRESETS
from quadmppi.control.quad import EXTENDED_MPPI
from quadmppi.core.errors import ConfigError
from quadmppi.evaluation.runner import SEARCHED, Setup, eval_tasks, evaluate, run_table, search_bases, searched_settings
from quadmppi.models.analytical import AnalyticalModel
from quadmppi.report import summary_figures, tables

BASE = replace(EXTENDED_MPPI, K=32, T=5)
Q = [2 * v for v in Q_PRESETS["controlled"]]


def write_result(path, physics="explicit", model="analytical", K=16, T=4, sigma=0.02, ess=10.0, q=Q, trials=None):
    """A minimal search result as quadmppi.tune writes it."""
    res = {"physics": physics, "model": model, "best": {"K": K, "T": T, "sigma": sigma, "ess": ess, "q_diag": list(q)},
           "search": {"n_episodes": 2, "max_duration_s": 0.5}, "trials": trials or []}
    path.write_text(json.dumps(res))
    return path


def test_searched_settings_replace_k_t_sigma_ess_and_keep_the_rest(tmp_path):
    cfg, q = searched_settings(write_result(tmp_path / "r.json"), BASE, "explicit", "analytical")
    assert (cfg.K, cfg.T, cfg.sigma, cfg.ess) == (16, 4, 0.02, 10.0)
    assert cfg == replace(BASE, K=16, T=4, sigma=0.02, ess=10.0)  # warm start, noise, rate cost, estimate kept
    assert q == Q


def test_a_result_that_records_its_fixed_settings_flies_them_whatever_the_base(tmp_path):
    path = write_result(tmp_path / "r.json")
    res = json.loads(path.read_text()) | {"fixed": {"du_weight": 9.0, "noise_rho": 0.5, "nominal": "feedforward"}}
    path.write_text(json.dumps(res))
    cfg, _ = searched_settings(path, BASE, "explicit", "analytical")
    assert cfg == replace(BASE, K=16, T=4, sigma=0.02, ess=10.0, du_weight=9.0, noise_rho=0.5)
    path.write_text(json.dumps(res | {"fixed": {"du_wieght": 9.0}}))
    with pytest.raises(ConfigError, match="r.json is not a search result"):
        searched_settings(path, BASE, "explicit", "analytical")


def test_searched_settings_name_the_bad_file(tmp_path):
    with pytest.raises(ConfigError, match="no search result .*missing.json for explicit-analytical.*make tune"):
        searched_settings(tmp_path / "missing.json", BASE, "explicit", "analytical")
    with pytest.raises(ConfigError, match="holds the search of pybullet-analytical, not explicit-analytical"):
        searched_settings(write_result(tmp_path / "p.json", physics="pybullet"), BASE, "explicit", "analytical")
    (tmp_path / "bad.json").write_text('{"physics": "explicit"}')
    with pytest.raises(ConfigError, match="bad.json is not a search result.*KeyError"):
        searched_settings(tmp_path / "bad.json", BASE, "explicit", "analytical")
    with pytest.raises(ConfigError, match="q_diag has 3 values"):
        searched_settings(write_result(tmp_path / "q.json", q=[1, 2, 3]), BASE, "explicit", "analytical")


def test_a_searched_row_flies_the_searched_settings(tmp_path):
    write_result(tmp_path / "explicit-analytical.json")
    run = {"n_episodes": 2, "progress": False, "max_duration_s": 0.5}
    row = [Setup("explicit", "analytical", "mppi", SEARCHED)]
    got, _ = run_table(row, lambda p, m: AnalyticalModel(), mppi_cfg=BASE, searched_dir=tmp_path, **run)
    trajs = [t.trajectory() for t in eval_tasks(2)]
    want = evaluate("explicit", "mppi", trajs, model=AnalyticalModel(), q=Q, progress=False, max_duration_s=0.5,
                    mppi_cfg=replace(BASE, K=16, T=4, sigma=0.02, ess=10.0)).episodes
    np.testing.assert_array_equal(got.pos_err.to_numpy(), want.pos_err.to_numpy())
    assert (got.q_preset == SEARCHED).all()
    with pytest.raises(ConfigError, match="give run_table searched_dir"):
        run_table(row, lambda p, m: AnalyticalModel(), mppi_cfg=BASE, **run)


def _trials():
    def t(K, obj, ms, early=False, hand=False, over=False):
        cfg = {"K": K, "T": 16, "sigma": 0.01, "ess": 20.0, "q_pos": 1, "q_rpy": 1, "q_vel": 1, "q_rate": 1}
        return {"config": cfg,
                "objective": obj, "pos_err": obj, "rot_err": 0.0, "crash_rate": 0.0, "ms_per_step": ms,
                "episodes": 8, "stopped_early": early, "over_budget": over, "hand": hand}
    return [t(512, 0.02, 10.0, hand=True), t(256, 0.015, 6.0), t(128, 0.03, 3.0), t(1024, 0.5, 20.0, early=True),
            t(1024, 1e3, None, over=True)]


def test_search_tables_and_pareto_figure(tmp_path):
    write_result(tmp_path / "explicit-analytical.json", trials=_trials())
    res = tables.search_results(tmp_path)
    assert list(res) == ["explicit-analytical"]
    tr = tables.search_trials(res["explicit-analytical"])
    assert len(tr) == 5 and tr.hand.sum() == 1 and tr.stopped_early.sum() == 1
    fig = summary_figures.search_pareto(tr, "t")
    ax = fig.axes[0]
    front = [ln for ln in ax.lines if ln.get_label() == "Pareto front"][0]
    # (3 ms, 0.03) then (6 ms, 0.015): the 10 ms hand-tuned trial is dominated, the early-stopped one not on it
    np.testing.assert_allclose(front.get_xdata(), [3.0, 6.0])
    assert {t.get_text() for t in ax.get_legend().get_texts()} >= {"hand-tuned", "Pareto front", "best: K 256, T 16"}


def test_searched_vs_hand_is_paired_over_the_same_episodes():
    ep = pd.DataFrame({"physics": "explicit", "model": "analytical", "episode": list(range(4)) * 2,
                       "q_preset": ["controlled"] * 4 + [SEARCHED] * 4, "pos_err": [1.0, 2, 3, 4, 0.5, 1, 1.5, 2],
                       "rot_err": [0.1] * 8})
    t1 = pd.DataFrame({"physics": "explicit", "model": "analytical", "controller": "mppi",
                       "q_preset": ["controlled", SEARCHED], "ms_per_step": [10.0, 8.0]})
    res = {"explicit-analytical": {"physics": "explicit", "model": "analytical",
                                   "best": {"K": 256, "T": 16, "sigma": 0.01, "ess": 20.0}}}
    out = tables.searched_vs_hand(ep, t1, res)
    r = out.iloc[0]
    assert r["hand-tuned preset"] == "controlled"  # a result that does not record its base scaled "controlled"
    assert r["pos change"] == pytest.approx(-0.5) and r["episodes"] == 4 and bool(r["significant"])
    assert r["hand-tuned: ms/step"] == 10.0 and r["searched: ms/step"] == 8.0
    assert tables.searched_vs_hand(ep[ep.q_preset == "controlled"], t1, res).empty  # no searched row: left out


def test_searched_vs_hand_pairs_with_the_searchs_base_preset():
    # a search around "hand-tuned" is compared with "hand-tuned", not with Table 1's main preset
    ep = pd.DataFrame({"physics": "explicit", "model": "analytical", "episode": list(range(3)) * 3,
                       "q_preset": ["controlled"] * 3 + ["hand-tuned"] * 3 + [SEARCHED] * 3,
                       "pos_err": [9.0, 9, 9, 2, 2, 2, 1, 1, 1], "rot_err": [0.1] * 9})
    t1 = pd.DataFrame({"physics": "explicit", "model": "analytical", "controller": "mppi",
                       "q_preset": ["controlled", "hand-tuned", SEARCHED], "ms_per_step": [10.0, 9.0, 8.0]})
    res = {"explicit-analytical": {"physics": "explicit", "model": "analytical",
                                   "search": {"base_preset": "hand-tuned"},
                                   "best": {"K": 256, "T": 16, "sigma": 0.01, "ess": 20.0}}}
    r = tables.searched_vs_hand(ep, t1, res).iloc[0]
    assert r["hand-tuned preset"] == "hand-tuned" and r["hand-tuned: pos (m)"] == 2.0
    assert r["pos change"] == pytest.approx(-0.5) and r["hand-tuned: ms/step"] == 9.0
    bad = {"explicit-analytical": {**res["explicit-analytical"], "search": {"base_preset": "fancy"}}}
    with pytest.raises(ConfigError, match="base_preset='fancy' unknown; allowed: .*'hand-tuned'"):
        tables.searched_vs_hand(ep, t1, bad)


def test_search_bases_name_each_searched_setups_hand_tuned_peer(tmp_path):
    write_result(tmp_path / "explicit-analytical.json")  # no base recorded: "controlled"
    res = json.loads(write_result(tmp_path / "pybullet-analytical.json", physics="pybullet").read_text())
    res["search"]["base_preset"] = "hand-tuned"
    (tmp_path / "pybullet-analytical.json").write_text(json.dumps(res))
    rows = [Setup("explicit", "analytical", "mppi", SEARCHED), Setup("pybullet", "analytical", "mppi", SEARCHED)]
    assert search_bases(rows, tmp_path) == [Setup("explicit", "analytical", "mppi", "controlled"),
                                            Setup("pybullet", "analytical", "mppi", "hand-tuned")]
    with pytest.raises(ConfigError, match="explicit-oracle.json is not a search result"):
        search_bases([Setup("explicit", "oracle", "mppi", SEARCHED)], tmp_path)


def test_a_bad_search_file_is_named(tmp_path):
    (tmp_path / "x.json").write_text("{")
    with pytest.raises(ConfigError, match="x.json is not a search result"):
        tables.search_results(tmp_path)


def test_the_hand_point_is_notebook_03s_setting():
    from quadmppi.tune.search import hand_point, search_space

    h = hand_point()
    assert (h["K"], h["T"], h["sigma"], h["ess"]) == (512, 16, EXTENDED_MPPI.sigma, EXTENDED_MPPI.ess)
    assert set(h) == set(search_space())
