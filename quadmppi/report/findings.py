"""The report's findings as numbers read from the build's results: the key results, the headline tables.

Every number the main page's prose states comes from here (or from a table built here), so that the text and the
tables cannot disagree. Nothing here writes into ``results/``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from quadmppi.core.errors import ConfigError
from quadmppi.evaluation.stats import PairedResult, paired_comparison, paired_from_episodes
from quadmppi.models.registry import NO_MODEL as PID  # the PID's rows have no model
from quadmppi.report.paper import MISSING, fmt_number, fmt_percent
from quadmppi.report.tables import PAPER_TABLE1, row

CONTROL_LABELS = {"none": "PID", "analytical": "MPPI · analytical", "mlp-paper": "MPPI · mlp-paper",
                  "mlp-residual": "MPPI · mlp-residual", "oracle": "MPPI · oracle"}
"""How a row's controller and model are named in every table."""


def setup_label(model: str) -> str:
    """'PID', 'MPPI · analytical', …: the controller and model of a row in words."""
    return CONTROL_LABELS.get(model, f"MPPI · {model}")


def paired(episodes: pd.DataFrame, physics: str, model_a: str, model_b: str, q: str = "controlled",
           metric: str = "pos_err") -> PairedResult | None:
    """Model b against model a over the same episodes of ``physics`` (None where either has no rows)."""
    try:
        return paired_from_episodes(episodes, physics, model_a, model_b, q_preset=q, metric=metric)
    except ConfigError:
        return None


def ratio_text(r: PairedResult | None) -> str:
    """Mean b / mean a with its 95 % interval, e.g. '0.73× [0.69, 0.76]'; — where there is no comparison."""
    if r is None or not np.isfinite(r.rel_improvement):
        return MISSING
    lo, hi = 1 - r.rel_ci[1], 1 - r.rel_ci[0]
    return f"{fmt_number(1 - r.rel_improvement)}× [{fmt_number(lo)}, {fmt_number(hi)}]"


def reproduction_table(t1: pd.DataFrame) -> pd.DataFrame:
    """The paper's three setups beside ours (Q 'controlled'): mean position and rotation error, ratio ours/paper."""
    rows = []
    for p in PAPER_TABLE1.itertuples():
        r = row(t1, p.physics, p.model)
        ours = (r.pos_err_mean, r.rot_err_mean, int(r.n_episodes)) if r is not None else (np.nan, np.nan, 0)
        rows.append({"world": p.physics, "controller · model": setup_label(p.model), "episodes": ours[2],
                     "paper: position (m)": p.paper_pos_err_mean, "ours: position (m)": ours[0],
                     "paper: rotation (rad)": p.paper_rot_err_mean, "ours: rotation (rad)": ours[1],
                     "ours / paper (position)": ours[0] / p.paper_pos_err_mean})
    return pd.DataFrame(rows)


def _world_rows(t1: pd.DataFrame, physics: list[str], q: str) -> list[tuple[str, tuple, dict]]:
    """(world, Table 1 row, the columns every world table shows) of the PID and the MPPI rows under Q ``q``."""
    out = []
    for ph in physics:
        for r in t1[(t1.physics == ph) & ((t1.q_preset == q) | (t1.model == PID))].itertuples():
            out.append((ph, r, {"world": ph, "controller · model": setup_label(r.model), "episodes": int(r.n_episodes),
                                "mean position error (m)": r.pos_err_mean, "crash rate": r.crash_rate,
                                "mean |Δu| (RPM/step)": r.du_mean}))
    return out


def world_table(t1: pd.DataFrame, episodes: pd.DataFrame, physics: list[str], q: str = "controlled") -> pd.DataFrame:
    """Per world and row (PID, MPPI with each model): mean position error, crash rate, mean |Δu|, vs analytical.

    The last column: the row's mean error ÷ MPPI · analytical's, paired over the same episodes (95 % interval).
    """
    return pd.DataFrame([{**cols, "error / analytical's [95 % CI]": MISSING if r.model in (PID, "analytical")
                          else ratio_text(paired(episodes, ph, "analytical", r.model, q))}
                         for ph, r, cols in _world_rows(t1, physics, q)])


def realistic_table(t1: pd.DataFrame, episodes: pd.DataFrame, physics: list[str], q: str = "controlled"
                    ) -> pd.DataFrame:
    """The realistic worlds' rows with their paired ratios to MPPI · analytical, the oracle and the PID."""
    refs = {"÷ analytical": "analytical", "÷ oracle": "oracle", "÷ PID": PID}
    rows = []
    for ph, r, cols in _world_rows(t1, physics, q):
        rows.append({**cols, **{name: MISSING if r.model == ref else ratio_text(paired(episodes, ph, ref, r.model, q))
                                for name, ref in refs.items()}})
    return pd.DataFrame(rows)


def plain_vs_extended(episodes: pd.DataFrame, plain_episodes: pd.DataFrame) -> pd.DataFrame:
    """The paper's plain MPPI against ours (EXTENDED_MPPI) paired on the same episodes (the plain run's first n).

    Per world and model: episodes, both mean position errors, ours ÷ plain with its 95 % interval, both mean |Δu|.
    """
    rows = []
    if plain_episodes is None or not len(plain_episodes):
        return pd.DataFrame(rows)
    for (ph, m), p in plain_episodes.groupby(["physics", "model"], sort=False):
        ours = episodes[(episodes.physics == ph) & (episodes.model == m) & (episodes.q_preset == "controlled")]
        ours = ours.set_index("episode").reindex(p["episode"].to_numpy())
        if ours["pos_err"].isna().any():
            continue
        r = paired_comparison(p["pos_err"].to_numpy(), ours["pos_err"].to_numpy())
        rows.append({"world": ph, "model": m, "episodes": len(p), "plain: position (m)": p["pos_err"].mean(),
                     "ours: position (m)": ours["pos_err"].mean(), "ours ÷ plain [95 % CI]": ratio_text(r),
                     "plain: crash rate": p["crashed"].mean(), "ours: crash rate": ours["crashed"].astype(float).mean(),
                     "plain: |Δu| (RPM/step)": p["du_mean"].mean(), "ours: |Δu| (RPM/step)": ours["du_mean"].mean()})
    return pd.DataFrame(rows)


def residual_size(physics: str, models_dir: str | Path, data_dir: str | Path) -> dict[str, float]:
    """How much the residual network of ``physics`` adds to its analytical base, on the test split.

    ``residual_m_s2``/``residual_rad_s2``: mean |residual| of the linear (m/s²) and angular (rad/s²) accelerations
    the network outputs; ``step_change_max``: the largest difference its step makes to any state component against
    the base alone; ``target_scale``: the largest scale of the output normaliser (the spread of the training
    targets). Empty where the model or dataset is missing.
    """
    import torch

    from quadmppi.data.dataset import load_dataset
    from quadmppi.learning.checkpoints import get_model
    from quadmppi.learning.training import transitions

    ck, data = Path(models_dir) / f"{physics}-mlp-residual.pt", Path(data_dir) / f"{physics}.parquet"
    if not ck.exists() or not data.exists():
        return {}
    model = get_model(physics, "mlp-residual", models_dir, data_dir)
    x, u, _ = transitions(load_dataset(data).split("test"), model)
    with torch.no_grad():
        out = model.predict(x, u)
        change = (model.step(x, u) - model.integrate(x, u, torch.zeros_like(out))).abs().max()
    return {"residual_m_s2": float(out[:, :3].abs().mean()), "residual_rad_s2": float(out[:, 3:].abs().mean()),
            "step_change_max": float(change), "target_scale": float(model.out_norm.scale.max()),
            "samples": int(len(x))}


def generalisation_ratios(gen_table: pd.DataFrame, model: str = "analytical") -> pd.DataFrame:
    """Per world: the generalisation set's mean position error of MPPI · ``model`` and the PID's, their ratio.

    With both crash rates.
    """
    rows = []
    for ph, g in gen_table.groupby("physics", sort=False):
        g = g.set_index("model")
        if PID not in g.index or model not in g.index:
            continue
        rows.append({"world": ph, f"{setup_label(model)} (m)": g.loc[model, "pos_err_mean"],
                     "PID (m)": g.loc[PID, "pos_err_mean"],
                     "MPPI ÷ PID": g.loc[model, "pos_err_mean"] / g.loc[PID, "pos_err_mean"],
                     "MPPI crash rate": g.loc[model, "crash_rate"], "PID crash rate": g.loc[PID, "crash_rate"]})
    return pd.DataFrame(rows)


def slow_family(slow_episodes: pd.DataFrame | None) -> pd.DataFrame:
    """The slow, smooth family (``results/slow_episodes.parquet``): every MPPI row against the PID, paired.

    Per world and model: the episodes paired, both mean position errors, MPPI ÷ PID with its 95 % interval (as text;
    ``ratio`` and the interval's low end ``ratio_lo`` as numbers, for :func:`slow_sentence`), the share of episodes
    where MPPI's error is at or below the PID's, both crash rates.
    """
    rows: list[dict] = []
    if slow_episodes is None or not len(slow_episodes):
        return pd.DataFrame(rows)
    for ph, g in slow_episodes.groupby("physics", sort=False):
        pid = g[g.model == PID].set_index("episode")
        for m in [m for m in dict.fromkeys(g.model) if m != PID]:
            r = paired(slow_episodes, ph, PID, m)
            if r is None:
                continue
            mp = g[g.model == m].set_index("episode").reindex(pid.index)
            rows.append({"world": ph, "controller · model": setup_label(m), "paired episodes": r.n,
                         "PID (m)": r.mean_a, "MPPI (m)": r.mean_b, "MPPI ÷ PID [95 % CI]": ratio_text(r),
                         "ratio": 1 - r.rel_improvement, "ratio_lo": 1 - r.rel_ci[1],
                         "MPPI ≤ PID (share of episodes)": float(np.mean(mp["pos_err"] <= pid["pos_err"])),
                         "MPPI crash rate": float(mp["crashed"].mean()),
                         "PID crash rate": float(pid["crashed"].mean())})
    return pd.DataFrame(rows)


def slow_best(slow: pd.DataFrame) -> pd.DataFrame:
    """Per world, the row of :func:`slow_family` of MPPI's best model there (the lowest mean error, no crash)."""
    if not len(slow):
        return slow
    ok = slow[slow["MPPI crash rate"] == 0]
    return ok.loc[ok.groupby("world", sort=False)["MPPI (m)"].idxmin()].reset_index(drop=True)


def slow_sentence(best: pd.DataFrame) -> str:
    """The slow family's finding in one sentence, from :func:`slow_best`'s rows."""
    above = best[best["ratio"] > 1]
    where = ("at or below the PID's in every world" if not len(above) else
             "above the PID's on " + ", ".join(
                 f"`{r['world']}` ({r['MPPI ÷ PID [95 % CI]']}" + (", not significant)" if r["ratio_lo"] <= 1 else ")")
                 for _, r in above.iterrows()))
    return (f"**On slow, smooth references** (0.2–1 m/s, from rest) MPPI with its best model flies "
            f"{fmt_number(best['ratio'].min())}–{fmt_number(best['ratio'].max())}× the PID's mean error, paired per "
            f"world over {int(best['paired episodes'].min())} episodes: {where}.")


def peer_speedup(bench: pd.DataFrame | None, model: str, episodes: int = 1) -> tuple[float, float]:
    """The range of (fastest peer's ms per step) ÷ (our compiled MPPI's) over the benchmark's K × T rows."""
    if bench is None or not len(bench):
        return (np.nan, np.nan)
    sel = bench[(bench.impl == "quadmppi-compiled") & (bench.model == model) & (bench.episodes == episodes)]
    r = sel["peer_over_ours"].dropna()
    return (float(r.min()), float(r.max())) if len(r) else (np.nan, np.nan)


def key_results(t1: pd.DataFrame, episodes: pd.DataFrame, gen_table: pd.DataFrame | None,
                targets: pd.DataFrame | None, bench: pd.DataFrame | None,
                actuators: pd.DataFrame | None = None, slow: pd.DataFrame | None = None) -> list[str]:
    """The key results as short markdown sentences, every number from the build's results.

    ``actuators``: results/actuators.csv (the identified actuator of each world), named where a world has one.
    ``slow``: :func:`slow_family`'s table.
    """
    out = []
    rep = reproduction_table(t1)
    if rep["ours: position (m)"].notna().any():
        parts = [f"{r['controller · model'].replace('MPPI · ', '')} on {r['world']} "
                 f"{fmt_number(r['ours: position (m)'])} m (paper {fmt_number(r['paper: position (m)'])} m)"
                 for _, r in rep.iterrows()]
        out.append("**The paper's three setups**, flown by our MPPI with the paper's Q: " + "; ".join(parts) + ".")
    aero = paired(episodes, "pybullet-aero", "analytical", "mlp-residual")
    oracle = row(t1, "pybullet-aero", "oracle")
    if aero is not None:
        out.append(f"**With drag and ground effect** (pybullet-aero) the residual network's error is "
                   f"{ratio_text(aero)} the analytical model's, paired over {aero.n} episodes"
                   + (f"; the exact model reaches {fmt_number(oracle.pos_err_mean)} m." if oracle is not None else "."))
    for ph in ("realistic", "realistic-random"):
        a, res, o = (row(t1, ph, m) for m in ("analytical", "mlp-residual", "oracle"))
        if a is None or res is None:
            continue
        vs_o = paired(episodes, ph, "oracle", "mlp-residual")
        out.append(f"**In `{ph}`** (motor lag, latency, battery sag, wind, estimate noise"
                   + (", a new drone every episode" if ph.endswith("random") else "")
                   + ") MPPI with the analytical model, its actuator identified from the world's dataset"
                   + (f" ({_actuator(actuators, ph)})" if _actuator(actuators, ph) else "")
                   + f", flies {fmt_number(a.pos_err_mean)} m with {fmt_percent(a.crash_rate)} crashed; with the "
                   f"residual network {fmt_number(res.pos_err_mean)} m with {fmt_percent(res.crash_rate)} crashed, "
                   f"{ratio_text(vs_o)} the exact model's error.")
    if targets is not None and len(targets) and "all" in set(targets["family"]):
        allrow = targets.set_index("family").loc["all"]
        met = [f for f, ok in zip(targets["family"], targets["target_50pct_met"], strict=True) if ok and f != "all"]
        out.append(f"**On 55 real Crazyflie flights** (open loop) the residual network's position error at 0.5 s is "
                   f"{fmt_percent(allrow['reduction_vs_fitted'])} below the fitted physics'; the 50 % target is met on "
                   + (", ".join(met) if met else "no family") + ".")
    if gen_table is not None and len(gen_table):
        g = generalisation_ratios(gen_table)
        if len(g):
            ideal = g[~g.world.str.startswith("realistic")]
            if len(ideal):
                out.append(f"**On shapes no tuning saw**, MPPI · analytical's mean error is "
                           f"{fmt_number(ideal['MPPI ÷ PID'].min())}–{fmt_number(ideal['MPPI ÷ PID'].max())}× the "
                           "PID's in the ideal worlds"
                           + (f" and {fmt_number(g['MPPI ÷ PID'].max())}× at most in every world" if len(g) > len(ideal)
                              else "") + ".")
    if slow is not None and len(slow):
        out.append(slow_sentence(slow_best(slow)))
    lo, hi = peer_speedup(bench, "analytical")
    if np.isfinite(lo):
        out.append(f"**Speed**: one compiled MPPI step with the analytical model is {fmt_number(lo, 2)}–"
                   f"{fmt_number(hi, 2)}× faster than the faster of pytorch_mppi's eager and compiled steps (one "
                   "drone, same K, T and cost).")
    return out


# -- the physical model's actuator and the worlds whose motors lag ---------------------------------------------

LAG_ROWS = {"pid": "PID", "mppi-analytical": "MPPI · analytical, nominal",
            "mppi-identified": "MPPI · analytical, identified actuator", "mppi-mlp-residual": "MPPI · mlp-residual",
            "crazyflow-mellinger": "crazyflow's own Mellinger"}
"""The rows of ``experiments/lag_survival``'s table in words."""


def _actuator(actuators: pd.DataFrame | None, physics: str) -> str:
    """'τ_m 72 ms, latency 4 substeps (17 ms)' or 'no lag' for a world of results/actuators.csv ('' if absent)."""
    if actuators is None or physics not in set(actuators.physics):
        return ""
    a = actuators.set_index("physics").loc[physics]
    if a.tau_ms == 0 and a.latency_substeps == 0:
        return "no lag"
    return f"τ_m {a.tau_ms:.0f} ms, latency {int(a.latency_substeps)} substeps ({a.latency_substeps / 0.24:.1f} ms)"


def headline_claim(t1: pd.DataFrame, episodes: pd.DataFrame, actuators: pd.DataFrame | None) -> str:
    """The page's one-sentence claim, from the realistic world's rows."""
    out = ("A residual network inside MPPI flies a simulated Crazyflie as accurately as the exact model in the ideal "
           "worlds")
    a, r, o = (row(t1, "realistic", m) for m in ("analytical", "mlp-residual", "oracle"))
    if a is not None and r is not None and o is not None:
        lag = _actuator(actuators, "realistic")
        out += (f"; where the motors lag (`realistic`) the physical model flies once its actuator is identified from "
                f"data{f' ({lag})' if lag else ''}: {fmt_number(a.pos_err_mean)} m with "
                f"{fmt_percent(a.crash_rate)} crashed, against {fmt_number(r.pos_err_mean)} m for the residual "
                f"network and {fmt_number(o.pos_err_mean)} m for the exact model")
    return out + "."


def headline_conclusion(t1: pd.DataFrame, episodes: pd.DataFrame) -> str:
    """The key results' closing sentence: the residual's worst paired ratio to the oracle, the crash-free worlds."""
    worlds = [ph for ph in dict.fromkeys(t1.physics) if row(t1, ph, "oracle") is not None]
    ratios = [r for r in (paired(episodes, ph, "oracle", "mlp-residual") for ph in worlds) if r is not None]
    flying = [ph for ph in dict.fromkeys(t1.physics)
              if (a := row(t1, ph, "analytical")) is not None and a.crash_rate == 0]
    out = "MPPI flies every world with the residual network"
    if ratios:
        worst = max(1 - r.rel_improvement for r in ratios)
        out += f" at most {fmt_number(worst)}× the exact model's error where there is one"
    return out + (f"; with the physical model and its identified actuator it flies {len(flying)} of "
                  f"{t1.physics.nunique()} worlds without a crash.")


def realistic_conclusion(t1: pd.DataFrame, episodes: pd.DataFrame, worlds: list[str]) -> str:
    """What the realistic worlds' table shows, world by world, from its rows."""
    parts = []
    for ph in worlds:
        a, pid = row(t1, ph, "analytical"), row(t1, ph, PID, "none")
        res = paired(episodes, ph, "analytical", "mlp-residual")
        if a is None:
            continue
        parts.append(f"on `{ph}` MPPI · analytical flies {fmt_number(a.pos_err_mean)} m with "
                     f"{fmt_percent(a.crash_rate)} crashed, the residual network {ratio_text(res)} its error"
                     + (f", the PID crashes on {fmt_percent(pid.crash_rate)}" if pid is not None else ""))
    return ("; ".join(parts) + ".") if parts else "no realistic world was flown."


def actuator_table(actuators: pd.DataFrame) -> pd.DataFrame:
    """results/actuators.csv for the page."""
    return pd.DataFrame({"world": actuators.physics, "τ_m (ms)": actuators.tau_ms,
                         "latency (substeps)": actuators.latency_substeps,
                         "latency (ms)": actuators.latency_substeps / 0.24,
                         "one-step error, identified": actuators.error,
                         "one-step error, without lag": actuators.error_lag_free,
                         "flights fitted": actuators.n_flights})


def actuator_conclusion(actuators: pd.DataFrame) -> str:
    """Which worlds the fit finds a lag in, and how much of the lag-free error it explains."""
    none = [ph for ph in actuators.physics if _actuator(actuators, ph) == "no lag"]
    lagged = actuators[~actuators.physics.isin(none)]
    parts = [f"`{r.physics}`: {_actuator(actuators, r.physics)}, {fmt_percent(1 - r.error / r.error_lag_free)} "
             "of the lag-free model's one-step error explained" for r in lagged.itertuples()]
    return ((f"no lag is found in {', '.join(f'`{w}`' for w in none)}, where MPPI · analytical is the plain "
             "analytical model" if none else "every world has a lag")
            + ("; " + "; ".join(parts) if parts else "") + ".")


def lag_survival_table(lagged: pd.DataFrame) -> pd.DataFrame:
    """experiments/lag_survival's rows for the page.

    Its worlds are marked as a recorded run: its realistic rows are not this build's Table 1, so the page's row
    check must not pair them. An MPPI row's paired difference to its world's feedback controller (the PID; on
    crazyflow its own Mellinger) is shown where the run wrote one.
    """
    out = pd.DataFrame({"world": lagged.physics + " (recorded run)",
                        "controller · model": lagged.row.map(LAG_ROWS).fillna(lagged.row),
                        "episodes": lagged.n_episodes, "position error (m)": lagged.pos_err_mean,
                        "95 % CI low": lagged.pos_err_ci_lo, "95 % CI high": lagged.pos_err_ci_hi,
                        "crash rate": lagged.crashes / lagged.n_episodes, "|Δu| (RPM/step)": lagged.du_mean})
    if "diff_m" in lagged:
        out["paired with"] = lagged.paired_with.map(LAG_ROWS).fillna("")
        out["MPPI − it (m)"] = lagged.diff_m
        out["its 95 % CI"] = [f"[{fmt_number(lo)}, {fmt_number(hi)}]" if np.isfinite(lo) else MISSING
                              for lo, hi in zip(lagged.diff_lo_m, lagged.diff_hi_m, strict=True)]
    return out


def lag_survival_conclusion(lagged: pd.DataFrame) -> str:
    """Per world: the nominal model's crashes against the identified one's and the PID's.

    Where the run paired the identified one with a feedback controller other than the PID: that comparison too.
    """
    parts = []
    for ph, g in lagged.groupby("physics", sort=False):
        r = g.set_index("row")
        if not {"mppi-analytical", "mppi-identified", "pid"} <= set(r.index):
            continue
        n, i = r.loc["mppi-analytical"], r.loc["mppi-identified"]
        text = (f"on `{ph}` the nominal model crashes {int(n.crashes)} of {int(n.n_episodes)} episodes, the "
                f"identified one {int(i.crashes)} ({fmt_number(i.pos_err_mean)} m), the PID "
                f"{int(r.loc['pid'].crashes)}")
        if "diff_m" in r and np.isfinite(i.diff_m) and i.paired_with != "pid":
            text += (f"; against {LAG_ROWS.get(i.paired_with, i.paired_with)} {fmt_number(i.ratio)}× its error, "
                     f"paired {fmt_number(i.diff_m)} m [{fmt_number(i.diff_lo_m)}, {fmt_number(i.diff_hi_m)}]")
        parts.append(text)
    return ("; ".join(parts) + ".") if parts else "no lagged world was flown."


# -- quality per millisecond against pytorch_mppi -------------------------------------------------------------------

def pareto_ratios(df: pd.DataFrame) -> pd.DataFrame:
    """Per (physics, model) of the quality-per-ms sweep: the peer's best error, our ms there, our error at its ms.

    ``df``: the rows of ``python -m quadmppi.bench pareto`` (set 'evaluation'). Our curve is interpolated linearly
    in log ms–log error between its points. ``compute_ratio`` = the peer's ms / ours at the peer's best error;
    ``error_ratio`` = the peer's best error / ours at the peer's ms. Where the peer's value lies outside our curve
    the nearest end is used and the ``…_bound`` column says so ('≥': the ratio is at least this, '≤': at most).
    """
    out = []
    for (ph, m), g in df.groupby(["physics", "model"], sort=False):
        ours = g[g.impl == "quadmppi"].sort_values("ms_per_step")
        peer = g[g.impl == "pytorch_mppi"]
        if ours.empty or peer.empty:
            continue
        best = peer.loc[peer.pos_err_mean.idxmin()]
        lm, le = np.log(ours.ms_per_step.to_numpy()), np.log(ours.pos_err_mean.to_numpy())
        e_star, ms_star = float(best.pos_err_mean), float(best.ms_per_step)
        # ours at the peer's best error: the first crossing of our error curve below e*, walking up in ms
        below = np.flatnonzero(le <= math.log(e_star))
        if not len(below):
            ms_ours, c_bound = float(np.exp(lm[-1])), "≤"  # ours never reaches it: at least our largest K's ms
        elif below[0] == 0:
            ms_ours, c_bound = float(np.exp(lm[0])), "≥"  # ours reaches it already at its smallest K
        else:
            j = below[0]
            f = (math.log(e_star) - le[j - 1]) / (le[j] - le[j - 1])
            ms_ours, c_bound = float(np.exp(lm[j - 1] + f * (lm[j] - lm[j - 1]))), ""
        x = math.log(ms_star)
        e_bound = "" if lm[0] <= x <= lm[-1] else ("≥" if x > lm[-1] else "≤")
        e_ours = float(np.exp(np.interp(x, lm, le)))
        out.append({"physics": ph, "model": m, "peer_best_err": e_star, "peer_best_K": int(best.K),
                    "peer_ms": ms_star, "ours_ms_at_peer_err": ms_ours, "compute_ratio": ms_star / ms_ours,
                    "compute_bound": c_bound, "ours_err_at_peer_ms": e_ours, "error_ratio": e_star / e_ours,
                    "error_bound": e_bound})
    return pd.DataFrame(out)


def pareto_table(sweep: pd.DataFrame) -> pd.DataFrame:
    """The two ratios of the quality-per-ms sweep per (world, model), in words (:func:`pareto_ratios`)."""
    r = pareto_ratios(sweep)
    return pd.DataFrame({
        "world": r.physics, "model": r.model,
        "pytorch_mppi's best error (m)": [f"{fmt_number(e)} (K {k}, {fmt_number(ms)} ms)"
                                          for e, k, ms in zip(r.peer_best_err, r.peer_best_K, r.peer_ms, strict=True)],
        "our ms at that error": [f"{b}{fmt_number(v)}".strip() for b, v in
                                 zip(r.compute_bound.replace({"≥": "≤ ", "≤": "≥ "}), r.ours_ms_at_peer_err,
                                     strict=True)],
        "compute ratio (peer ÷ ours)": [f"{b}{fmt_number(v, 2)}×" for b, v in
                                        zip(r.compute_bound, r.compute_ratio, strict=True)],
        "our error at the peer's ms (m)": [fmt_number(v) for v in r.ours_err_at_peer_ms],
        "error ratio (peer ÷ ours)": [f"{b}{fmt_number(v, 2)}×" for b, v in
                                      zip(r.error_bound, r.error_ratio, strict=True)],
    })


def pareto_conclusion(sweep: pd.DataFrame) -> str:
    """One clause per case: the compute ratio at equal error and the error ratio at equal compute, either way round."""
    parts = []
    for r in pareto_ratios(sweep).itertuples():
        c = (f"reaches pytorch_mppi's best error ({fmt_number(r.peer_best_err)} m) with {r.compute_bound}"
             f"{fmt_number(r.compute_ratio, 2)}× less compute" if r.compute_ratio >= 1 else
             f"needs {fmt_number(1 / r.compute_ratio, 2)}× pytorch_mppi's compute to reach its best error "
             f"({fmt_number(r.peer_best_err)} m)")
        e = (f"{r.error_bound}{fmt_number(r.error_ratio, 2)}× lower" if r.error_ratio >= 1 else
             f"{fmt_number(1 / r.error_ratio, 2)}× higher")
        parts.append(f"with {r.model} on `{r.physics}` our MPPI {c}, and at pytorch_mppi's compute its error is {e}")
    if not parts:
        return MISSING
    return "On the same episodes and model, " + "; ".join(parts) + "."


def pareto_better(sweep: pd.DataFrame | None) -> bool:
    """Whether ours needs less compute at the peer's best error and tracks better at its compute, in every case."""
    if sweep is None or not len(sweep):
        return False
    r = pareto_ratios(sweep)
    return bool(len(r)) and bool((r.compute_ratio > 1).all() and (r.error_ratio > 1).all())
