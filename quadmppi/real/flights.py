"""Real Crazyflie 2.1 flights (NanoBench subset): package data, loader, schema checks, converter, split.

The subset is committed package data (``quadmppi/real/data/``, see its README.md): one zstd parquet with
a ``flight`` column holding the source columns the models need, at the source's 100 Hz, in source units,
plus a catalogue ``flights.csv`` (one row per flight). Nothing is downloaded at run time; the package
data were made once from a snapshot of ``syediu/nanobench-iros2026`` by :func:`build_package_data`.

:func:`load_flights` validates schema, units, monotonic time and finite values and names the flight and
column of any defect; :func:`to_flight` converts one flight into the project's conventions (docs/design.md
§2): state [pos (world, m), quat xyzw (body→world), vel (world, m/s), body rates (rad/s)], motor PWM in
our motor order 0..3 (= firmware m1..m4) and battery voltage, resampled onto a fixed step.
"""

from __future__ import annotations

import io
import math
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from quadmppi.core.errors import ConfigError

DATA_DIR = Path(__file__).parent / "data"
"""The package data folder (parquet, catalogue, licence, README)."""
PARQUET = DATA_DIR / "nanobench_subset.parquet"
CATALOGUE = DATA_DIR / "flights.csv"
UPSTREAM_REPO = "syediu/nanobench-iros2026"
UPSTREAM_COMMIT = "0ae7d689749db174dc779ab2f7c416cc12e14e2b"

MOTOR_COLS = ("motor_motor_m1", "motor_motor_m2", "motor_motor_m3", "motor_motor_m4")
"""Firmware motors m1..m4 (front-right, back-right, back-left, front-left) = our motors 0..3 (§2.3)."""
RATE_COLS = ("wx_vicon", "wy_vicon", "wz_vicon")
GYRO_COLS = ("imu_gyro_x", "imu_gyro_y", "imu_gyro_z")
SETPOINT_COLS = ("sp_ctrltarget_x", "sp_ctrltarget_y", "sp_ctrltarget_z")
SOURCE_COLS = ("t", "px", "py", "pz", "qx", "qy", "qz", "qw", "vx", "vy", "vz", *RATE_COLS, *GYRO_COLS,
               *MOTOR_COLS, "pwr_pm_vbat", *SETPOINT_COLS)
"""The source columns kept (all float; ``t`` in float64, the rest float32)."""
UNITS = {"t": "s", "px": "m", "py": "m", "pz": "m", "qx": "1", "qy": "1", "qz": "1", "qw": "1",
         "vx": "m/s", "vy": "m/s", "vz": "m/s", **{c: "rad/s" for c in RATE_COLS + GYRO_COLS},
         **{c: "PWM 0-65535" for c in MOTOR_COLS}, "pwr_pm_vbat": "V", **{c: "m" for c in SETPOINT_COLS}}

FAMILIES = ("circle", "figure_eight", "helix", "linear_ramp", "oval", "star", "trefoil", "lissajous",
            "multisine_sysid", "random_waypoints", "staircase_climb", "hover_until_landing")
"""NanoBench trajectory families (metadata ``trajectory_type``)."""
TEST_FAMILIES = ("figure_eight", "helix", "star")
"""Families no model sees in training (the unseen test set)."""

PWM_MAX = 65535.0
VBAT_RANGE = (2.0, 4.6)
"""Plausible battery voltage of a 1S LiPo (V); outside it a value is a unit or logging error."""
MAX_GAP_S = 0.25
"""Largest allowed gap between two source samples (s)."""
MIN_ROWS = 20


# -- the catalogue and the split -------------------------------------------------------------------


def catalogue() -> pd.DataFrame:
    """The packaged flights: ``flight, family, speed, controller, rep, split, vbat_start, vbat_end, rows``."""
    if not CATALOGUE.exists():
        raise ConfigError(f"{CATALOGUE} is missing: the package data of quadmppi.real are incomplete "
                          "(reinstall the package; it must not be downloaded at run time)")
    return pd.read_csv(CATALOGUE)


def split_of(flight: str, family: str, index: int) -> str:
    """'test' for the unseen families, else 'val' for every 5th flight of a training family, else 'train'.

    ``index`` is the flight's position among its family's flights in name order.
    """
    if family in TEST_FAMILIES:
        return "test"
    return "val" if index % 5 == 2 else "train"


# -- loading and validation ------------------------------------------------------------------------


def validate_frame(df: pd.DataFrame, flight: str, where: str = "") -> None:
    """Raise ConfigError naming the flight and column of the first defect of one flight's source rows.

    Checks: every column of :data:`SOURCE_COLS` present and numeric, every value finite, at least
    :data:`MIN_ROWS` rows, time strictly increasing with gaps ≤ :data:`MAX_GAP_S`, unit quaternions
    (|q| within 5 %), PWM within [0, 65535] and battery voltage within :data:`VBAT_RANGE` (V).
    """
    at = f" ({where})" if where else ""
    missing = [c for c in SOURCE_COLS if c not in df.columns]
    if missing:
        raise ConfigError(f"flight {flight!r}{at}: column(s) {missing} missing; required: {list(SOURCE_COLS)}")
    if len(df) < MIN_ROWS:
        raise ConfigError(f"flight {flight!r}{at}: {len(df)} rows; at least {MIN_ROWS} are required "
                          "(a truncated file?)")
    for c in SOURCE_COLS:
        if not pd.api.types.is_numeric_dtype(df[c]) or pd.api.types.is_bool_dtype(df[c]):
            raise ConfigError(f"flight {flight!r}{at}, column {c!r}: dtype {df[c].dtype} must be numeric "
                              f"({UNITS[c]})")
        v = df[c].to_numpy(np.float64)
        bad = np.flatnonzero(~np.isfinite(v))
        if len(bad):
            raise ConfigError(f"flight {flight!r}{at}, column {c!r}: {len(bad)} non-finite value(s), first at row "
                              f"{bad[0]} ({v[bad[0]]}); every value must be finite (a truncated or corrupt file?)")
    t = df["t"].to_numpy(np.float64)
    dt = np.diff(t)
    if (dt <= 0).any():
        k = int(np.flatnonzero(dt <= 0)[0])
        raise ConfigError(f"flight {flight!r}{at}, column 't': time is not strictly increasing at row {k + 1} "
                          f"({t[k]!r} → {t[k + 1]!r} s); it must increase monotonically")
    if (dt > MAX_GAP_S).any():
        k = int(np.flatnonzero(dt > MAX_GAP_S)[0])
        raise ConfigError(f"flight {flight!r}{at}, column 't': gap of {dt[k]:.3f} s at row {k + 1}; gaps must be "
                          f"≤ {MAX_GAP_S} s")
    qn = np.sqrt(sum(df[c].to_numpy(np.float64) ** 2 for c in ("qx", "qy", "qz", "qw")))
    if (np.abs(qn - 1) > 0.05).any():
        k = int(np.flatnonzero(np.abs(qn - 1) > 0.05)[0])
        raise ConfigError(f"flight {flight!r}{at}, columns 'qx'..'qw': |q|={qn[k]:.3f} at row {k}; a unit "
                          "quaternion (x, y, z, w) is required")
    for c in MOTOR_COLS:
        v = df[c].to_numpy(np.float64)
        if v.min() < 0 or v.max() > PWM_MAX:
            raise ConfigError(f"flight {flight!r}{at}, column {c!r}: PWM range [{v.min()}, {v.max()}] outside "
                              f"[0, {PWM_MAX:.0f}]")
    v = df["pwr_pm_vbat"].to_numpy(np.float64)
    if v.min() < VBAT_RANGE[0] or v.max() > VBAT_RANGE[1]:
        raise ConfigError(f"flight {flight!r}{at}, column 'pwr_pm_vbat': battery voltage range "
                          f"[{v.min():.3f}, {v.max():.3f}] V outside {VBAT_RANGE} V (a unit error?)")


def read_parquet_checked(path: str | Path) -> pd.DataFrame:
    """Read a flights parquet, turning an unreadable (e.g. truncated) file into a ConfigError naming it."""
    path = Path(path)
    try:
        return pd.read_parquet(path)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file; the real-flight package data are incomplete") from None
    except Exception as exc:  # pyarrow raises several types for a damaged file
        raise ConfigError(f"{path}: cannot be read as parquet ({type(exc).__name__}: {exc}); the file is "
                          "truncated or corrupt — reinstall the package data") from None


def load_flights(names: list[str] | None = None, path: str | Path = PARQUET) -> dict[str, pd.DataFrame]:
    """Validated source rows per flight, ``{flight: frame}`` (columns :data:`SOURCE_COLS`).

    Args:
        names: flights to load (None: all); an unknown name raises ConfigError listing the known ones.
        path: the parquet (default: the package data).
    """
    df = read_parquet_checked(path)
    if "flight" not in df.columns:
        raise ConfigError(f"{path}: column 'flight' missing; required: ['flight', *{list(SOURCE_COLS)}]")
    known = list(dict.fromkeys(df["flight"].astype(str)))
    if names is None:
        names = known
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ConfigError(f"flight(s) {unknown} not in {path}; known: {known}")
    out = {}
    groups = {str(k): g for k, g in df.groupby(df["flight"].astype(str), sort=False)}
    for n in names:
        g = groups[n].drop(columns="flight").reset_index(drop=True)
        validate_frame(g, n, where=str(Path(path).name))
        out[n] = g
    return out


def read_nanobench_csv(source: str | Path | bytes, flight: str) -> pd.DataFrame:
    """One NanoBench CSV's kept columns (:data:`SOURCE_COLS`), validated; ``t`` made relative to the first row.

    ``source`` is a path or the file's bytes. A truncated last line, a missing column or a bad value
    raises ConfigError naming the flight and column.
    """
    buf = io.BytesIO(source) if isinstance(source, bytes) else source
    try:
        df = pd.read_csv(buf)
    except Exception as exc:
        raise ConfigError(f"flight {flight!r}: cannot parse the CSV ({type(exc).__name__}: {exc})") from None
    missing = [c for c in SOURCE_COLS if c not in df.columns]
    if missing:
        raise ConfigError(f"flight {flight!r}: column(s) {missing} missing from the CSV; required: {list(SOURCE_COLS)}")
    df = df[list(SOURCE_COLS)].copy()
    for c in SOURCE_COLS:
        df[c] = pd.to_numeric(df[c], errors="coerce")
    validate_frame(df, flight, where="CSV")
    df["t"] = df["t"] - df["t"].iloc[0]
    return df


# -- conversion to our conventions ------------------------------------------------------------------


@dataclass(frozen=True)
class Flight:
    """One real flight on a fixed time step, in the project's conventions (docs/design.md)."""

    name: str
    """NanoBench recording id, e.g. 'B3_figure8_fast_rep1'."""
    family: str
    """Trajectory family (one of :data:`FAMILIES`)."""
    dt: float
    """Time step of the resampled grid (s)."""
    t: np.ndarray
    """Time since the first source sample, shape (N,) (s)."""
    states: np.ndarray
    """[pos (world, m), quat xyzw body→world, vel (world, m/s), body rates (rad/s)], shape (N, 13), float64."""
    pwm: np.ndarray
    """Motor PWM commands in our motor order 0..3 (= firmware m1..m4), shape (N, 4), 0..65535."""
    vbat: np.ndarray
    """Battery voltage under load, shape (N,) (V)."""
    setpoint: np.ndarray
    """Position setpoint of the onboard controller (world, m), shape (N, 3)."""
    gyro: np.ndarray
    """Onboard gyroscope (body, rad/s), shape (N, 3): an independent check of the body rates."""
    airborne: np.ndarray
    """Samples in flight: every PWM > 10000 and z > 0.1 m, shape (N,), bool."""


def _interp(t_new: np.ndarray, t: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(t_new, t, v[:, j]) for j in range(v.shape[1])], -1)


def body_rates(quat: np.ndarray, rates: np.ndarray, frame: str) -> np.ndarray:
    """Angular velocity (N, 3) given in ``frame`` ('world' or 'body') as body rates: ω_b = Rᵀ ω_w for 'world'.

    ``quat`` (N, 4) xyzw, body→world.
    """
    if frame == "body":
        return np.array(rates, dtype=np.float64)
    if frame != "world":
        raise ConfigError(f"rate_frame={frame!r} unknown; allowed: ('world', 'body')")
    x, y, z, w = (quat[:, i] for i in range(4))
    r = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                  2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                  2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).reshape(-1, 3, 3)
    return np.einsum("nji,nj->ni", r, rates)


def quaternion_rates(quat: np.ndarray, dt: float, frame: str = "body") -> np.ndarray:
    """Angular velocity (N, 3) from a quaternion sequence (N, 4) by central differences (ends one-sided).

    'body': rotvec(R_{k−1}ᵀ R_{k+1}) / 2dt; 'world': rotvec(R_{k+1} R_{k−1}ᵀ) / 2dt.
    """
    from scipy.spatial.transform import Rotation

    r = Rotation.from_quat(quat)
    idx = np.arange(len(quat))
    a, b = np.maximum(idx - 1, 0), np.minimum(idx + 1, len(quat) - 1)
    rel = r[a].inv() * r[b] if frame == "body" else r[b] * r[a].inv()
    return rel.as_rotvec() / ((b - a)[:, None] * dt)


def to_flight(df: pd.DataFrame, name: str, family: str, dt: float = 0.01, rate_frame: str = "body") -> Flight:
    """Convert one flight's validated source rows to a :class:`Flight` on a uniform grid of step ``dt``.

    Resampling: the grid is t₀ + k·dt up to the last source sample; position, velocity, rates, PWM,
    voltage, setpoints and gyro are linearly interpolated in time; the quaternion is made sign-continuous
    (q → −q where q·q_prev < 0), linearly interpolated per component and renormalised (nlerp; at 100 Hz
    the rotation between samples is < 1°, where nlerp and slerp agree to ~1e-5 rad). ``rate_frame`` is the
    frame of the source angular velocity ``w*_vicon``: 'world' applies ω_b = Rᵀω, 'body' keeps it.
    """
    if not (isinstance(dt, float | int) and not isinstance(dt, bool) and math.isfinite(dt) and 0 < dt <= 0.1):
        raise ConfigError(f"dt={dt!r} must be a number in (0, 0.1] (s)")
    if family not in FAMILIES:
        raise ConfigError(f"flight {name!r}: family={family!r} unknown; allowed: {FAMILIES}")
    validate_frame(df, name)
    t = df["t"].to_numpy(np.float64)
    t = t - t[0]
    grid = np.arange(0.0, t[-1] + 1e-9, dt)
    q = df[["qx", "qy", "qz", "qw"]].to_numpy(np.float64, copy=True)
    flip = np.cumprod(np.where((q[1:] * q[:-1]).sum(-1) < 0, -1.0, 1.0))
    q[1:] *= flip[:, None]
    qg = _interp(grid, t, q)
    qg /= np.linalg.norm(qg, axis=-1, keepdims=True)
    qg *= np.where(qg[:, 3:4] < 0, -1.0, 1.0)  # w ≥ 0: one representative per rotation
    col = lambda names: _interp(grid, t, df[list(names)].to_numpy(np.float64))  # noqa: E731
    pos, vel = col(("px", "py", "pz")), col(("vx", "vy", "vz"))
    rates = body_rates(qg, col(RATE_COLS), rate_frame)
    pwm = col(MOTOR_COLS)
    vbat = np.interp(grid, t, df["pwr_pm_vbat"].to_numpy(np.float64))
    states = np.concatenate([pos, qg, vel, rates], -1)
    airborne = (pwm.min(-1) > 10000) & (pos[:, 2] > 0.1)
    return Flight(name=name, family=family, dt=float(dt), t=grid, states=states, pwm=pwm, vbat=vbat,
                  setpoint=col(SETPOINT_COLS), gyro=col(GYRO_COLS), airborne=airborne)


def flights(names: list[str] | None = None, dt: float = 0.01, rate_frame: str = "body") -> list[Flight]:
    """The packaged flights (all, or ``names``) converted by :func:`to_flight`, in catalogue order."""
    cat = catalogue().set_index("flight")
    names = list(cat.index) if names is None else list(names)
    raw = load_flights(names)
    return [to_flight(raw[n], n, str(cat.loc[n, "family"]), dt=dt, rate_frame=rate_frame) for n in names]


def select(split: str | None = None, families: tuple[str, ...] | None = None, per_family: int = 0) -> list[str]:
    """Flight names of the catalogue in a split ('train', 'val', 'test' or None: all) and families.

    ``per_family`` > 0 keeps the first that many flights of each family (the smoke profile's tiny subset).
    """
    cat = catalogue()
    if split is not None:
        if split not in ("train", "val", "test"):
            raise ConfigError(f"split={split!r} unknown; allowed: ('train', 'val', 'test', None)")
        cat = cat[cat["split"] == split]
    if families is not None:
        bad = [f for f in families if f not in FAMILIES]
        if bad:
            raise ConfigError(f"families {bad} unknown; allowed: {FAMILIES}")
        cat = cat[cat["family"].isin(families)]
    if per_family:
        cat = cat.groupby("family", sort=False).head(per_family)
    return list(cat["flight"])


# -- building the package data from a snapshot (maintainers only; never at run time) ---------------


def _git_show(git_dir: str | Path, path: str) -> bytes:
    return subprocess.run(["git", "--git-dir", str(git_dir), "show", f"{UPSTREAM_COMMIT}:{path}"],
                          capture_output=True, check=True).stdout


def _meta_value(yaml_text: str, key: str) -> str:
    for line in yaml_text.splitlines():
        if line.startswith(f"{key}:"):
            return line.split(":", 1)[1].strip()
    return ""


def build_package_data(git_dir: str | Path, names: list[str],
                       out_dir: str | Path = DATA_DIR) -> tuple[pd.DataFrame, dict[str, str]]:
    """Convert NanoBench CSVs from a local git snapshot into the package data (parquet + catalogue).

    Reads ``datasets/dataset/<name>.csv`` and its ``_metadata.yaml`` at :data:`UPSTREAM_COMMIT` with
    ``git show``; keeps :data:`SOURCE_COLS` (``t`` float64 from the first sample, the rest float32).
    A flight that fails :func:`validate_frame` is left out. Returns the catalogue and
    ``{flight: reason}`` of the flights left out.
    """
    out_dir = Path(out_dir)
    frames, rows = [], []
    counters: dict[str, int] = {}
    excluded: dict[str, str] = {}
    for n in names:
        meta = _git_show(git_dir, f"datasets/dataset/{n}_metadata.yaml").decode()
        family = _meta_value(meta, "trajectory_type")
        try:
            df = read_nanobench_csv(_git_show(git_dir, f"datasets/dataset/{n}.csv"), n)
        except ConfigError as exc:
            excluded[n] = str(exc)
            continue
        k = counters.get(family, 0)
        counters[family] = k + 1
        speed = next((s for s in ("slow", "medium", "fast") if f"_{s}" in n), "")
        ctrl = "mellinger" if "_mell" in n else "pid"
        rows.append({"flight": n, "family": family, "speed": speed, "controller": ctrl,
                     "rep": int(n.rsplit("rep", 1)[1]), "split": split_of(n, family, k),
                     "vbat_start": float(_meta_value(meta, "battery_voltage_start") or "nan"),
                     "vbat_end": float(_meta_value(meta, "battery_voltage_end") or "nan"), "rows": len(df)})
        df = df.astype({c: np.float32 for c in SOURCE_COLS if c != "t"})
        df.insert(0, "flight", n)
        frames.append(df)
    data = pd.concat(frames, ignore_index=True)
    data["flight"] = data["flight"].astype("category")
    out_dir.mkdir(parents=True, exist_ok=True)
    import pyarrow as pa
    import pyarrow.parquet as pq

    # byte-stream-split encoding halves the size of noisy float columns under zstd (26 → 13 MB here)
    pq.write_table(pa.Table.from_pandas(data, preserve_index=False), out_dir / PARQUET.name, compression="zstd",
                   compression_level=19, use_byte_stream_split=list(SOURCE_COLS), use_dictionary=["flight"])
    cat = pd.DataFrame(rows)
    cat.to_csv(out_dir / CATALOGUE.name, index=False)
    return cat, excluded
