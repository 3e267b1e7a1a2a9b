"""The closed-loop study of notebook 06: calibrate ``nanobench``, check it on held-out families, fly MPPI there.

1. **Calibrate** on the training families (``quadmppi.real.calibrate.calibrate``), and compare the fitted values
   with the registry's (``quadmppi.sim.nanobench.CALIBRATED``).
2. **Replay** every flight the firmware's PID flew with the firmware-equivalent PID in the calibrated world and in
   ``realistic`` (literature values); measure both like the real flights (``quadmppi.real.replay``); the check of
   the held-out families. The flights its Mellinger controller flew (always all of them: one held-out helix) are
   replayed by the firmware-equivalent Mellinger and checked as a family of their own.
3. **MPPI** on the held-out families' setpoint streams in the calibrated world: with the analytical model of the
   nominal CF2X and with the calibrated one, and with the models learned from the real flights by notebook 05 (the
   fitted physics and the residual network on it, ``quadmppi.real.rpm_model``), and with the residual network our
   pipeline trained on the calibrated world's simulated flights (notebooks 01 and 02 for ``nanobench``), beside the
   firmware PID flown in a batch of the same flights (so each pair meets the same gusts and noise) and the real
   firmware's measured error; paired comparisons over the same flights. What each model predicts a command does
   (``command_response``) explains the rows. The same on the smooth curves behind the held-out streams that sample
   one (``quadmppi.real.replay.smooth_reference``), MPPI with both analytical models beside the firmware PID flying
   the same curves.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from quadmppi.core.errors import ConfigError
from quadmppi.core.io import atomic_write
from quadmppi.core.params import QuadParams, cf2x
from quadmppi.core.progress import progress_line
from quadmppi.core.validation import check_fields
from quadmppi.models.base import DynamicsModel
from quadmppi.real import flights as flight_data
from quadmppi.real.calibrate import CalibrationConfig, calibrate, nanobench_effects, world_values
from quadmppi.real.learn import RealResidual
from quadmppi.real.replay import (
    MARGIN_S,
    SMOOTH_FAMILIES,
    Track,
    firmware_controller,
    metrics_table,
    real_track,
    replay,
    replay_check,
    smooth_reference,
)
from quadmppi.real.rpm_model import TYPICAL_LOADED_V, command_response

WORLD = "nanobench"
FLOWN_BY = "pid"
"""The onboard controller of the flights the calibration, the check and MPPI fly (the catalogue's ``controller``): the
firmware's PID. The flights its Mellinger controller flew (held out) are replayed by
:class:`~quadmppi.control.mellinger.FirmwareMellinger` and checked on their own."""
MELLINGER = "mellinger"
LITERATURE_WORLD = "realistic"
SIM_RESIDUAL = "mppi-sim-residual"
"""The row of MPPI with the residual network trained on the calibrated world's simulated flights."""
SIM_RESIDUAL_MODEL = "mlp-residual"
SIM_RESIDUAL_CHECKPOINT = f"{WORLD}-{SIM_RESIDUAL_MODEL}.pt"
"""That network's checkpoint in the models folder (notebook 02's ``<physics>-<model>.pt``)."""
SMOOTH_MODELS = ("mppi-analytical", "mppi-calibrated")
"""MPPI's models flown on the smooth curves (the ones that fly the logged streams)."""


@dataclass(frozen=True)
class ClosedLoopConfig:
    """Budgets of the study (papermill parameters of notebook 06)."""

    per_family: int = 0
    """Flights per family (0: all; the smoke profile uses 1)."""
    n_boot: int = 100
    """Bootstrap resamples of whole training flights for the intervals."""
    K: int = 512
    """MPPI's samples."""
    compile: bool = False
    """Compile MPPI's rollout (torch.compile)."""
    seed: int = 0
    margin_s: float = MARGIN_S

    def __post_init__(self) -> None:
        check_fields(self)
        if self.per_family < 0 or self.n_boot < 0 or self.K < 1:
            raise ConfigError(f"ClosedLoopConfig per_family={self.per_family!r} and n_boot={self.n_boot!r} must be "
                              f"≥ 0 and K={self.K!r} ≥ 1")


@dataclass(frozen=True)
class ClosedLoopResult:
    """Everything notebook 06 shows and writes (one DataFrame per file of :func:`write_results`)."""

    calibration: pd.DataFrame
    calibration_scores: pd.DataFrame
    replay_metrics: pd.DataFrame
    replay_check: pd.DataFrame
    mppi_metrics: pd.DataFrame
    mppi_paired: pd.DataFrame
    smooth_metrics: pd.DataFrame
    """The firmware PID's and MPPI's rows on the smooth curves behind the held-out streams (:data:`SMOOTH_FAMILIES`)."""
    smooth_paired: pd.DataFrame
    model_response: pd.DataFrame
    trace: pd.DataFrame
    timings: pd.DataFrame


def calibrated_params(values: dict[str, float], volt: float = TYPICAL_LOADED_V) -> QuadParams:
    """The CF2X as the calibrated world flies it at loaded voltage ``volt``: kf, km scaled, thrust at that voltage.

    The voltage enters as (V/V_ref)^2β on kf and km (``Battery.speed_exponent``); drag and inertia by their factors;
    the top motor speed stays the CF2X's.
    """
    from quadmppi.sim.nanobench import V_REF

    p = cf2x()
    sag = (volt / V_REF) ** (2 * values["speed_exponent"])
    inertia = tuple(i * values[f"inertia_{a}_factor"] for i, a in zip(p.inertia, "xyz", strict=True))
    kf = p.kf * values["kf_factor"] * sag
    # the motors' top speed is the same motor's: the thrust-to-weight falls with kf
    return replace(p, kf=kf, km=p.km * values["km_factor"] * sag, thrust2weight=p.thrust2weight * kf / p.kf,
                   drag_xy=p.drag_xy * values["drag_factor"], drag_z=p.drag_z * values["drag_factor"],
                   inertia=inertia)


def flight_rows(tracks: list[Track], controller: str, split: str | list[str], catalogue: pd.DataFrame
                ) -> pd.DataFrame:
    """The tracks' measures (``real.replay.metrics_table``), one row per flight.

    Labelled with ``controller``, ``split`` and the catalogue's speed and onboard controller.
    """
    m = metrics_table(tracks)
    m.insert(3, "controller", controller)
    m.insert(4, "split", split)
    m.insert(2, "speed", m["flight"].map(catalogue["speed"]).fillna("-"))
    m.insert(3, "onboard", m["flight"].map(catalogue["controller"]).fillna("-"))  # the firmware controller flown
    return m


def _trace(tracks: dict[str, Track]) -> pd.DataFrame:
    parts = []
    for name, tr in tracks.items():
        parts.append(pd.DataFrame({"series": name, "t": tr.t, "x": tr.pos[:, 0], "y": tr.pos[:, 1], "z": tr.pos[:, 2],
                                   "sp_x": tr.setpoint[:, 0], "sp_y": tr.setpoint[:, 1], "sp_z": tr.setpoint[:, 2]}))
    return pd.concat(parts, ignore_index=True)


def mppi_controller(model: DynamicsModel, params: QuadParams, K: int, compile: bool, seed: int):  # noqa: ANN201
    """A factory of our MPPI (notebook 03's configuration at ``K``) over ``model``, for the drone ``params``."""
    from quadmppi.control.quad import EXTENDED_MPPI
    from quadmppi.control.tracker import MPPITracker

    cfg = replace(EXTENDED_MPPI, K=K, seed=seed)
    return lambda: MPPITracker(model, cfg, params=params, compile=compile)


def load_sim_residual(models_dir: str | Path, data_dir: str | Path) -> DynamicsModel | None:
    """Notebook 02's network of the ``nanobench`` world (:data:`SIM_RESIDUAL_CHECKPOINT`), None where it is missing.

    Checked against the dataset it was trained on (``learning.checkpoints.get_model``): a checkpoint of another
    ``data_dir/nanobench.json`` hash, or one whose metadata is missing, is a ConfigError, not a silent row.
    """
    from quadmppi.learning.checkpoints import get_model

    if not (Path(models_dir) / SIM_RESIDUAL_CHECKPOINT).exists():
        return None
    return get_model(WORLD, SIM_RESIDUAL_MODEL, models_dir, data_dir)


def mppi_models(values: dict[str, float], residual: RealResidual | None, sim_residual: DynamicsModel | None = None
                ) -> dict[str, tuple[DynamicsModel, QuadParams]]:
    """MPPI's models in the study, by row name: (model, the drone MPPI assumes with it).

    The analytical model of the nominal CF2X and of the calibrated one; with ``residual`` (notebook 05's), the
    fitted physics it is built on and the residual itself, at the flights' typical loaded voltage; with
    ``sim_residual`` (notebook 02's network of the ``nanobench`` world), that network over the nominal CF2X.
    """
    from quadmppi.models.analytical import AnalyticalModel
    from quadmppi.real.rpm_model import RealFlightModel, hover_params

    nominal, calibrated = cf2x(), calibrated_params(values)
    out = {"mppi-analytical": (AnalyticalModel(params=nominal), nominal),
           "mppi-calibrated": (AnalyticalModel(params=calibrated), calibrated)}
    if residual is not None:
        learned = [("mppi-real-fitted", residual.base), ("mppi-real-residual", residual)]
        if residual.history:  # its past commands come every 2 samples of 100 Hz: no 48 Hz form
            progress_line(f"closed loop: the real-flight residual has history={residual.history}; only history=0 "
                          "steps at 48 Hz, so its row is left out")
            learned = learned[:1]
        for name, model in learned:
            wrapped = RealFlightModel(model, volt=TYPICAL_LOADED_V)
            out[name] = (wrapped, hover_params(wrapped))
    if sim_residual is not None:
        out[SIM_RESIDUAL] = (sim_residual, nominal)
    return out


def run_closed_loop(cfg: ClosedLoopConfig | None = None, residual: RealResidual | None = None,
                    sim_residual: DynamicsModel | None = None) -> ClosedLoopResult:
    """The whole study (see the module docstring).

    ``residual``: notebook 05's network learned on the real flights; ``sim_residual``: notebook 02's network of the
    ``nanobench`` world (:func:`load_sim_residual`); None leaves its rows out.
    """
    cfg = cfg or ClosedLoopConfig()
    cat = flight_data.catalogue().set_index("flight")

    def pid_flights(split: str) -> list:  # a flight the firmware's Mellinger controller flew is not replayed by its PID
        names = flight_data.select(split, per_family=cfg.per_family)
        return flight_data.flights([n for n in names if cat.loc[n, "controller"] == FLOWN_BY])

    train, test = pid_flights("train"), pid_flights("test")
    timings = []

    t0 = time.perf_counter()
    table, scores = _calibration(train, cfg)
    values = world_values(table)
    timings.append({"step": "calibrate", "wall_s": time.perf_counter() - t0})
    progress_line(f"closed loop: calibrated on {len(train)} training flights")

    t0 = time.perf_counter()
    real, sim, pid_tracks, metrics, check = _replays(train, test, values, cfg, cat)
    timings.append({"step": "replay", "wall_s": time.perf_counter() - t0})
    progress_line(f"closed loop: {len(train) + len(test)} flights replayed in {WORLD} and {LITERATURE_WORLD}")

    t0 = time.perf_counter()
    test_effects = [nanobench_effects(values, f, cfg.margin_s) for f in test]
    models = mppi_models(values, residual, sim_residual)
    tracks: dict[str, list[Track]] = {}
    rows = [real[real["split"] == "test"], sim[sim["split"] == "test"]]
    for name, (model, params) in models.items():
        tracks[name] = replay(test, WORLD, controller=mppi_controller(model, params, cfg.K, cfg.compile, cfg.seed),
                              effects=test_effects, margin_s=cfg.margin_s, seed=cfg.seed)
        rows.append(flight_rows(tracks[name], name, "test", cat))
        progress_line(f"closed loop: {name} flew {len(test)} held-out flights")
    mppi = pd.concat(rows, ignore_index=True)
    timings.append({"step": "mppi", "wall_s": time.perf_counter() - t0})
    paired_df = paired_with_pid(mppi, list(tracks), cfg.seed)

    t0 = time.perf_counter()
    curves = _smooth_curves(test, test_effects, models, cfg, cat)
    smooth = mppi[:0] if curves is None else curves
    smooth_paired = paired_with_pid(smooth, list(SMOOTH_MODELS) if curves is not None else [], cfg.seed)
    timings.append({"step": "smooth", "wall_s": time.perf_counter() - t0})
    response = command_response({name: (model, params.hover_rpm) for name, (model, params) in models.items()})
    trace = _shown_flight(test, tracks, pid_tracks, cfg)
    return ClosedLoopResult(table, scores, metrics, check, mppi, paired_df, smooth, smooth_paired, response, trace,
                            pd.DataFrame(timings))


def _replays(train: list, test: list, values: dict[str, float], cfg: ClosedLoopConfig, cat: pd.DataFrame
             ) -> tuple[pd.DataFrame, pd.DataFrame, list[Track], pd.DataFrame, pd.DataFrame]:
    """The real flights' rows and the firmware controllers' replays in the calibrated and the literature world.

    Returns (real rows, the calibrated world's PID rows, its held-out tracks, every replay's rows, the replay check).
    Each split flies in a batch of its own: the held-out batch is the firmware PID every MPPI row is paired with
    (each MPPI row flies the same flights in a batch of the same size, so a pair meets the same gusts and noise).
    """
    every = train + test
    split = ["train"] * len(train) + ["test"] * len(test)
    real = flight_rows([real_track(f, cfg.margin_s) for f in every], "real firmware", split, cat)
    train_effects = [nanobench_effects(values, f, cfg.margin_s) for f in train]
    test_effects = [nanobench_effects(values, f, cfg.margin_s) for f in test]
    sim_train = replay(train, WORLD, effects=train_effects, margin_s=cfg.margin_s, seed=cfg.seed)
    pid_tracks = replay(test, WORLD, effects=test_effects, margin_s=cfg.margin_s, seed=cfg.seed)
    sim = flight_rows(sim_train + pid_tracks, "firmware-pid", split, cat)
    lit_tracks = [tr for part in (train, test) for tr in replay(part, LITERATURE_WORLD, margin_s=cfg.margin_s,
                                                                seed=cfg.seed)]
    lit = flight_rows(lit_tracks, "firmware-pid", split, cat)
    metrics = pd.concat([real, sim, lit], ignore_index=True)
    checks = []
    for world, s in ((WORLD, sim), (LITERATURE_WORLD, lit)):
        for part in ("train", "test"):
            r, m = real[real["split"] == part], s[s["split"] == part]
            checks.append(replay_check(r, m).assign(world=world, split=part, controller=FLOWN_BY))
    mellinger_metrics, mellinger_checks = _mellinger_replays(values, cfg, cat)
    metrics = pd.concat([metrics, *mellinger_metrics], ignore_index=True)
    return real, sim, pid_tracks, metrics, pd.concat(checks + mellinger_checks, ignore_index=True)


def _shown_flight(test: list, tracks: dict[str, list[Track]], pid_tracks: list[Track], cfg: ClosedLoopConfig
                  ) -> pd.DataFrame:
    """The figure's flight: the first held-out one that no controller crashed, of those that flew at least one."""
    flying = {name: trs for name, trs in tracks.items() if not all(t.crashed for t in trs)}
    crashed = {t.flight for trs in flying.values() for t in trs if t.crashed}
    shown = next((f for f in test if f.name not in crashed), test[0])
    pick = {"real": real_track(shown, cfg.margin_s),
            "firmware-pid": next(t for t in pid_tracks if t.flight == shown.name),
            **{name: next(t for t in trs if t.flight == shown.name) for name, trs in flying.items()}}
    return _trace(pick).assign(flight=shown.name)


def _calibration(train: list, cfg: ClosedLoopConfig) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The calibration on the training flights, with the registry's value beside each and whether it is inside."""
    from quadmppi.sim.nanobench import CALIBRATED

    table, scores = calibrate(train, CalibrationConfig(n_boot=cfg.n_boot, seed=cfg.seed, margin_s=cfg.margin_s))
    table["registry"] = table["parameter"].map(CALIBRATED)
    has = table["registry"].notna() & table["ci_lo"].notna()
    table["registry_in_interval"] = np.where(
        has, (table["registry"] >= table["ci_lo"] - 1e-12) & (table["registry"] <= table["ci_hi"] + 1e-12), np.nan)
    return table, scores


def _mellinger_replays(values: dict[str, float], cfg: ClosedLoopConfig, cat: pd.DataFrame
                       ) -> tuple[list[pd.DataFrame], list[pd.DataFrame]]:
    """The held-out flights the firmware's Mellinger flew, replayed by its equivalent in both worlds, and checked.

    Returns the metrics rows (simulated in each world, then real) and the check rows (one family per world).
    """
    names = [n for n in flight_data.select("test") if cat.loc[n, "controller"] == MELLINGER]
    if not names:
        return [], []
    mell = flight_data.flights(names)
    real_m = flight_rows([real_track(f, cfg.margin_s) for f in mell], "real firmware", "test", cat)
    fly_m = firmware_controller(MELLINGER)
    mell_effects = [nanobench_effects(values, f, cfg.margin_s) for f in mell]
    metrics, checks = [], []
    for world, eff in ((WORLD, mell_effects), (LITERATURE_WORLD, None)):
        s_m = flight_rows(replay(mell, world, controller=fly_m, effects=eff, margin_s=cfg.margin_s, seed=cfg.seed),
                          "firmware-mellinger", "test", cat)
        metrics.append(s_m)
        labelled = [d.assign(family=d["family"] + " (Mellinger)") for d in (real_m, s_m)]
        checks.append(replay_check(*labelled).assign(world=world, split="test", controller=MELLINGER))
    return [*metrics, real_m], checks


def _smooth_curves(test: list, test_effects: list, models: dict[str, tuple[DynamicsModel, QuadParams]],
                   cfg: ClosedLoopConfig, cat: pd.DataFrame) -> pd.DataFrame | None:
    """The firmware PID and MPPI (:data:`SMOOTH_MODELS`) on the smooth curves behind the held-out streams.

    One batch per controller of the flights of :data:`SMOOTH_FAMILIES`; None where none is held out.
    """
    curved = [(f, e) for f, e in zip(test, test_effects, strict=True) if f.family in SMOOTH_FAMILIES]
    if not curved:
        return None
    flights_c, effects_c = [f for f, _ in curved], [e for _, e in curved]
    refs = [smooth_reference(f, cfg.margin_s) for f in flights_c]
    pid_tracks = replay(flights_c, WORLD, effects=effects_c, margin_s=cfg.margin_s, seed=cfg.seed, references=refs)
    rows = [flight_rows(pid_tracks, "firmware-pid", "test", cat)]
    for name in SMOOTH_MODELS:
        model, params = models[name]
        tr = replay(flights_c, WORLD, controller=mppi_controller(model, params, cfg.K, cfg.compile, cfg.seed),
                    effects=effects_c, margin_s=cfg.margin_s, seed=cfg.seed, references=refs)
        rows.append(flight_rows(tr, name, "test", cat))
    progress_line(f"closed loop: the firmware PID and MPPI flew the smooth curves of {len(curved)} held-out flights")
    return pd.concat(rows, ignore_index=True)


PAIRED_COLUMNS = ["controller", "flights", "crashes", "n_paired", "pid_error_m", "error_m", "ratio", "diff_m",
                  "diff_lo_m", "diff_hi_m", "du_rpm", "pid_du_rpm"]


def paired_with_pid(rows: pd.DataFrame, names: list[str], seed: int) -> pd.DataFrame:
    """Each controller of ``names`` against the firmware PID over the same flights (``rows``: both's metrics rows).

    A crashed flight is left out of the pairs; a controller that crashed on every flight has no pair.
    """
    from quadmppi.evaluation.stats import paired_comparison

    pid = rows[rows["controller"] == "firmware-pid"].set_index("flight")
    paired = []
    for name in names:
        m = rows[rows["controller"] == name].set_index("flight").loc[pid.index]
        row = {"controller": name, "flights": len(m), "crashes": int(m["crashed"].sum()),
               "du_rpm": float(m["du_rpm"].mean()), "pid_du_rpm": float(pid["du_rpm"].mean())}
        err = np.where(m["crashed"], np.nan, m["error_m"])
        if np.isnan(err).all():  # crashed on every flight: nothing to pair
            paired.append({**row, "n_paired": 0, "pid_error_m": float(pid["error_m"].mean())})
            continue
        res = paired_comparison(pid["error_m"].to_numpy(), err, seed=seed)
        paired.append({**row, "n_paired": res.n, "pid_error_m": res.mean_a, "error_m": res.mean_b,
                       "ratio": res.mean_b / res.mean_a, "diff_m": res.mean_diff, "diff_lo_m": res.diff_ci[0],
                       "diff_hi_m": res.diff_ci[1]})
    return pd.DataFrame(paired).reindex(columns=PAIRED_COLUMNS)


def write_results(result: ClosedLoopResult, results_dir: str | Path) -> list[Path]:
    """Write the tables as ``<results_dir>/closed_loop/*.csv`` (atomically); returns the paths."""
    out = Path(results_dir) / "closed_loop"
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in ("calibration", "calibration_scores", "replay_metrics", "replay_check", "mppi_metrics", "mppi_paired",
                 "smooth_metrics", "smooth_paired", "model_response", "trace", "timings"):
        df = getattr(result, name)
        p = out / f"{name}.csv"
        atomic_write(p, lambda tmp, df=df: df.to_csv(tmp, index=False))
        paths.append(p)
    return paths
