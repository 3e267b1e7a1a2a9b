"""The physics and model registries: one entry per name, read by the simulator, data, evaluation and Make."""

import subprocess
from pathlib import Path

import pytest

from quadmppi.core.errors import ConfigError
from quadmppi.data.dataset import DatasetConfig
from quadmppi.evaluation.runner import table_setups
from quadmppi.models import LEARNED_NAMES, MODEL_NAMES, models_for
from quadmppi.models.registry import physical_model
from quadmppi.sim import PHYSICS, PHYSICS_NAMES, STAGED_PHYSICS_NAMES, ExplicitSim, Physics, get_physics, make_sim
from quadmppi.sim import physics as physics_mod

ROOT = Path(__file__).resolve().parents[1]


def test_makefile_reads_the_same_names_as_the_registries():
    out = subprocess.run(["make", "--no-print-directory", "names"], cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert out[0].split(":")[1].split() == list(PHYSICS_NAMES)
    assert out[1].split(":")[1].split() == list(LEARNED_NAMES)
    staged = subprocess.run(["make", "--no-print-directory", "names", "STAGED=1"], cwd=ROOT, capture_output=True,
                            text=True, check=True).stdout.splitlines()  # the staged worlds join every stage
    assert staged[0].split(":")[1].split() == list(PHYSICS_NAMES + STAGED_PHYSICS_NAMES)


def test_make_names_and_make_test_leave_the_build_alone(tmp_path):
    """Goals that build no stage write no stage parameters: `make names STAGED=1` (which changes notebook 03's
    physics list) must not make the next `make report` rerun notebook 03."""
    for goal in (["names", "STAGED=1"], ["names"], ["-n", "lint"]):
        subprocess.run(["make", "--no-print-directory", *goal, f"ART={tmp_path}"], cwd=ROOT, capture_output=True,
                       text=True, check=True)
    assert not (tmp_path / "build").exists()
    subprocess.run(["make", "--no-print-directory", "-n", "report", f"ART={tmp_path}"], cwd=ROOT, capture_output=True,
                   text=True, check=True)
    assert (tmp_path / "build" / "03.params").exists()  # a goal that builds stages does write them


def test_each_world_trains_its_recipe():
    """mlp-paper is the paper's everywhere; the residual gets a history where the drone has realistic effects."""
    from dataclasses import replace

    from quadmppi.learning.training import FAMILY_RESIDUAL, REALISTIC_RESIDUAL, TrainConfig, recipe

    for ph in PHYSICS_NAMES + STAGED_PHYSICS_NAMES:
        assert recipe("mlp-paper", ph) == (TrainConfig.default("mlp-paper"), None)
    for ph in ("explicit", "pybullet", "pybullet-aero"):
        assert recipe("mlp-residual", ph) == (TrainConfig.default("mlp-residual"), None)
    noisy = replace(TrainConfig.default("mlp-residual"), input_noise=True)
    assert recipe("mlp-residual", "realistic") == (noisy, REALISTIC_RESIDUAL)
    assert recipe("mlp-residual", "realistic-random") == (noisy, FAMILY_RESIDUAL)
    assert REALISTIC_RESIDUAL.motor_taus and not REALISTIC_RESIDUAL.estimated_base
    assert FAMILY_RESIDUAL.estimated_base and FAMILY_RESIDUAL.estimate_drone and FAMILY_RESIDUAL.history == 4
    with pytest.raises(ConfigError, match="physics='nope' is unknown"):
        recipe("mlp-residual", "nope")
    with pytest.raises(ConfigError, match="model='oracle' is not learned"):
        recipe("oracle", "explicit")


def test_unknown_names_list_the_allowed_ones():
    with pytest.raises(ConfigError, match=r"physics='nope'.*explicit.*pybullet-aero"):
        get_physics("nope")
    with pytest.raises(ConfigError, match=r"physics='nope'"):
        make_sim("nope", 1)
    with pytest.raises(ConfigError, match=r"model='nope'.*analytical.*oracle"):
        models_for("explicit", ("nope",))
    with pytest.raises(ConfigError, match="oracle"):
        physical_model("oracle", "explicit")  # explicit declares no oracle
    with pytest.raises(ConfigError, match="learned"):
        physical_model("mlp-paper", "explicit")


def test_registry_entries_carry_what_the_code_used_to_compare_strings_for():
    aero = get_physics("pybullet-aero")
    assert aero.backend == "pybullet" and set(aero.aero) == {"drag", "ground_effect"}
    assert aero.low_altitude and aero.has_oracle and aero.dataset_low_altitude_fraction == 0.5
    assert not get_physics("explicit").has_oracle and get_physics("explicit").dataset_low_altitude_fraction == 0.0
    assert physical_model("oracle", "pybullet-aero").effects == aero.oracle_effects
    assert physical_model("oracle", "pybullet-aero").name == "oracle"
    assert physical_model("analytical", "pybullet-aero").name == "analytical"
    assert models_for("explicit") == ["analytical", "mlp-paper", "mlp-residual"]
    assert models_for("pybullet-aero") == ["analytical", "mlp-paper", "mlp-residual", "oracle"]
    assert set(MODEL_NAMES) == {"analytical", "mlp-paper", "mlp-residual", "oracle"}
    assert DatasetConfig(physics="pybullet-aero", n_episodes=1, n_drones=1).low_altitude_fraction == 0.5
    assert DatasetConfig(physics="pybullet", n_episodes=1, n_drones=1).low_altitude_fraction == 0.0


def test_bad_registry_entries_are_refused():
    with pytest.raises(ConfigError, match="backend"):
        Physics("x", "mujoco")
    with pytest.raises(ConfigError, match="aero"):
        Physics("x", "pybullet", aero=("wind",))
    with pytest.raises(ConfigError, match="pybullet"):
        Physics("x", "explicit", aero=("drag",))


def test_a_new_physics_is_one_entry(monkeypatch):
    """Registering a physics makes the simulator, the dataset config and Table 1's setups accept it."""
    new = Physics("explicit-low", "explicit", low_altitude=True, oracle_effects=())
    reg = {**PHYSICS, new.name: new}
    monkeypatch.setattr(physics_mod, "PHYSICS", reg)
    monkeypatch.setattr(physics_mod, "PHYSICS_NAMES", tuple(reg))
    assert isinstance(make_sim("explicit-low", 2), ExplicitSim)
    assert DatasetConfig(physics="explicit-low", n_episodes=1, n_drones=1).low_altitude_fraction == 0.5
    setups = table_setups(["explicit-low"], ["controlled"])
    assert [s.model for s in setups] == ["none", "analytical", "mlp-paper", "mlp-residual", "oracle"]


def test_extra_effects_alone_do_not_rename_the_analytical_model():
    from quadmppi.models import AnalyticalModel, oracle

    assert AnalyticalModel(effects=("drag",)).name == "analytical"
    assert oracle().name == "oracle"
    assert physical_model("oracle", "pybullet-aero").name == "oracle"
