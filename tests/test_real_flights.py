"""Real flights: package data, loader and schema errors, converter, frames, motor numbering, split."""

import math

import numpy as np
import pandas as pd
import pytest

from quadmppi.core.errors import ConfigError
from quadmppi.real import fit
from quadmppi.real import flights as F


def _frame(n=50, dt=0.01):
    """A small valid source frame: level hover at 1 m, yawed 90°, rolling about world x at 1 rad/s."""
    t = np.arange(n) * dt
    s = math.sin(math.pi / 4)
    d = {"t": t, "px": 0.1 * t, "py": np.zeros(n), "pz": np.ones(n), "qx": np.zeros(n), "qy": np.zeros(n),
         "qz": np.full(n, s), "qw": np.full(n, s), "vx": np.full(n, 0.1), "vy": np.zeros(n), "vz": np.zeros(n),
         "wx_vicon": np.ones(n), "wy_vicon": np.zeros(n), "wz_vicon": np.zeros(n),
         "imu_gyro_x": np.zeros(n), "imu_gyro_y": np.zeros(n), "imu_gyro_z": np.zeros(n),
         "motor_motor_m1": np.full(n, 50000.0), "motor_motor_m2": np.full(n, 51000.0),
         "motor_motor_m3": np.full(n, 52000.0), "motor_motor_m4": np.full(n, 53000.0),
         "pwr_pm_vbat": np.full(n, 3.7), "sp_ctrltarget_x": np.zeros(n), "sp_ctrltarget_y": np.zeros(n),
         "sp_ctrltarget_z": np.ones(n)}
    return pd.DataFrame(d)


# -- package data ------------------------------------------------------------------------------------


def test_package_data_is_small_licensed_and_documented():
    total = sum(p.stat().st_size for p in F.DATA_DIR.iterdir() if p.is_file())
    assert total <= 25e6
    lic = (F.DATA_DIR / "LICENSE").read_text()
    assert "Copyright (c) 2026, Syed Izzat Ullah and Jose Baca" in lic and "BSD 3-Clause" in lic
    readme = (F.DATA_DIR / "README.md").read_text()
    assert F.UPSTREAM_COMMIT in readme and F.UPSTREAM_REPO in readme
    for name in F.catalogue()["flight"]:
        assert name in readme


def test_catalogue_split_is_by_family_and_covers_the_packaged_families():
    cat = F.catalogue()
    assert set(cat.loc[cat["split"] == "test", "family"]) == set(F.TEST_FAMILIES)
    assert not set(cat.loc[cat["split"] != "test", "family"]) & set(F.TEST_FAMILIES)
    assert {"circle", "oval", "trefoil", "linear_ramp", "lissajous"} <= set(cat.loc[cat["split"] == "train", "family"])
    assert (cat["split"] == "val").sum() >= 3
    assert set(cat["family"]) <= set(F.FAMILIES)


def test_every_packaged_flight_loads_and_validates():
    raw = F.load_flights()
    assert len(raw) == len(F.catalogue())
    for df in raw.values():
        assert list(df.columns) == list(F.SOURCE_COLS)


def test_select_tiny_subset_and_errors():
    tiny = F.select("test", per_family=1)
    assert len(tiny) == len(F.TEST_FAMILIES)
    with pytest.raises(ConfigError, match="split='dev' unknown; allowed"):
        F.select("dev")
    with pytest.raises(ConfigError, match=r"families \['spiral'\] unknown; allowed"):
        F.select(None, families=("spiral",))
    with pytest.raises(ConfigError, match=r"flight\(s\) \['B0_nothing'\] not in"):
        F.load_flights(["B0_nothing"])


# -- schema errors -------------------------------------------------------------------------------------


def test_missing_column_names_flight_and_column():
    with pytest.raises(ConfigError, match=r"flight 'f1'.*column\(s\) \['pwr_pm_vbat'\] missing"):
        F.validate_frame(_frame().drop(columns="pwr_pm_vbat"), "f1")


def test_nan_names_flight_column_and_row():
    df = _frame()
    df.loc[7, "vy"] = np.nan
    with pytest.raises(ConfigError, match=r"flight 'f2', column 'vy': 1 non-finite value\(s\), first at row 7"):
        F.validate_frame(df, "f2")


def test_non_monotonic_time_is_refused():
    df = _frame()
    df.loc[10, "t"] = df.loc[9, "t"]
    with pytest.raises(ConfigError, match=r"flight 'f3', column 't': time is not strictly increasing at row 10"):
        F.validate_frame(df, "f3")


def test_units_are_checked():
    df = _frame()
    df["pwr_pm_vbat"] = 3700.0  # mV, not V
    with pytest.raises(ConfigError, match=r"column 'pwr_pm_vbat': battery voltage range .* outside"):
        F.validate_frame(df, "f4")
    df = _frame()
    df.loc[3, "motor_motor_m2"] = 1.9e6
    with pytest.raises(ConfigError, match=r"column 'motor_motor_m2': PWM range .* outside \[0, 65535\]"):
        F.validate_frame(df, "f5")
    df = _frame()
    df["qw"] = 2.0
    with pytest.raises(ConfigError, match="unit quaternion"):
        F.validate_frame(df, "f6")


def test_truncated_csv_names_the_flight_and_column(tmp_path):
    text = _frame().to_csv(index=False)
    cut = text[: text.rstrip("\n").rfind(",", 0, len(text) - 40)]  # the last row stops mid-line
    with pytest.raises(ConfigError, match=r"flight 'cut'.*column '.*': 1 non-finite value"):
        F.read_nanobench_csv(cut.encode(), "cut")
    df = F.read_nanobench_csv(text.encode(), "whole")
    assert df["t"].iloc[0] == 0.0 and len(df) == 50


def test_truncated_parquet_is_a_clear_error(tmp_path):
    p = tmp_path / "flights.parquet"
    _frame().assign(flight="x").to_parquet(p)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(ConfigError, match="cannot be read as parquet.*truncated or corrupt"):
        F.load_flights(path=p)
    with pytest.raises(ConfigError, match="no such file"):
        F.load_flights(path=tmp_path / "absent.parquet")


# -- conversion --------------------------------------------------------------------------------------


def test_world_to_body_rates_hand_checked():
    # yaw 90°: body x points along world y, body y along world −x; a world-x rotation is a body −y one
    s = math.sin(math.pi / 4)
    q = np.array([[0.0, 0.0, s, s]])
    assert np.allclose(F.body_rates(q, np.array([[1.0, 0.0, 0.0]]), "world"), [[0.0, -1.0, 0.0]])
    assert np.allclose(F.body_rates(q, np.array([[0.0, 1.0, 0.0]]), "world"), [[1.0, 0.0, 0.0]])
    assert np.allclose(F.body_rates(q, np.array([[0.0, 0.0, 2.0]]), "world"), [[0.0, 0.0, 2.0]])
    # roll 90° about body x: body z points along world −y; world z rate is a body +y rate
    q = np.array([[s, 0.0, 0.0, s]])
    assert np.allclose(F.body_rates(q, np.array([[0.0, 0.0, 1.0]]), "world"), [[0.0, 1.0, 0.0]])
    assert np.allclose(F.body_rates(q, np.array([[0.0, 0.0, 1.0]]), "body"), [[0.0, 0.0, 1.0]])
    with pytest.raises(ConfigError, match="rate_frame='ned' unknown"):
        F.body_rates(q, q[:, :3], "ned")


def test_to_flight_resamples_onto_a_fixed_step_in_our_conventions():
    df = _frame(n=40, dt=0.01)
    df["t"] += 0.003 * np.sin(np.arange(40))  # jittered source clock
    df.loc[5:, ["qx", "qy", "qz", "qw"]] *= -1  # the same rotation with the other sign
    f = F.to_flight(df, "jitter", "circle", dt=0.02, rate_frame="world")
    assert np.allclose(np.diff(f.t), 0.02)
    assert f.states.shape == (len(f.t), 13) and f.pwm.shape == (len(f.t), 4)
    s = math.sin(math.pi / 4)
    assert np.allclose(f.states[:, 3:7], [0, 0, s, s])  # sign-continuous, renormalised, w ≥ 0
    assert np.allclose(f.states[:, 10:13], [0, -1, 0])  # world x rate → body −y (yaw 90°)
    src_t = df["t"].to_numpy() - df["t"].iloc[0]
    assert np.allclose(f.states[:, 0], np.interp(f.t, src_t, 0.1 * np.arange(40) * 0.01))
    assert np.allclose(f.pwm, [50000, 51000, 52000, 53000])  # motor i = firmware m(i+1)
    assert f.airborne.all()
    with pytest.raises(ConfigError, match="dt=0.5 must be a number in"):
        F.to_flight(df, "x", "circle", dt=0.5)
    with pytest.raises(ConfigError, match="family='spiral' unknown"):
        F.to_flight(df, "x", "spiral")


def test_vicon_rates_are_body_rates_on_the_packaged_flights():
    # NanoBench documents w*_vicon as world frame; on real flights they agree better with the body rates
    # of the Vicon quaternions than with the world ones (evidence for rate_frame='body', README).
    raw = F.load_flights(["B3_figure8_fast_rep1", "B8_star_fast_rep1"])
    for name, df in raw.items():
        f = F.to_flight(df, name, "star", rate_frame="body")
        ok = f.airborne
        qb = F.quaternion_rates(f.states[:, 3:7], f.dt, "body")
        qw = F.quaternion_rates(f.states[:, 3:7], f.dt, "world")
        src = f.states[:, 10:13]  # w*_vicon as given
        err_body = np.sqrt(((src - qb)[ok, 2] ** 2).mean())
        err_world = np.sqrt(((src - qw)[ok, 2] ** 2).mean())
        assert err_body < 0.8 * err_world, (name, err_body, err_world)


def test_motor_numbering_on_a_roll_and_pitch_manoeuvre():
    # Firmware m1..m4 = our motors 0..3 (front-right, back-right, back-left, front-left): +roll ← raise 2, 3,
    # +pitch ← raise 1, 2. On a real flight the strongest roll/pitch accelerations (gyro derivative) must
    # follow the sign of our mixes of the PWM 40 ms earlier; a left–right mirrored numbering would not.
    from scipy.signal import savgol_filter

    df = F.load_flights(["B3_figure8_fast_rep1"])["B3_figure8_fast_rep1"]
    f = F.to_flight(df, "B3_figure8_fast_rep1", "figure_eight")
    alpha = savgol_filter(f.gyro, 11, 2, deriv=1, delta=f.dt, axis=0)
    p = fit.lag_filter(f.pwm, f.dt, 0.0, 0.04)
    cases = ((0, fit.ROLL_MIX, fit.ROLL_MIX[[3, 2, 1, 0]]), (1, fit.PITCH_MIX, fit.PITCH_MIX[[1, 0, 3, 2]]))
    for axis, mix, mirror in cases:
        ok = f.airborne & (np.abs(alpha[:, axis]) > np.percentile(np.abs(alpha[f.airborne, axis]), 95))
        m = p @ mix - np.median(p[f.airborne] @ mix)  # imbalance removed: the manoeuvre's part of the mix
        agree = np.mean(np.sign(m[ok]) == np.sign(alpha[ok, axis] - np.median(alpha[f.airborne, axis])))
        assert agree > 0.75, (axis, agree)
        corr = np.corrcoef(p[f.airborne] @ mix, alpha[f.airborne, axis])[0, 1]
        corr_mirror = np.corrcoef(p[f.airborne] @ mirror, alpha[f.airborne, axis])[0, 1]
        assert corr > 0.3 and corr_mirror < 0, (axis, corr, corr_mirror)
