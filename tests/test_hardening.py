"""Bad inputs get a ConfigError naming the value, the field and what is allowed (never a raw numpy,
torch or pybullet error). One test per probe."""

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest
import torch

from quadmppi.core.devices import resolve_device
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL, URDF_PATH, cf2x, load_params
from quadmppi.core.state import DroneState
from quadmppi.data.dataset import COLUMNS, Dataset, DatasetConfig, file_hash, load_dataset, split_episodes
from quadmppi.evaluation.runner import Setup, eval_tasks, run_table
from quadmppi.learning.training import train_model
from quadmppi.models.analytical import AnalyticalModel
from quadmppi.sim import PHYSICS_NAMES, make_sim
from quadmppi.sim.env import HoverEnv
from quadmppi.sim.pybullet import PyBulletSim

# -- simulator arguments -------------------------------------------------------------------------


@pytest.mark.parametrize("make", [lambda: PyBulletSim(1, aero="drag"),
                                  lambda: make_sim("pybullet-aero", 1, aero="drag")],
                         ids=["PyBulletSim", "make_sim"])
def test_aero_as_a_string_is_refused(make):
    """'drag' was split into the letters d, r, a, g ('aero effect(s) ['d', 'r', 'a', 'g'] unknown')."""
    with pytest.raises(ConfigError, match=r"aero='drag' must be a tuple or list of effect names"):
        make()


@pytest.mark.parametrize("backend", ["explicit", "pybullet"])
@pytest.mark.parametrize("rpm", ["abc", [["a", "b", "c", "d"]], [[{}, 1.0, 2.0, 3.0]]],
                         ids=["str", "str-rows", "dict"])
def test_rpm_as_text_is_named(backend, rpm):
    """numpy's 'could not convert string to float' became a ConfigError naming rpm."""
    sim = make_sim(backend, 1)
    sim.reset(DroneState.hover([[0.0, 0.0, 1.0]]))
    with pytest.raises(ConfigError, match=r"rpm=.* is not an array of numbers.*\(1, 4\) motor speeds"):
        sim.step(rpm)
    sim.close()


@pytest.mark.parametrize("damping", ["x", float("nan"), -0.1, None, True])
@pytest.mark.parametrize("make", [lambda d: PyBulletSim(1, damping=d), lambda d: AnalyticalModel(damping=d)],
                         ids=["PyBulletSim", "AnalyticalModel"])
def test_bad_damping_is_named(make, damping):
    with pytest.raises(ConfigError, match=r"damping=.* must be a finite number ≥ 0"):
        make(damping)


# -- seeds ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", ["x", -1, 1.5, None, True])
@pytest.mark.parametrize("where", ["DatasetConfig", "eval_tasks", "run_table"])
def test_bad_seed_is_named(where, seed):
    with pytest.raises(ConfigError, match=r"seed=.* must be an integer ≥ 0"):
        if where == "DatasetConfig":
            DatasetConfig(seed=seed)
        elif where == "eval_tasks":
            eval_tasks(2, seed)
        else:
            run_table([Setup("explicit", "none", "pid", "default")], lambda *a: None, 1, None, seed=seed)


# -- devices -------------------------------------------------------------------------------------


@pytest.mark.parametrize("device", ["gpu", "tpu", "cuda:x", "meta", 0])
@pytest.mark.parametrize("where", ["resolve_device", "AnalyticalModel", "load_model"])
def test_unknown_device_is_named(where, device, tmp_path):
    with pytest.raises(ConfigError, match=r"device=.* is unknown; allowed: 'cpu', 'cuda', 'cuda:N'.*available"):
        if where == "resolve_device":
            resolve_device(device)
        elif where == "AnalyticalModel":
            AnalyticalModel(device=device)
        else:
            _checkpoint_device(tmp_path, device)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
@pytest.mark.parametrize("device", ["cuda", "cuda:0", torch.device("cuda")])
def test_cuda_without_a_gpu_is_named(device):
    with pytest.raises(ConfigError, match="no CUDA device is available"):
        AnalyticalModel(device=device)


def test_cuda_index_past_the_gpus_is_named():
    with pytest.raises(ConfigError, match=r"device='cuda:99'"):
        resolve_device("cuda:99")


def test_good_devices_resolve():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device(torch.device("cpu")) == torch.device("cpu")
    assert AnalyticalModel(device="cpu").step(torch.zeros(1, 13), torch.zeros(1, 4)).device.type == "cpu"


def _checkpoint_device(tmp_path, device):
    from quadmppi.learning.checkpoints import load_model, save_model
    from quadmppi.learning.training import TrainConfig
    from quadmppi.models.learned import build_learned

    ds = Dataset(pd.DataFrame(), {"hash": "0" * 64, "config": {"physics": "explicit"}})
    path = save_model(tmp_path / "m.pt", build_learned("mlp-residual"), ds, TrainConfig())
    load_model(path, device=device)


# -- the URDF and QuadParams ---------------------------------------------------------------------


def _urdf(tmp_path, old, new):
    text = URDF_PATH.read_text()
    assert old in text
    path = tmp_path / "bad.urdf"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize("xyz", ["0.1 0.2", "0.1 0.2 0.3 0.4", "0.1 a 0", "0.1 nan 0", ""])
def test_motor_position_needs_three_numbers(tmp_path, xyz):
    """'0.1 0.2' was a numpy broadcasting error; a non-number a raw float() ValueError."""
    path = _urdf(tmp_path, 'xyz="-0.028072 -0.028072 0"', f'xyz="{xyz}"')
    with pytest.raises(ConfigError, match=r"joint 'prop1_joint' <origin> xyz=.*3 .*numbers"):
        load_params(path)


@pytest.mark.parametrize("t2w", ["1", "0.9"])
def test_thrust2weight_at_most_one_refused_in_the_urdf(tmp_path, t2w):
    """thrust2weight ≤ 1 gave MAX_RPM ≤ HOVER_RPM: a drone that cannot hover, silently."""
    path = _urdf(tmp_path, 'thrust2weight="2.25"', f'thrust2weight="{t2w}"')
    with pytest.raises(ConfigError, match=rf"bad\.urdf.*thrust2weight={float(t2w)} must be > 1"):
        load_params(path)


@pytest.mark.parametrize(("field", "value", "match"), [
    ("thrust2weight", 0.9, "thrust2weight=0.9 must be > 1"),
    ("thrust2weight", 1.0, "thrust2weight=1.0 must be > 1"),
    ("mass", 0.0, "mass=0.0 must be > 0"),
    ("mass", float("nan"), "mass=nan is not allowed"),
    ("kf", -1e-10, "kf=-1e-10 must be > 0"),
    ("km", float("inf"), "km=inf is not allowed"),
    ("arm", "0.04", "arm='0.04' is not allowed"),
    ("prop_radius", 0, "prop_radius=0 must be > 0"),
    ("gravity", -9.8, "gravity=-9.8 must be > 0"),
    ("collision_radius", 0.0, "collision_radius=0.0 must be > 0"),
    ("collision_height", -0.01, "collision_height=-0.01 must be > 0"),
    ("inertia", (1e-5, 1e-5), r"inertia=\(1e-05, 1e-05\) must be 3 finite numbers > 0"),
    ("inertia", (1e-5, 0.0, 1e-5), "inertia=.* must be 3 finite numbers > 0"),
    ("inertia", (1e-5, float("nan"), 1e-5), "inertia=.* is not allowed"),
    ("motor_positions", np.zeros((3, 3)), r"motor_positions=.* must be a \(4, 3\) array"),
    ("motor_positions", np.full((4, 3), np.nan), r"motor_positions=.* must be a \(4, 3\) array of finite"),
])
def test_quadparams_validates_itself(field, value, match):
    with pytest.raises(ConfigError, match=rf"QuadParams\.{match}"):
        dataclasses.replace(cf2x(), **{field: value})


def test_quadparams_accepts_a_valid_change():
    heavy = dataclasses.replace(cf2x(), mass=0.054, inertia=(2e-5, 2e-5, 3e-5))
    assert heavy.max_rpm > heavy.hover_rpm


# -- datasets ------------------------------------------------------------------------------------


def _rows(n_episodes=2, n_drones=2, n_steps=4) -> pd.DataFrame:
    """A well-formed little dataset frame (hover rows)."""
    ep, dr, k = np.meshgrid(np.arange(n_episodes), np.arange(n_drones), np.arange(n_steps), indexing="ij")
    df = pd.DataFrame({c: np.zeros(ep.size) for c in COLUMNS})
    df["episode"], df["drone"] = ep.ravel().astype(np.int32), dr.ravel().astype(np.int32)
    df["t"] = k.ravel() * DT_CTRL
    df["z"], df["qw"] = 1.0, 1.0
    df["rpm0"] = df["rpm1"] = df["rpm2"] = df["rpm3"] = cf2x().hover_rpm
    df["task"], df["noisy"] = "line", False
    return df[COLUMNS]


def _write(tmp_path, df, val_fraction=0.1, n_episodes=None):
    n_episodes = n_episodes or max(int(df["episode"].max()) + 1 if len(df) else 1, 1)
    path = tmp_path / "explicit.parquet"
    df.to_parquet(path, index=False)
    cfg = dataclasses.asdict(DatasetConfig(n_episodes=n_episodes, n_drones=2, val_fraction=val_fraction))
    meta = {"hash": file_hash(path), "rows": len(df), "config": cfg,
            "split": split_episodes(n_episodes, 0, val_fraction, cfg["test_fraction"])}
    path.with_suffix(".json").write_text(json.dumps(meta))
    return path


def test_well_formed_dataset_loads(tmp_path):
    assert len(load_dataset(_write(tmp_path, _rows())).df) == 16


def test_empty_dataset_is_named(tmp_path):
    path = _write(tmp_path, _rows().iloc[:0])
    with pytest.raises(ConfigError, match=r"explicit\.parquet has no rows"):
        load_dataset(path)


@pytest.mark.parametrize("column", ["t", "episode", "drone"])
def test_nan_in_index_columns_is_named(tmp_path, column):
    """Only state/RPM/label columns were checked: NaN in t, episode or drone loaded silently."""
    df = _rows()
    df[column] = df[column].astype(float)
    df.loc[5, column] = np.nan
    with pytest.raises(ConfigError, match=rf"explicit\.parquet has NaN or inf in columns \['{column}'\]"):
        load_dataset(_write(tmp_path, df))


@pytest.mark.parametrize("kind", ["repeated", "backwards"])
def test_time_not_increasing_within_a_drone_is_named(tmp_path, kind):
    df = _rows()
    rows = df.index[(df["episode"] == 1) & (df["drone"] == 0)]
    df.loc[rows[2], "t"] = df.loc[rows[1], "t"] if kind == "repeated" else 0.0
    with pytest.raises(ConfigError, match=r"explicit\.parquet: column 't' is not strictly increasing for "
                                          r"episode 1, drone 0"):
        load_dataset(_write(tmp_path, df))


def test_text_in_a_number_column_is_named(tmp_path):
    df = _rows()
    df["vx"] = "fast"
    with pytest.raises(ConfigError, match=r"columns \['vx'\] must hold numbers"):
        load_dataset(_write(tmp_path, df))


def test_training_without_a_validation_split_names_val_fraction(tmp_path):
    """DatasetConfig(val_fraction=0) of 2 episodes has no validation episode; training said only
    'too little data to train: 8 train and 0 validation rows'."""
    ds = load_dataset(_write(tmp_path, _rows(n_episodes=2), val_fraction=0.0))
    assert ds.meta["split"]["val"] == []
    with pytest.raises(ConfigError, match=r"split 'val' \(0 rows, 0 episode\(s\)\).*val_fraction=0\.0.*"
                                          r"regenerate it with val_fraction > 0 and n_episodes ≥ 3"):
        train_model("mlp-residual", ds, progress=False)


# -- the Gymnasium env ---------------------------------------------------------------------------


def test_env_rejects_unknown_physics_with_the_list():
    with pytest.raises(ConfigError, match=r"physics='bullet' is unknown; allowed: " + repr(PHYSICS_NAMES).replace(
            "(", r"\(").replace(")", r"\)")):
        HoverEnv("bullet")


def test_analytical_effects_as_a_string_is_refused_with_the_allowed_names():
    from quadmppi.models import AnalyticalModel

    with pytest.raises(ConfigError, match=r"effects='drag' must be a tuple or list"):
        AnalyticalModel(effects="drag")
