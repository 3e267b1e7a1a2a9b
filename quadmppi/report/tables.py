"""What notebook 04 computes from the artifacts: Table 1 beside the paper, headlines, provenance."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from quadmppi.core.errors import ConfigError
from quadmppi.evaluation.stats import paired_comparison, paired_from_episodes

if TYPE_CHECKING:
    pass

PAPER_TABLE1 = pd.DataFrame(
    [
        ("explicit", "analytical", 0.3249, 0.1260, 0.8816, 0.4037),
        ("explicit", "mlp-paper", 0.6054, 0.2880, 1.4891, 0.3841),
        ("pybullet", "analytical", 0.3846, 0.1154, 0.9436, 0.4279),
    ],
    columns=["physics", "model", "paper_pos_err_mean", "paper_pos_err_std", "paper_rot_err_mean", "paper_rot_err_std"],
)
"""The paper's Table 1 (MPPI, Q = "controlled", 100 episodes)."""


def table1_vs_paper(table1: pd.DataFrame) -> pd.DataFrame:
    """Our Table 1 with the paper's values beside the three setups it reports, and ours/paper."""
    t = table1.merge(PAPER_TABLE1.assign(controller="mppi", q_preset="controlled"), how="left",
                     on=["physics", "model", "controller", "q_preset"])
    t["pos_ratio_ours_paper"] = t["pos_err_mean"] / t["paper_pos_err_mean"]
    t["rot_ratio_ours_paper"] = t["rot_err_mean"] / t["paper_rot_err_mean"]
    return t


def fmt_sig(value: float | np.number | np.bool_ | str | None, digits: int = 3) -> str:
    """``value`` to ``digits`` significant figures, trailing zeros kept: 1.23e-07, 0.0268, 12.3, 0.500.

    Exponent notation below 1e-4 and from 10**digits on (integers up to 1e6 print whole: 12345);
    integers and booleans as they are; NaN, None and ±inf as '—'.
    """
    if value is None or isinstance(value, str):
        return "—" if value is None else value
    if isinstance(value, bool | np.bool_):
        return str(bool(value))
    if isinstance(value, int | np.integer):
        return str(int(value))
    v = float(value)
    if not np.isfinite(v):
        return "—"
    if v == 0:
        return "0"
    if 10**digits <= abs(float(f"{v:.{digits}g}")) < 1e6:
        return f"{v:.0f}"
    out = f"{v:#.{digits}g}"
    mant, _, exp = out.partition("e")
    return mant.rstrip(".") + (f"e{exp}" if exp else "")


def fmt_pm(mean: float | np.number | None, std: float | np.number | None, digits: int = 3) -> str:
    """'mean ± std' to ``digits`` significant figures each (``fmt_sig``); '—' without a mean."""
    return "—" if pd.isna(mean) else f"{fmt_sig(mean, digits)} ± {fmt_sig(std, digits)}"


def display_table(t: pd.DataFrame) -> pd.DataFrame:
    """Table 1 with 'mean ± std' strings for the page, every number to 3 significant figures (``fmt_sig``).

    With summarize's bootstrap columns, the 95 % interval of each mean beside it; with the control-quality
    columns (mean |Δu|, steps at a motor limit, peak tilt), those beside the errors.
    """
    def col(name: str) -> pd.Series:
        return t[name] if name in t else pd.Series(np.nan, index=t.index)

    def ci(m: str) -> list[str] | None:
        if f"{m}_ci_lo" not in t:
            return None
        return [f"{fmt_sig(a)}–{fmt_sig(b)}" if pd.notna(a) else "—"
                for a, b in zip(t[f"{m}_ci_lo"], t[f"{m}_ci_hi"], strict=True)]

    cols = {
        "physics": t["physics"], "controller": t["controller"], "model": t["model"], "Q": t["q_preset"],
        "episodes": t["n_episodes"],
        "position error (m)": [fmt_pm(a, b) for a, b in zip(t.pos_err_mean, t.pos_err_std, strict=True)],
        "pos. 95 % CI of mean (m)": ci("pos_err"),
        "paper (m)": [fmt_pm(a, b) for a, b in zip(col("paper_pos_err_mean"), col("paper_pos_err_std"), strict=True)],
        "ours/paper pos": col("pos_ratio_ours_paper").map(lambda v: "" if pd.isna(v) else fmt_sig(v)),
        "rotation error (rad)": [fmt_pm(a, b) for a, b in zip(t.rot_err_mean, t.rot_err_std, strict=True)],
        "rot. 95 % CI of mean (rad)": ci("rot_err"),
        "paper (rad)": [fmt_pm(a, b) for a, b in zip(col("paper_rot_err_mean"), col("paper_rot_err_std"),
                                                     strict=True)],
        "ours/paper rot": col("rot_ratio_ours_paper").map(lambda v: "" if pd.isna(v) else fmt_sig(v)),
        "crash rate": t["crash_rate"].map(lambda v: f"{v:.2f}"),
        "mean |Δu| (RPM/step)": col("du_mean").map(fmt_sig) if "du_mean" in t else None,
        "steps at a motor limit": col("motor_limit_frac").map(fmt_sig) if "motor_limit_frac" in t else None,
        "peak tilt (rad)": col("tilt_max").map(fmt_sig) if "tilt_max" in t else None,
        "ms / MPPI step": t["ms_per_step"].map(lambda v: "" if pd.isna(v) else fmt_sig(v)),
    }
    return pd.DataFrame({k: v for k, v in cols.items() if v is not None})


def row(table1: pd.DataFrame, physics: str, model: str, q: str = "controlled") -> pd.Series | None:
    """The first row of ``table1`` for ``physics``, ``model`` and Q preset ``q``, or None where it has none."""
    sel = table1[(table1.physics == physics) & (table1.model == model) & (table1.q_preset == q)]
    return None if sel.empty else sel.iloc[0]


def load_trace(results_dir: str | Path, physics: str, model: str, controller: str = "mppi",
               q: str = "controlled") -> dict | None:
    """A saved trace, ``<results_dir>/traces/<physics>-<model>-<controller>-<q>.npz``, as a dict of arrays.

    None where the file does not exist.
    """
    path = Path(results_dir) / "traces" / f"{physics}-{model}-{controller}-{q}.npz"
    if not path.exists():
        return None
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


# -- what notebook 04 shows (read-only: nothing here writes into results/) -----------------------

PREDICTION_COLUMNS = ["physics", "model", "horizon_s", "pos_err_m", "att_err_rad", "n_episodes"]
"""The columns of the collected prediction error (docs/design.md``prediction_error.csv``)."""


def paper_row(physics: str, model: str) -> pd.Series | None:
    """The paper's Table 1 row of a setup (from :data:`PAPER_TABLE1`), or None where it reports none."""
    p = PAPER_TABLE1
    sel = p[(p.physics == physics) & (p.model == model)]
    return None if sel.empty else sel.iloc[0]


def _row_label(model: str) -> str:
    from quadmppi.models.registry import NO_MODEL

    return "PID" if model == NO_MODEL else f"MPPI-{model}"


def paired_statements(episodes: pd.DataFrame, metric: str = "pos_err", q_preset: str = "controlled") -> list[str]:
    """One sentence per comparison a reader asks for, each paired over the same episodes with its 95 % interval.

    Per physics, MPPI-analytical against the PID, and every other model against MPPI-analytical.
    """
    from quadmppi.models.registry import NO_MODEL

    out = []
    for ph in episodes["physics"].unique():
        sel = episodes[(episodes.physics == ph) & (episodes.q_preset == q_preset)]
        models = [m for m in sel["model"].unique() if m != "analytical"]
        if "analytical" not in set(sel["model"]):
            continue
        pairs = [(NO_MODEL, "analytical")] if (episodes[(episodes.physics == ph)].model == NO_MODEL).any() else []
        pairs += [("analytical", m) for m in models]
        for a, b in pairs:
            try:
                r = paired_from_episodes(episodes, ph, a, b, q_preset=q_preset, metric=metric)
            except ConfigError:
                continue
            out.append(f"**{ph}**: " + r.describe(_row_label(a), _row_label(b)))
    return out


def load_prediction_errors(results_dir: str | Path) -> pd.DataFrame:
    """Every ``results/prediction/<physics>-<learned model>.csv`` of the registered (and staged) physics and models.

    In one frame with :data:`PREDICTION_COLUMNS` (the analytical/oracle rows, repeated in each file
    of a physics, once). Reads only; an empty frame where notebook 02 has written nothing.
    """
    from quadmppi.models.registry import LEARNED_NAMES
    from quadmppi.sim.physics import PHYSICS_NAMES, STAGED_PHYSICS_NAMES

    d = Path(results_dir) / "prediction"
    files = [d / f"{ph}-{m}.csv" for ph in PHYSICS_NAMES + STAGED_PHYSICS_NAMES for m in LEARNED_NAMES]
    frames = [pd.read_csv(f) for f in files if f.exists()]
    if not frames:
        return pd.DataFrame(columns=PREDICTION_COLUMNS)
    pred = pd.concat(frames, ignore_index=True).drop_duplicates(["physics", "model", "horizon_s"])
    return pred[PREDICTION_COLUMNS].reset_index(drop=True)


def load_traces(results_dir: str | Path, physics: str, models: Iterable[str] | None = None, q: str = "controlled",
                pid: bool = False) -> dict[str, dict]:
    """The saved figure-8 traces of ``physics`` by name.

    The PID's first (with ``pid``), then MPPI with each model of the registry
    (``quadmppi.models.MODEL_NAMES``, or ``models``) under Q preset ``q``; setups without a trace
    file are left out.
    """
    from quadmppi.models.registry import MODEL_NAMES, NO_MODEL

    out = {}
    if pid:
        tr = load_trace(results_dir, physics, NO_MODEL, "pid", NO_MODEL)
        if tr is not None:
            out["pid"] = tr
    for m in MODEL_NAMES if models is None else models:
        tr = load_trace(results_dir, physics, m, q=q)
        if tr is not None:
            out[m] = tr
    return out


def preset_traces(table1: pd.DataFrame, results_dir: str | Path, physics: str = "explicit",
                  model: str = "analytical") -> dict[str, dict]:
    """The figure-8 trace of MPPI with ``model`` under each Q preset that ``table1`` has a row for, by preset."""
    presets = table1[(table1.physics == physics) & (table1.model == model) & (table1.controller == "mppi")]
    out = {}
    for q in presets.q_preset.unique():
        tr = load_trace(results_dir, physics, model, q=q)
        if tr is not None:
            out[q] = tr
    return out


def preset_comparison(table1: pd.DataFrame, results_dir: str | Path, physics: str = "explicit",
                      model: str = "analytical") -> pd.DataFrame:
    """The Q presets side by side, indexed by preset.

    The Table 1 means over all episodes and, from the saved figure-8 trace, that episode's maximum
    position error and maximum |roll|, |pitch|.
    """
    from quadmppi.core import rotations

    rows = []
    for q, tr in preset_traces(table1, results_dir, physics, model).items():
        r = row(table1, physics, model, q)
        err = np.linalg.norm(tr["states"][:, :3] - tr["ref"][:, :3], axis=1)
        rpy = rotations.quat_to_rpy(tr["states"][:, 3:7])
        rows.append({"Q": q, "mean position error, all episodes (m)": round(float(r.pos_err_mean), 4),
                     "this episode: max error (m)": round(float(err.max()), 4),
                     "max |roll|, |pitch| (rad)": round(float(np.abs(rpy[:, :2]).max()), 3),
                     "rotation error, all episodes (rad)": round(float(r.rot_err_mean), 4)})
    cols = ["Q", "mean position error, all episodes (m)", "this episode: max error (m)", "max |roll|, |pitch| (rad)",
            "rotation error, all episodes (rad)"]
    return pd.DataFrame(rows, columns=cols).set_index("Q")


def dataset_summary(data_dir: str | Path) -> pd.DataFrame:
    """Every dataset in ``data_dir``, one row per physics.

    Each is loaded (and so validated) with :func:`quadmppi.data.dataset.load_dataset`, one at a time.
    """
    from quadmppi.data.dataset import load_dataset

    rows = []
    for path in sorted(Path(data_dir).glob("*.parquet")):
        if path.name.startswith("."):  # a temporary file of a write in progress
            continue
        ds = load_dataset(path)
        meta, cfg = ds.meta, ds.meta["config"]
        del ds
        tasks = pd.Series([t["kind"] for t in meta["tasks"]]).value_counts()
        rows.append({"physics": cfg["physics"], "episodes": cfg["n_episodes"], "drones": cfg["n_drones"],
                     "rows": meta["rows"], "size (MB)": round(path.stat().st_size / 1e6, 1),
                     "tasks": ", ".join(f"{k} {v}" for k, v in tasks.items()),
                     "low-altitude fraction": cfg["low_altitude_fraction"],
                     "PID pos. error (m)": round(meta["pid_pos_err_m"]["noise_free"], 4), "wall (s)": meta["wall_s"]})
    cols = ["physics", "episodes", "drones", "rows", "size (MB)", "tasks", "low-altitude fraction",
            "PID pos. error (m)", "wall (s)"]
    return pd.DataFrame(rows, columns=cols).set_index("physics")


RESULT_TABLES = ("sweep.csv", "eval_timings.csv", "timings.csv")
"""The result files the report shows as tables, in page order (the MPPI benchmark is in docs/measurements/)."""


def result_tables(results_dir: str | Path, names: Iterable[str] = RESULT_TABLES) -> dict[str, pd.DataFrame]:
    """The tables of ``results_dir`` by file name, in the order of ``names``.

    Missing or empty files (the smoke profile's sweep) are left out.
    """
    out = {}
    for name in names:
        f = Path(results_dir) / name
        if not f.exists():
            continue
        try:
            df = pd.read_csv(f)
        except pd.errors.EmptyDataError:
            continue
        if len(df):
            out[name] = df
    return out


# -- control quality against the PID, the generalisation set --------------------------------------------------


def smoothness_vs_pid(episodes: pd.DataFrame, limit: float = 2.0) -> pd.DataFrame:
    """Every MPPI row's mean |Δu| against the PID's on the same episodes (the first n of its physics' PID episodes).

    Two ratios of means: over all the row's episodes, and over those that neither controller crashed — a
    crashing drone's commands chatter (a crashed PID line at 80–180 RPM per step against ≈ 15 in flight), so
    the first ratio flatters whichever controller crashes less. ``within`` says whether both are ≤ ``limit``.
    """
    from quadmppi.models.registry import NO_MODEL

    keys = ["physics", "model", "q_preset"]
    pids = {ph: g.set_index("episode") for ph, g in episodes[episodes.model == NO_MODEL].groupby("physics")}
    rows = []
    for (ph, model, q), g in episodes[episodes.controller == "mppi"].groupby(keys, sort=False):
        g = g.set_index("episode")
        if ph not in pids or not g.index.isin(pids[ph].index).all():
            continue
        p = pids[ph].loc[g.index]
        ok = ~(g.crashed.to_numpy(bool) | p.crashed.to_numpy(bool))
        m_all, p_all, m_ok, p_ok = g.du_mean.mean(), p.du_mean.mean(), g.du_mean[ok].mean(), p.du_mean[ok].mean()
        r_all, r_ok = m_all / p_all, m_ok / p_ok
        rows.append([ph, model, q, len(g), int(ok.sum()), m_all, p_all, r_all, m_ok, p_ok, r_ok,
                     bool(r_all <= limit and r_ok <= limit)])
    return pd.DataFrame(rows, columns=keys + ["episodes", "neither crashed", "MPPI |Δu|", "PID |Δu|", "ratio, all",
                                             "MPPI |Δu|, neither crashed", "PID |Δu|, neither crashed",
                                             "ratio, neither crashed", "within"])


def generalisation_families(families: pd.DataFrame, metric: str = "pos_err_mean") -> pd.DataFrame:
    """``metric`` per setup (rows) and shape family × start (columns), from ``results/gen_families.csv``."""
    f = families.assign(setup=[_row_label(m) for m in families["model"]])
    return f.pivot_table(index=["physics", "setup"], columns=["task", "start"], values=metric, sort=False)


# -- MPPI tuned by search (quadmppi.tune) ------------------------------------------------------------------------
def search_results(searched_dir: str | Path) -> dict[str, dict]:
    """The search results (``quadmppi.tune``'s JSON) in ``searched_dir`` by ``<physics>-<model>``; none: {}."""
    out = {}
    for path in sorted(Path(searched_dir).glob("*.json")):
        try:
            res = json.loads(path.read_text())
            out[f"{res['physics']}-{res['model']}"] = res
        except (OSError, ValueError, KeyError) as e:
            raise ConfigError(f"{path} is not a search result of quadmppi.tune ({type(e).__name__}: {e})") from e
    return out


def search_trials(result: dict) -> pd.DataFrame:
    """One row per trial of a search result: its settings, metrics and whether ASHA stopped it early."""
    rows = []
    for t in result["trials"]:
        c = t["config"]
        rows.append({"K": c.get("K"), "T": c.get("T"), "sigma": c.get("sigma"), "ess": c.get("ess"),
                     **{f"q_{b}": c.get(f"q_{b}") for b in ("pos", "rpy", "vel", "rate")},
                     **{k: t.get(k) for k in ("objective", "pos_err", "rot_err", "crash_rate", "ms_per_step",
                                              "episodes")},
                     "stopped_early": bool(t.get("stopped_early")), "over_budget": bool(t.get("over_budget")),
                     "hand": bool(t.get("hand"))})
    return pd.DataFrame(rows)


def searched_vs_hand(episodes: pd.DataFrame, table1: pd.DataFrame, results: dict[str, dict]) -> pd.DataFrame:
    """Per searched physics × model on the evaluation set: hand-tuned vs searched, paired over the same episodes.

    The hand-tuned row is the search's base preset (``evaluation.runner.search_base``), the one whose Q blocks it
    scaled. Columns: that preset, the two rows' mean position and rotation errors, the searched row's position
    error change (negative: lower) with its 95 % interval, the ms per MPPI step of both, and the searched
    settings. Search results without both rows in ``episodes`` are left out.
    """
    from quadmppi.evaluation.runner import search_base

    rows = []
    for res in results.values():
        ph, m, hand = res["physics"], res["model"], search_base(res)
        a = episodes[(episodes.physics == ph) & (episodes.model == m) & (episodes.q_preset == hand)]
        b = episodes[(episodes.physics == ph) & (episodes.model == m) & (episodes.q_preset == "searched")]
        if a.empty or b.empty:
            continue
        both = a[["episode", "pos_err", "rot_err"]].merge(b[["episode", "pos_err", "rot_err"]], on="episode",
                                                          suffixes=("", "_s")).sort_values("episode")
        p = paired_comparison(both.pos_err.to_numpy(), both.pos_err_s.to_numpy())
        ra, rb = row(table1, ph, m, hand), row(table1, ph, m, "searched")
        best = res["best"]
        rows.append({"physics": ph, "model": m, "hand-tuned preset": hand, "episodes": p.n,
                     "hand-tuned: pos (m)": p.mean_a, "searched: pos (m)": p.mean_b, "pos change": -p.rel_improvement,
                     "95 % CI": f"{-p.rel_ci[1]:+.0%} … {-p.rel_ci[0]:+.0%}", "significant": p.significant,
                     "hand-tuned: rot (rad)": both.rot_err.mean(), "searched: rot (rad)": both.rot_err_s.mean(),
                     "hand-tuned: ms/step": None if ra is None else ra.ms_per_step,
                     "searched: ms/step": None if rb is None else rb.ms_per_step,
                     "searched K, T, σ, ESS": f"{best['K']}, {best['T']}, {best['sigma']:.4g}, {best['ess']:.3g}"})
    return pd.DataFrame(rows)
