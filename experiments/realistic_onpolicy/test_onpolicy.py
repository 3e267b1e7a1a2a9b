"""On-policy data aggregation (quadmppi/evaluation/onpolicy.py) and the evaluation's simulator seed."""
# ruff: noqa: D103, ANN001, ANN201, ANN202  (tests, as tests/ in pyproject.toml)

import json

import numpy as np
import pandas as pd
import pytest

from experiments.realistic_onpolicy.onpolicy import ONPOLICY_SEED, OnPolicyConfig, aggregate, episode_rows, fly_onpolicy
from quadmppi.control.mppi import MPPIConfig
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL
from quadmppi.data.dataset import COLUMNS, DatasetConfig, generate_dataset, load_dataset
from quadmppi.evaluation.runner import eval_tasks, evaluate
from quadmppi.learning.training import transitions
from quadmppi.models.analytical import AnalyticalModel
from quadmppi.sim.rollout import Flight

PH = "realistic-random"
TINY = MPPIConfig(K=32, T=5)


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A 3-episode, 2-drone bootstrap dataset of the randomised family."""
    cfg = DatasetConfig(physics=PH, n_episodes=3, n_drones=2, seed=0)
    return load_dataset(generate_dataset(cfg, tmp_path_factory.mktemp("base"), progress=False, workers=1))


@pytest.fixture(scope="module")
def flown():
    """Four short on-policy flights of the analytical model, in one batch and in chunks of one and three."""
    model = AnalyticalModel()
    out = {c: fly_onpolicy(PH, model, OnPolicyConfig(n_episodes=4, chunk=c, max_duration_s=0.3), TINY,
                           first_episode=10, progress=False) for c in (4, 1, 3)}
    return out


def test_rows_do_not_depend_on_how_the_episodes_are_chunked(flown):
    rows, eps = flown[4]
    assert list(rows.columns) == COLUMNS and sorted(rows.episode.unique()) == [10, 11, 12, 13]
    assert (rows.drone == 0).all() and not rows.noisy.any()
    assert list(eps.episode) == [0, 1, 2, 3]
    for c in (1, 3):
        pd.testing.assert_frame_equal(flown[c][0], rows, check_exact=False, rtol=1e-6, atol=1e-6)
        pd.testing.assert_frame_equal(flown[c][1][["episode", "crashed"]], eps[["episode", "crashed"]])
    # each episode's rows are its window: 0.3 s = 14 control steps + the start sample less the unlabelled last
    assert rows.groupby("episode").size().tolist() == [int(np.floor(0.3 / DT_CTRL + 1e-9))] * 4
    tasks = eval_tasks(4, ONPOLICY_SEED)
    first = rows[rows.episode == 12].iloc[0]
    assert first.task == tasks[2].kind and first.speed == pytest.approx(tasks[2].speed)
    start = tasks[2].trajectory().sample(np.array([0.0])).pos[0]
    assert first[["x", "y", "z"]].to_numpy(float) == pytest.approx(start, abs=1e-9)
    assert first[["xd", "yd", "zd"]].to_numpy(float) == pytest.approx(start, abs=1e-9)


def test_the_on_policy_drones_are_their_seeds_own():
    """The seed draws the drones: another seed flies other drones (and seed 0, the evaluation's, is refused)."""
    model, kw = AnalyticalModel(), dict(first_episode=0, progress=False)
    a, _ = fly_onpolicy(PH, model, OnPolicyConfig(n_episodes=1, max_duration_s=0.2, seed=5), TINY, **kw)
    b, _ = fly_onpolicy(PH, model, OnPolicyConfig(n_episodes=1, max_duration_s=0.2, seed=6), TINY, **kw)
    assert len(a) and not np.allclose(a[["ax", "ay", "az"]].to_numpy(), b[["ax", "ay", "az"]].to_numpy()[:len(a)])
    with pytest.raises(ConfigError, match="seed=0 is the dataset's and the evaluation's drone seed"):
        OnPolicyConfig(seed=0)


def test_the_evaluation_seed_picks_the_simulated_drones():
    trajs = [t.trajectory() for t in eval_tasks(2)]
    kw = dict(progress=False, max_duration_s=0.5)
    default = evaluate(PH, "pid", trajs, **kw).episodes
    zero = evaluate(PH, "pid", trajs, sim_seed=0, **kw).episodes
    other = evaluate(PH, "pid", trajs, sim_seed=3, **kw).episodes
    pd.testing.assert_frame_equal(default.drop(columns="ms_per_step"), zero.drop(columns="ms_per_step"))
    assert not np.allclose(default.pos_err, other.pos_err)
    with pytest.raises(ConfigError, match="seed=-1"):
        evaluate(PH, "pid", trajs, sim_seed=-1, **kw)
    # a Table 1 run passes it through: its rows are the evaluation's with that seed
    from quadmppi.evaluation.runner import Setup, run_table

    eps, _ = run_table([Setup(PH, "none", "pid", "none")], lambda *a: None, 2, TINY, max_duration_s=0.5,
                       progress=False, sim_seed=3)
    assert eps.pos_err.to_numpy() == pytest.approx(other.pos_err.to_numpy(), rel=1e-12)


def test_episode_rows_cut_each_episode_at_its_window_and_before_a_crash():
    S, E = 10, 3
    t = np.arange(S + 1) * DT_CTRL
    states = np.zeros((S + 1, E, 13))
    states[..., 6] = 1.0
    states[..., 9] = np.arange(S + 1)[:, None] * 0.1  # vz grows 0.1 m/s per step: az = 0.1 / Δt
    crashed = np.zeros((S + 1, E), dtype=bool)
    crashed[6:, 1] = True  # episode 1 crashes at sample 6
    fl = Flight(t, states, np.full((S, E, 4), 14000.0), crashed)
    ref = np.zeros((S + 1, E, 12))
    ref[..., 2] = 1.0
    tasks = eval_tasks(3)
    rows = episode_rows(fl, ref, np.array([4 * DT_CTRL, 10 * DT_CTRL, 2.5 * DT_CTRL]), tasks, 7)
    assert rows.groupby("episode").size().to_dict() == {7: 4, 8: 5, 9: 2}
    assert rows.az.to_numpy() == pytest.approx(0.1 / DT_CTRL)
    assert (rows.zd == 1.0).all() and (rows.drone == 0).all()
    with pytest.raises(ConfigError, match=r"durations \(2\), tasks \(3\) and ref \(3\)"):
        episode_rows(fl, ref, np.zeros(2), tasks, 0)


def test_aggregate_writes_a_dataset_with_the_new_episodes_in_every_split(base, flown, tmp_path):
    rows, _ = flown[4]
    rows = rows.assign(episode=rows.episode + 90)  # 100 … 103, after the base's 0 … 2
    path = aggregate(base, rows, tmp_path / "agg.parquet", {"model": "analytical", "config": OnPolicyConfig()})
    ds = load_dataset(path)  # the hash in its metadata is the file's
    assert len(ds.df) == len(base.df) + len(rows)
    split = ds.meta["split"]
    assert sorted(sum(split.values(), [])) == [0, 1, 2, 100, 101, 102, 103]
    assert all(set(base.meta["split"][k]) <= set(split[k]) for k in split)
    assert all(any(e >= 100 for e in split[k]) for k in split)  # early stopping and the test see on-policy data
    meta = json.loads(path.with_suffix(".json").read_text())["onpolicy"]
    assert meta["base_hash"] == base.hash and meta["episodes"] == [100, 101, 102, 103] and meta["rows"] == len(rows)
    assert meta["config"]["seed"] == ONPOLICY_SEED and meta["model"] == "analytical"
    x, _, _ = transitions(ds.split("train"))  # consecutive samples of one drone only: none across the seam
    assert len(x) == len(transitions(base.split("train"))[0]) + len(transitions(
        rows[rows.episode.isin(split["train"])])[0])


def test_aggregate_names_bad_input(base, flown, tmp_path):
    rows, _ = flown[4]
    with pytest.raises(ConfigError, match=r"episodes \[0, 1, 2\]… are already the dataset's; number them after its "
                       r"last \(2\)"):
        aggregate(base, rows.assign(episode=rows.episode % 3), tmp_path / "a.parquet", {})
    with pytest.raises(ConfigError, match=r"rows lack columns \['t'\]"):
        aggregate(base, rows.drop(columns="t").assign(episode=50), tmp_path / "a.parquet", {})
    with pytest.raises(ConfigError, match="rows is empty"):
        aggregate(base, rows.iloc[:0], tmp_path / "a.parquet", {})
    assert not (tmp_path / "a.parquet").exists()  # nothing half-written


@pytest.mark.parametrize(("field", "value", "match"), [
    ("n_episodes", 0, "n_episodes=0 must be an integer ≥ 1"), ("chunk", True, "chunk=True"),
    ("seed", -2, "seed=-2 must be an integer ≥ 0"), ("seed", 1.5, "seed=1.5"),
    ("max_duration_s", float("inf"), "max_duration_s=inf must be None or a finite number > 0"),
    ("max_duration_s", 0, "max_duration_s=0")])
def test_on_policy_config_names_bad_values(field, value, match):
    with pytest.raises(ConfigError, match=match):
        OnPolicyConfig(**{field: value})
