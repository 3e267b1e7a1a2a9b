"""Bootstrap intervals and paired comparisons (evaluation/stats.py), summarize's CI columns, fmt_sig."""

import numpy as np
import pandas as pd
import pytest

from quadmppi.core.errors import ConfigError
from quadmppi.evaluation.runner import summarize
from quadmppi.evaluation.stats import (
    BOOTSTRAP_SEED,
    PairedResult,
    bootstrap_ci,
    paired_comparison,
    paired_from_episodes,
)
from quadmppi.report.tables import display_table, fmt_pm, fmt_sig, table1_vs_paper


# -- bootstrap_ci -------------------------------------------------------------------------------
def test_bootstrap_ci_contains_true_mean_and_has_the_normal_width():
    x = np.random.default_rng(0).normal(1.0, 0.5, 400)
    lo, hi = bootstrap_ci(x)
    assert lo < 1.0 < hi
    assert lo < x.mean() < hi
    half = 1.96 * x.std(ddof=1) / np.sqrt(len(x))  # the normal-theory half width, ≈ 0.049
    assert (hi - lo) / 2 == pytest.approx(half, rel=0.15)
    # over many samples a 95 % interval holds the true mean about 95 % of the time
    rng = np.random.default_rng(1)
    hits = [lo < 1.0 < hi for lo, hi in (bootstrap_ci(rng.normal(1.0, 0.5, 60), n_boot=1000) for _ in range(300))]
    assert 0.90 <= np.mean(hits) <= 0.99


def test_bootstrap_ci_hand_computed_cases():
    # resamples of [0, 1] have mean 0, 0.5 or 1 (p = 1/4, 1/2, 1/4): the 95 % interval is [0, 1]
    assert bootstrap_ci([0.0, 1.0]) == (0.0, 1.0)
    assert bootstrap_ci([2.5, 2.5, 2.5]) == (2.5, 2.5)
    assert bootstrap_ci([4.0]) == (4.0, 4.0)
    lo, hi = bootstrap_ci([0.0, 1.0], level=0.4)  # quantiles 0.3 and 0.7 of {0, .5, 1}: both 0.5
    assert (lo, hi) == (0.5, 0.5)


def test_bootstrap_ci_deterministic_for_a_seed():
    x = np.random.default_rng(1).exponential(0.2, 50)
    assert bootstrap_ci(x, seed=3) == bootstrap_ci(x, seed=3)
    assert bootstrap_ci(x, seed=3) != bootstrap_ci(x, seed=4)
    assert bootstrap_ci(list(x)) == bootstrap_ci(x)  # any sequence


def test_bootstrap_ci_nan_safe_and_bad_arguments():
    x = np.array([0.1, np.nan, 0.3, 0.2, np.nan])
    assert bootstrap_ci(x) == bootstrap_ci([0.1, 0.3, 0.2])
    lo, hi = bootstrap_ci([])
    assert np.isnan(lo) and np.isnan(hi)
    assert all(np.isnan(bootstrap_ci([np.nan, np.nan])))
    with pytest.raises(ConfigError, match="n_boot"):
        bootstrap_ci(x, n_boot=0)
    with pytest.raises(ConfigError, match="level"):
        bootstrap_ci(x, level=95)


# -- paired_comparison --------------------------------------------------------------------------
A = np.array([0.30, 0.25, 0.40, 0.35, 0.28, 0.33, 0.45, 0.31])


def test_paired_identical_is_zero_and_not_significant():
    r = paired_comparison(A, A.copy())
    assert isinstance(r, PairedResult)
    assert (r.n, r.rel_improvement, r.mean_diff) == (8, 0.0, 0.0)
    assert r.rel_ci == (0.0, 0.0) and r.diff_ci == (0.0, 0.0)
    assert not r.significant
    assert "not significant" in r.describe("analytical", "mlp-residual")


def test_paired_half_is_fifty_percent_with_a_tight_ci():
    r = paired_comparison(A, 0.5 * A)
    assert r.rel_improvement == pytest.approx(0.5)
    assert r.rel_ci == pytest.approx((0.5, 0.5))  # every joint resample has mean(b)/mean(a) = 1/2
    assert r.mean_diff == pytest.approx(-0.5 * A.mean())
    assert r.diff_ci[1] < 0 and r.significant
    assert r.describe("analytical", "mlp-residual") == (
        "mlp-residual is 50 % lower than analytical (95 % CI 50–50 %, paired over 8 episodes)")


def test_paired_constant_shift_hand_computed():
    r = paired_comparison(A, A - 0.1)
    assert r.diff_ci == pytest.approx((-0.1, -0.1))
    assert r.rel_improvement == pytest.approx(0.1 / A.mean())
    assert r.significant
    worse = paired_comparison(A, A + 0.1)
    assert worse.rel_improvement < 0 and worse.significant
    assert worse.describe("a", "b").startswith(f"b is {100 * 0.1 / A.mean():.0f} % higher than a (95 % CI")


def test_paired_wording_not_significant_when_ci_contains_zero():
    noise = np.array([0.02, -0.02] * 4)  # mean difference 0, resamples on both sides of it
    r = paired_comparison(A, A + noise)
    assert r.diff_ci[0] < 0 < r.diff_ci[1]
    assert r.rel_ci[0] < 0 < r.rel_ci[1]
    assert not r.significant
    text = r.describe("analytical", "mlp-residual")
    assert "not significant" in text and "95 % CI −" in text and "paired over 8 episodes" in text


def test_paired_misaligned_and_nan():
    with pytest.raises(ConfigError, match="len\\(a\\)=8, len\\(b\\)=7"):
        paired_comparison(A, A[:-1])
    with pytest.raises(ConfigError, match="no episode"):
        paired_comparison([np.nan], [1.0])
    b = 0.5 * A
    a_nan = A.copy()
    a_nan[2] = np.nan
    r = paired_comparison(a_nan, b)  # the pair with a NaN is dropped, the others stay aligned
    assert r.n == 7 and r.rel_improvement == pytest.approx(0.5)
    assert paired_comparison(A, b, seed=1) == paired_comparison(A, b, seed=1)


# -- paired_from_episodes -----------------------------------------------------------------------
def _episodes():
    rows = []
    for model, q, scale in (("analytical", "controlled", 1.0), ("mlp-residual", "controlled", 0.6),
                            ("analytical", "aggressive", 0.9), ("none", "none", 2.0)):
        for e in range(len(A)):
            rows.append({"physics": "explicit", "model": model, "controller": "pid" if model == "none" else "mppi",
                         "q_preset": q, "episode": e, "pos_err": scale * A[e], "rot_err": 0.1 * scale * A[e],
                         "crashed": False, "ms_per_step": 1.0, "pos_rmse": A[e], "pos_max": A[e]})
    return pd.DataFrame(rows)


def test_paired_from_episodes_aligns_by_episode():
    df = _episodes()
    shuffled = df.sample(frac=1.0, random_state=0)  # row order must not matter
    r = paired_from_episodes(shuffled, "explicit", "analytical", "mlp-residual")
    assert r == paired_comparison(A, 0.6 * A)
    assert r.rel_improvement == pytest.approx(0.4)
    rot = paired_from_episodes(df, "explicit", "analytical", "mlp-residual", metric="rot_err")
    assert rot.rel_improvement == pytest.approx(0.4)
    agg = paired_from_episodes(df, "explicit", "analytical", "analytical", q_preset="aggressive")
    assert agg.rel_improvement == pytest.approx(0.0)
    pid = paired_from_episodes(df, "explicit", "none", "analytical")  # the PID is matched on q_preset 'none'
    assert pid.rel_improvement == pytest.approx(0.5)


def test_paired_from_episodes_errors():
    df = _episodes()
    with pytest.raises(ConfigError, match="model='oracle'"):
        paired_from_episodes(df, "explicit", "analytical", "oracle")
    with pytest.raises(ConfigError, match="same episodes"):
        paired_from_episodes(df[~((df.model == "mlp-residual") & (df.episode == 3))], "explicit", "analytical",
                             "mlp-residual")
    with pytest.raises(ConfigError, match="duplicate"):
        paired_from_episodes(pd.concat([df, df]), "explicit", "analytical", "mlp-residual")
    with pytest.raises(ConfigError, match="column 'speed'"):
        paired_from_episodes(df, "explicit", "analytical", "mlp-residual", metric="speed")


# -- summarize's new columns --------------------------------------------------------------------
def test_summarize_median_and_ci_columns_match_bootstrap_ci():
    df = _episodes()
    df.loc[0, "pos_err"] = np.nan  # dropped by the CI like by the mean
    out = summarize(df)
    new = ["pos_err_median", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_median", "rot_err_ci_lo", "rot_err_ci_hi"]
    assert list(out.columns[-6:]) == new
    assert list(zip(out.model, out.q_preset, strict=True)) == [
        ("analytical", "controlled"), ("mlp-residual", "controlled"), ("analytical", "aggressive"), ("none", "none")]
    for r in out.itertuples():
        sel = df[(df.model == r.model) & (df.q_preset == r.q_preset)]
        for m in ("pos_err", "rot_err"):
            lo, hi = bootstrap_ci(sel[m].to_numpy(), n_boot=2000, level=0.95, seed=BOOTSTRAP_SEED)
            assert getattr(r, f"{m}_ci_lo") == lo and getattr(r, f"{m}_ci_hi") == hi
            assert getattr(r, f"{m}_median") == pytest.approx(sel[m].median())
            assert lo <= getattr(r, f"{m}_mean") <= hi


# -- significant figures ------------------------------------------------------------------------
def test_fmt_sig():
    assert fmt_sig(1e-7) == "1.00e-07" and fmt_sig(1.234e-7) == "1.23e-07"
    assert fmt_sig(0.02678) == "0.0268"
    assert fmt_sig(12.34) == "12.3" and fmt_sig(0.5) == "0.500" and fmt_sig(100.0) == "100"
    assert fmt_sig(999.6) == "1000" and fmt_sig(12345.6) == "12346" and fmt_sig(2.5e7) == "2.50e+07"
    assert fmt_sig(0.0) == "0" and fmt_sig(-0.02678) == "-0.0268" and fmt_sig(0.02678, digits=2) == "0.027"
    assert fmt_sig(np.nan) == fmt_sig(None) == fmt_sig(np.inf) == "—"
    assert fmt_sig(np.int64(100)) == "100" and fmt_sig(np.float32(0.02678)) == "0.0268"
    assert fmt_pm(1e-7, 2e-8) == "1.00e-07 ± 2.00e-08"
    assert fmt_pm(0.3249, 0.1260) == "0.325 ± 0.126"
    assert fmt_pm(np.nan, np.nan) == "—"


def test_display_table():
    t = table1_vs_paper(summarize(_episodes()))
    shown = display_table(t)
    assert "pos. 95 % CI of mean (m)" in shown.columns and "rot. 95 % CI of mean (rad)" in shown.columns
    r = t.iloc[0]
    assert shown.iloc[0]["pos. 95 % CI of mean (m)"] == f"{fmt_sig(r.pos_err_ci_lo)}–{fmt_sig(r.pos_err_ci_hi)}"
    assert shown.iloc[0]["position error (m)"] == fmt_pm(r.pos_err_mean, r.pos_err_std)
    old = display_table(t.drop(columns=[c for c in t.columns if "_ci_" in c]))  # a table1.csv from before
    assert "pos. 95 % CI of mean (m)" not in old.columns


def test_table1_columns_are_a_subset_of_summarize_with_the_intervals():
    import pandas as pd

    from quadmppi.evaluation.runner import TABLE1_COLUMNS, summarize

    ep = pd.DataFrame({"physics": "explicit", "model": "analytical", "controller": "mppi", "q_preset": "controlled",
                       "episode": range(5), "pos_err": [0.01, 0.02, 0.03, 0.04, 0.05], "rot_err": 0.1,
                       "crashed": False, "ms_per_step": 1.0, "pos_rmse": 0.0, "pos_max": 0.0,
                       "du_mean": [1.0, 2.0, 3.0, 4.0, 5.0], "motor_limit_frac": 0.0,
                       "tilt_max": [0.1, 0.5, 0.2, 0.3, 0.1]})
    t = summarize(ep)[list(TABLE1_COLUMNS)]
    assert t.du_mean[0] == 3.0 and t.tilt_max[0] == 0.5  # mean |Δu| over episodes; peak tilt over episodes
    assert {"pos_err_median", "pos_err_ci_lo", "pos_err_ci_hi", "rot_err_ci_hi"} <= set(t.columns)
    assert t.pos_err_ci_lo[0] <= t.pos_err_mean[0] <= t.pos_err_ci_hi[0]
