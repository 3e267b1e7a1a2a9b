"""The bootstrap dataset (docs/design.md): determinism, schema, eq. (2) labels, split, load errors, config."""

import dataclasses
import json
import shutil

import numpy as np
import pandas as pd
import pytest

from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL
from quadmppi.core.state import DroneState
from quadmppi.data.dataset import (
    COLUMNS,
    LABEL_COLS,
    RPM_COLS,
    STATE_COLS,
    DatasetConfig,
    file_hash,
    fly_episode,
    formation_offsets,
    generate_dataset,
    load_dataset,
    split_episodes,
)
from quadmppi.sim import make_sim
from quadmppi.tasks.families import TaskSpec, sample_tasks

CFG = DatasetConfig(n_episodes=4, n_drones=4, seed=0)
"""Tiny dataset: 4 episodes (split 2/1/1) of 4 drones (drones 1 and 3 noisy)."""


@pytest.fixture(scope="session")
def generated(tmp_path_factory):
    """The same config generated three times: twice with 1 worker (different dirs), once with 2."""
    paths = {}
    for name, workers in (("a", 1), ("b", 1), ("w2", 2)):
        paths[name] = generate_dataset(CFG, tmp_path_factory.mktemp(f"data_{name}"), progress=False, workers=workers)
    return paths


@pytest.fixture(scope="session")
def ds(generated):
    return load_dataset(generated["a"])


def _groups(df):
    """(episode, drone) → rows sorted by t."""
    return {k: g.sort_values("t") for k, g in df.groupby(["episode", "drone"])}


# -- determinism ---------------------------------------------------------------------------------


def test_same_config_gives_same_file(generated):
    a, b = generated["a"], generated["b"]
    assert a.parent != b.parent
    assert file_hash(a) == file_hash(b)
    meta_a = json.loads(a.with_suffix(".json").read_text())
    meta_b = json.loads(b.with_suffix(".json").read_text())
    assert meta_a["hash"] == meta_b["hash"] == file_hash(a)
    assert meta_a["split"] == meta_b["split"]


def test_number_of_workers_does_not_change_the_file(generated):
    assert file_hash(generated["w2"]) == file_hash(generated["a"])


def test_random_drones_follow_the_episode_not_the_worker(tmp_path):
    """A randomised family draws each episode's drones from (seed, episode): the file is the same for 1 and
    2 workers (each worker's simulator has flown other episodes before), an episode flown alone in a fresh
    simulator gives its rows in the file, and another dataset seed draws other drones."""
    cfg = DatasetConfig(physics="realistic-random", n_episodes=3, n_drones=2, seed=0, noisy_fraction=0.0)
    tasks = sample_tasks(cfg.n_episodes, np.random.default_rng(cfg.seed),
                         low_altitude_fraction=cfg.low_altitude_fraction)
    one = generate_dataset(cfg, tmp_path / "w1", progress=False, workers=1)
    two = generate_dataset(cfg, tmp_path / "w2", progress=False, workers=2)
    assert file_hash(one) == file_hash(two)
    ep2 = load_dataset(one).df.query("episode == 2").reset_index(drop=True)
    alone = fly_episode(cfg, tasks[2], 2)[ep2.columns].reset_index(drop=True)
    pd.testing.assert_frame_equal(alone, ep2, check_dtype=False)
    with pytest.raises(ConfigError, match="seed 1 is not the dataset's seed 0"):
        fly_episode(cfg, tasks[0], 0, make_sim("realistic-random", 2, seed=1))
    drawn = load_dataset(one).drone_draws()  # what each episode's drones flew with: the simulator's own draws
    sim = make_sim("realistic-random", 2, seed=0)
    for e in range(3):
        sim.reset(DroneState.hover(np.zeros((2, 3)) + [0.0, 0.0, 1.0]), episode=e)
    pd.testing.assert_frame_equal(drawn, sim.draws, check_dtype=False)
    sim.close()
    assert drawn.tau_m_s.nunique() == 6  # six drones, six motor lags
    a = fly_episode(cfg, tasks[0], 0)
    b = fly_episode(dataclasses.replace(cfg, seed=1), tasks[0], 0)  # same task and no exploration noise
    assert not np.allclose(a[RPM_COLS].to_numpy(), b[RPM_COLS].to_numpy())


def test_a_dataset_without_effects_has_no_drone_draws(ds):
    with pytest.raises(ConfigError, match="physics 'explicit' has no effects: every drone is the nominal CF2X"):
        ds.drone_draws()


# -- schema and labels ---------------------------------------------------------------------------


def test_columns_and_metadata(ds):
    assert list(ds.df.columns) == COLUMNS
    for c in COLUMNS:
        assert c in ds.df.columns
    assert ds.meta["rows"] == len(ds.df) > 0
    assert ds.meta["columns"] == COLUMNS
    assert ds.meta["config"] == dataclasses.asdict(CFG)
    assert len(ds.meta["tasks"]) == CFG.n_episodes
    assert sorted(ds.df["episode"].unique()) == list(range(CFG.n_episodes))
    assert sorted(ds.df["drone"].unique()) == list(range(CFG.n_drones))
    assert np.isfinite(ds.df[STATE_COLS + RPM_COLS + LABEL_COLS].to_numpy()).all()


def test_rows_of_a_drone_are_contiguous_48hz_samples(ds):
    for g in _groups(ds.df).values():
        t = g["t"].to_numpy()
        assert t[0] == 0.0
        np.testing.assert_allclose(np.diff(t), DT_CTRL, rtol=0, atol=1e-12)


def test_labels_are_eq2_finite_differences(ds):
    """a_t = (v_{t+1} − v_t)/Δt (world) and (ω_{t+1} − ω_t)/Δt (body rates) for consecutive rows."""
    checked = 0
    for g in _groups(ds.df).values():
        v = g[["vx", "vy", "vz", "wx", "wy", "wz"]].to_numpy()
        lab = g[LABEL_COLS].to_numpy()
        np.testing.assert_allclose((v[1:] - v[:-1]) / DT_CTRL, lab[:-1], rtol=0, atol=1e-9)
        checked += len(g) - 1
    assert checked > 500


def test_euler_columns_match_the_quaternion(ds):
    q = ds.df[["qx", "qy", "qz", "qw"]].to_numpy()
    np.testing.assert_allclose(rotations.quat_to_rpy(q), ds.df[["roll", "pitch", "yaw"]].to_numpy(), atol=1e-9)


def _consecutive_pairs(df, every=7):
    """Row t and row t+1 of the same drone, every ``every``-th pair of every drone."""
    cur, nxt = [], []
    for g in _groups(df).values():
        idx = np.arange(0, len(g) - 1, every)
        cur.append(g.iloc[idx])
        nxt.append(g.iloc[idx + 1])
    return pd.concat(cur), pd.concat(nxt)


def test_rpm_on_row_t_is_applied_from_t_to_t_plus_1(ds, params):
    """Re-simulate one control step of the explicit sim from each row-t state with the row-t RPM."""
    cur, nxt = _consecutive_pairs(ds.df)
    assert cur["noisy"].any() and (~cur["noisy"]).any()
    rpm = cur[RPM_COLS].to_numpy()
    assert rpm.min() >= 0.0 and rpm.max() <= params.max_rpm  # stored after clipping
    sim = make_sim("explicit", len(cur))
    start = DroneState.from_array(cur[STATE_COLS].to_numpy())
    sim.reset(start)
    np.testing.assert_allclose(sim.state().as_array(), cur[STATE_COLS].to_numpy(), rtol=0, atol=1e-12)
    out = sim.step(rpm)
    assert not out.crashed.any()
    np.testing.assert_allclose(out.as_array(), nxt[STATE_COLS].to_numpy(), rtol=0, atol=1e-9)
    # the check can tell the alignments apart: the next row's RPM do not reproduce row t+1
    sim.reset(start)
    wrong = sim.step(nxt[RPM_COLS].to_numpy()).as_array()
    assert np.abs(wrong - nxt[STATE_COLS].to_numpy()).max() > 1e-6


# -- split by episode ----------------------------------------------------------------------------


def test_split_is_by_episode_disjoint_and_complete(ds):
    split = ds.meta["split"]
    sets = {k: set(split[k]) for k in ("train", "val", "test")}
    assert all(sets.values())
    assert not (sets["train"] & sets["val"]) and not (sets["train"] & sets["test"]) and not (sets["val"] & sets["test"])
    assert sets["train"] | sets["val"] | sets["test"] == set(range(CFG.n_episodes))
    parts = {k: ds.split(k) for k in sets}
    assert sum(len(p) for p in parts.values()) == len(ds.df)
    for k, p in parts.items():
        assert set(p["episode"]) == sets[k]
    idx = [set(p.index) for p in parts.values()]
    assert not (idx[0] & idx[1]) and not (idx[0] & idx[2]) and not (idx[1] & idx[2])
    with pytest.raises(ConfigError, match="split"):
        ds.split("holdout")


def test_split_episodes_is_seeded_and_sized():
    a = split_episodes(50, 3, 0.1, 0.2)
    assert a == split_episodes(50, 3, 0.1, 0.2)
    assert (len(a["train"]), len(a["val"]), len(a["test"])) == (35, 5, 10)
    assert sorted(a["train"] + a["val"] + a["test"]) == list(range(50))
    assert a != split_episodes(50, 4, 0.1, 0.2)


# -- load errors ---------------------------------------------------------------------------------


@pytest.fixture
def copy_of(generated, tmp_path):
    """A private copy of the dataset files to damage; returns the parquet path."""
    src = generated["a"]
    dst = tmp_path / src.name
    shutil.copy(src, dst)
    shutil.copy(src.with_suffix(".json"), dst.with_suffix(".json"))
    return dst


def test_load_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_dataset(tmp_path / "explicit.parquet")


def test_load_missing_json(copy_of):
    copy_of.with_suffix(".json").unlink()
    with pytest.raises(ConfigError, match=r"metadata .*explicit\.json is missing"):
        load_dataset(copy_of)


def test_load_truncated_parquet(copy_of):
    data = copy_of.read_bytes()
    copy_of.write_bytes(data[: len(data) // 2])
    with pytest.raises(ConfigError, match="hash .* truncated or was changed"):
        load_dataset(copy_of)


def test_load_corrupted_json(copy_of):
    meta = copy_of.with_suffix(".json")
    meta.write_text(meta.read_text()[:-40])
    with pytest.raises(ConfigError, match="not valid JSON"):
        load_dataset(copy_of)


def test_load_json_without_hash(copy_of):
    meta_path = copy_of.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    del meta["hash"]
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ConfigError, match="lacks the key 'hash'"):
        load_dataset(copy_of)


def test_load_dropped_column_named(copy_of):
    df = pd.read_parquet(copy_of).drop(columns=["az"])
    df.to_parquet(copy_of, index=False)
    meta_path = copy_of.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    meta["hash"] = file_hash(copy_of)  # a consistent file, just the wrong schema
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ConfigError, match=r"lacks columns \['az'\]"):
        load_dataset(copy_of)


def test_load_intact_copy(copy_of, ds):
    pd.testing.assert_frame_equal(load_dataset(copy_of).df, ds.df)


# -- config validation ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("physics", "mujoco"),
        ("n_episodes", 0),
        ("n_drones", 28),
        ("n_drones", 0),
        ("exploration_noise", 1.5),
        ("noisy_fraction", -0.1),
        ("low_altitude_fraction", 2.0),
    ],
)
def test_config_validation_names_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        DatasetConfig(**{field: value})


# -- exploration noise ---------------------------------------------------------------------------


def test_exploration_noise_only_on_noisy_drones(ds):
    df = ds.df
    noisy = df.groupby("drone")["noisy"].first()
    assert noisy.any() and not noisy.all()
    assert (df.groupby("drone")["noisy"].nunique() == 1).all()  # a drone is noisy in every episode or never
    hp = {}
    for (ep, drone), g in _groups(df).items():
        r = g[RPM_COLS]
        hp[ep, drone] = (r - r.rolling(5, center=True, min_periods=1).mean()).to_numpy().std()
    clean = [v for (_, d), v in hp.items() if not noisy[d]]
    loud = [v for (_, d), v in hp.items() if noisy[d]]
    assert min(loud) > 10 * max(clean)


def test_noise_free_drones_fly_as_without_noise(ds):
    """Re-flying an episode with noisy_fraction=0: the noise-free drones' RPM are identical, the
    noisy drones' differ."""
    ep = ds.meta["split"]["train"][0]
    task = TaskSpec(**ds.meta["tasks"][ep])
    clean = fly_episode(dataclasses.replace(CFG, noisy_fraction=0.0), task, ep)
    assert not clean["noisy"].any()
    rows = ds.df[ds.df["episode"] == ep]
    for drone in range(CFG.n_drones):
        a = rows[rows["drone"] == drone][RPM_COLS].to_numpy()
        b = clean[clean["drone"] == drone][RPM_COLS].to_numpy()
        m = min(len(a), len(b))
        assert m > 10
        diff = np.abs(a[:m] - b[:m]).max()
        if rows[rows["drone"] == drone]["noisy"].iloc[0]:
            assert diff > 100.0
        else:
            assert len(a) == len(b)
            assert diff < 1e-9


# -- formation and low altitude ------------------------------------------------------------------


@pytest.mark.parametrize("layer", [0.2, 0.08])
def test_formation_has_no_drone_above_another(layer):
    off = formation_offsets(27, 0.6, layer)
    assert off.shape == (27, 3)
    assert len(np.unique(off.round(9), axis=0)) == 27
    d = np.linalg.norm(off[:, None, :2] - off[None, :, :2], axis=-1)
    d[np.diag_indices(27)] = np.inf
    assert d.min() > 0.15
    assert set(np.round(off[:, 2], 9)) == {0.0, layer, round(2 * layer, 9)}
    np.testing.assert_array_equal(formation_offsets(5, 0.6, layer), off[:5])


def test_low_altitude_fraction_one_flies_every_task_low(tmp_path):
    cfg = DatasetConfig(n_episodes=3, n_drones=2, low_altitude_fraction=1.0, seed=1)
    df = load_dataset(generate_dataset(cfg, tmp_path, progress=False, workers=1)).df
    assert len(df) > 0
    assert df["height"].between(0.05, 0.3).all()
    start = df[df["t"] == 0.0]
    layer = (start["z"] - start["height"]).round(9)
    assert set(layer) <= {0.0, 0.08, 0.16}  # the low-altitude layer spacing
    assert df.groupby("episode")["height"].nunique().eq(1).all()


def test_serial_generation_closes_its_simulators_and_workers_never_share_them(tmp_path):
    import os

    from quadmppi.data import dataset

    cfg = DatasetConfig(physics="pybullet", n_episodes=1, n_drones=1, seed=3)
    generate_dataset(cfg, tmp_path, progress=False, workers=1)
    assert not dataset._SIMS  # closed and forgotten, not left open for a forked worker to inherit
    dataset._episode_job((cfg, dataset.sample_tasks(1, np.random.default_rng(0))[0], 0))
    (key,) = dataset._SIMS
    assert key[0] == os.getpid()  # a child process (another pid) builds its own
    dataset._close_sims()
    assert not dataset._SIMS


def test_library_and_notebook_default_exploration_noise_agree():
    from pathlib import Path

    from quadmppi.pipeline.runner import notebook_parameters

    nb = Path(__file__).resolve().parents[1] / "notebooks" / "01_dataset.ipynb"
    assert notebook_parameters(nb)["exploration_noise"] == DatasetConfig().exploration_noise
