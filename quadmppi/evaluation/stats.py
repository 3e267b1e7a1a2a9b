"""Statistics a reviewer asks for: bootstrap confidence intervals and paired model comparisons.

Table 1 reports a mean over the same seeded episodes for every setup, so two setups of one physics
are compared *paired*: episode i of model a against episode i of model b, resampling the episode
indices jointly (the per-task difficulty cancels). All intervals are percentile bootstrap intervals,
deterministic for a seed (a numpy ``Generator``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd

from quadmppi.core.errors import ConfigError

BOOTSTRAP_SEED = 0
"""The seed of every bootstrap in the tables (summarize's CI columns)."""

_CHUNK = 1 << 20
"""At most this many resampled values are held at once (bounds the memory for long inputs)."""


def _check(n_boot: int, level: float) -> None:
    if not isinstance(n_boot, int | np.integer) or isinstance(n_boot, bool) or n_boot < 1:
        raise ConfigError(f"n_boot={n_boot!r} is not allowed: it must be an integer ≥ 1")
    if not (isinstance(level, float | int) and 0 < level < 1):
        raise ConfigError(f"level={level!r} is not allowed: it must be a number in (0, 1), e.g. 0.95")


def _resampled_means(columns: list[np.ndarray], n_boot: int, seed: int) -> list[np.ndarray]:
    """Means of ``n_boot`` bootstrap resamples of each column, the same episode indices for all."""
    n = len(columns[0])
    rng = np.random.default_rng(seed)
    rows = max(1, _CHUNK // n)
    out = [np.empty(n_boot) for _ in columns]
    for start in range(0, n_boot, rows):
        stop = min(n_boot, start + rows)
        idx = rng.integers(0, n, size=(stop - start, n))
        for o, c in zip(out, columns, strict=True):
            o[start:stop] = c[idx].mean(axis=1)
    return out


def _interval(samples: np.ndarray, level: float) -> tuple[float, float]:
    a = (1 - level) / 2
    lo, hi = np.quantile(samples, [a, 1 - a])
    return float(lo), float(hi)


def bootstrap_ci(values: npt.ArrayLike, n_boot: int = 2000, level: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap confidence interval (lo, hi) of the mean of ``values``.

    NaN values are dropped; no value left gives (nan, nan), a single value (v, v). The same seed
    gives the same interval.
    """
    _check(n_boot, level)
    x = np.asarray(values, dtype=float).ravel()
    x = x[~np.isnan(x)]
    if len(x) == 0:
        return float("nan"), float("nan")
    if len(x) == 1:
        return float(x[0]), float(x[0])
    (means,) = _resampled_means([x], n_boot, seed)
    return _interval(means, level)


def _pct(v: float, digits: int) -> str:
    return f"{100 * v:.{digits}f}".replace("-", "−")


@dataclass(frozen=True)
class PairedResult:
    """Model b against model a over the same episodes (per-episode errors, lower is better)."""

    n: int
    """Episodes in the comparison (pairs with a NaN on either side are dropped)."""
    mean_a: float
    mean_b: float
    rel_improvement: float
    """1 − mean(b)/mean(a): 0.39 means b's mean error is 39 % lower than a's; negative: b is worse."""
    rel_ci: tuple[float, float]
    """Bootstrap interval of ``rel_improvement`` (episode indices resampled jointly)."""
    mean_diff: float
    """mean(b) − mean(a), in the metric's unit (negative: b is better)."""
    diff_ci: tuple[float, float]
    """Bootstrap interval of ``mean_diff``."""
    level: float
    """Confidence level of both intervals, e.g. 0.95."""
    significant: bool
    """Whether ``diff_ci`` excludes 0."""

    def describe(self, name_a: str, name_b: str) -> str:
        """The comparison in words.

        E.g. 'mlp-residual is 39 % lower than analytical (95 % CI 31–46 %, paired over 100 episodes)';
        'not significant' where the interval contains 0.
        """
        lvl = f"{100 * self.level:g} %"
        lo, hi = self.rel_ci
        r = self.rel_improvement
        if not np.isfinite(r):
            return f"{name_b} vs {name_a}: no relative difference (mean error of {name_a} is {self.mean_a:g})"
        if r >= 0:
            what, lo, hi = "lower", lo, hi
        else:
            what, r, lo, hi = "higher", -r, -hi, -lo  # the interval of the increase
        digits = 0 if max(abs(r), abs(lo), abs(hi)) >= 0.1 else 1
        sep = " to " if lo < 0 else "–"
        ci = f"{lvl} CI {_pct(lo, digits)}{sep}{_pct(hi, digits)} %, paired over {self.n} episodes"
        head = f"{name_b} is {_pct(r, digits)} % {what} than {name_a}"
        if r == 0:
            head = f"{name_b} and {name_a} have the same mean error"
        return f"{head} ({ci})" if self.significant else f"{head}, not significant ({ci})"


def paired_comparison(a: npt.ArrayLike, b: npt.ArrayLike, n_boot: int = 2000, level: float = 0.95,
                      seed: int = 0) -> PairedResult:
    """Compare per-episode errors ``b`` with ``a`` over the same, aligned episodes.

    a[i] and b[i] are episode i. Pairs with a NaN on either side are dropped. ConfigError when the
    lengths differ or no pair is left.
    """
    _check(n_boot, level)
    a = np.asarray(a, dtype=float).ravel()
    b = np.asarray(b, dtype=float).ravel()
    if len(a) != len(b):
        raise ConfigError(f"paired comparison needs the same episodes on both sides: len(a)={len(a)}, "
                          f"len(b)={len(b)}")
    keep = ~(np.isnan(a) | np.isnan(b))
    a, b = a[keep], b[keep]
    if len(a) == 0:
        raise ConfigError("paired comparison: no episode has a value on both sides")
    ma, mb = float(a.mean()), float(b.mean())
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = 1 - mb / ma if ma != 0 else float("nan")
        if len(a) == 1:
            rel_ci, diff_ci = (rel, rel), (mb - ma, mb - ma)
        else:
            ra, rb = _resampled_means([a, b], n_boot, seed)
            rel_ci = _interval(1 - rb / ra, level) if np.all(ra != 0) else (float("nan"), float("nan"))
            diff_ci = _interval(rb - ra, level)
    significant = bool(diff_ci[0] > 0 or diff_ci[1] < 0)
    return PairedResult(n=len(a), mean_a=ma, mean_b=mb, rel_improvement=float(rel),
                        rel_ci=(float(rel_ci[0]), float(rel_ci[1])), mean_diff=mb - ma,
                        diff_ci=(float(diff_ci[0]), float(diff_ci[1])), level=level, significant=significant)


_NO_MODEL = "none"
"""The PID rows' model and q_preset (``models.registry.NO_MODEL``; not imported: it pulls in torch)."""


def _setup_rows(df: pd.DataFrame, physics: str, model: str, q_preset: str, metric: str) -> pd.Series:
    q = _NO_MODEL if model == _NO_MODEL else q_preset
    sel = df[(df["physics"] == physics) & (df["model"] == model) & (df["q_preset"] == q)]
    if sel.empty:
        have = sorted(set(map(tuple, df.loc[df["physics"] == physics, ["model", "q_preset"]].to_numpy())))
        raise ConfigError(f"no episodes for physics={physics!r}, model={model!r}, q_preset={q!r}; "
                          f"this frame has (model, q_preset) {have} for that physics")
    if sel["episode"].duplicated().any():
        raise ConfigError(f"physics={physics!r}, model={model!r}, q_preset={q!r} has duplicate episode numbers "
                          "(more than one controller or run?); give one row per episode")
    return sel.set_index("episode")[metric].astype(float)


def paired_from_episodes(episodes_df: pd.DataFrame, physics: str, model_a: str, model_b: str,
                         q_preset: str = "controlled", metric: str = "pos_err", **kw: int | float) -> PairedResult:
    """:func:`paired_comparison` of two setups of one physics from their per-episode rows.

    The rows are those of ``results/episodes.parquet``, aligned by ``episode`` (the PID,
    model 'none', is matched on its q_preset 'none'). ``kw`` goes to :func:`paired_comparison`
    (n_boot, level, seed). ConfigError when a setup has no rows or the two do not cover the same episodes.
    """
    for c in ("physics", "model", "q_preset", "episode", metric):
        if c not in episodes_df.columns:
            raise ConfigError(f"episodes frame has no column {c!r}; it has {list(episodes_df.columns)}")
    a = _setup_rows(episodes_df, physics, model_a, q_preset, metric)
    b = _setup_rows(episodes_df, physics, model_b, q_preset, metric)
    if set(a.index) != set(b.index):
        only_a, only_b = sorted(set(a.index) - set(b.index)), sorted(set(b.index) - set(a.index))
        raise ConfigError(f"{model_a} and {model_b} on {physics} do not cover the same episodes "
                          f"(only {model_a}: {only_a[:5]}, only {model_b}: {only_b[:5]}; first five shown)")
    idx = a.index.sort_values()
    return paired_comparison(a.loc[idx].to_numpy(), b.loc[idx].to_numpy(), **kw)
