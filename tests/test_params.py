import copy
import math
from dataclasses import replace

import pytest

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import URDF_PATH, load_params


def test_facts_and_derived_constants(params):
    assert params.mass == 0.027
    assert params.inertia == (1.4e-5, 1.4e-5, 2.17e-5)
    assert params.kf == 3.16e-10 and params.km == 7.94e-12
    # Hand-computed: sqrt(0.027*9.8/(4*3.16e-10)) and sqrt(2.25*...)
    assert params.hover_rpm == pytest.approx(14468.43, abs=0.05)
    assert params.max_rpm == pytest.approx(21702.64, abs=0.05)
    assert params.max_thrust == pytest.approx(2.25 * 0.027 * 9.8, rel=1e-12)
    assert params.gnd_eff_h_clip == pytest.approx(0.0378, abs=1e-4)


def test_motor_positions_follow_official_order(params):
    a = 0.0397 / math.sqrt(2)
    expected = [(a, -a), (-a, -a), (-a, a), (a, a)]
    for row, (x, y) in zip(params.motor_positions, expected, strict=True):
        assert row[0] == pytest.approx(x, abs=1e-6) and row[1] == pytest.approx(y, abs=1e-6)


def test_params_compare_field_by_field(params):
    twin = copy.deepcopy(params)  # other array objects, the same values
    assert twin == params and not (twin != params) and params != 1
    assert replace(params, mass=0.03) != params
    moved = params.motor_positions.copy()
    moved[0, 0] += 1e-3
    assert replace(params, motor_positions=moved) != params


def test_missing_property_is_named(tmp_path):
    text = URDF_PATH.read_text().replace('kf="3.16e-10" ', "")
    bad = tmp_path / "bad.urdf"
    bad.write_text(text)
    with pytest.raises(ConfigError, match="'kf'"):
        load_params(bad)


def test_missing_prop_joint_is_named(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text(URDF_PATH.read_text().replace('name="prop2_joint"', 'name="x"'))
    with pytest.raises(ConfigError, match="prop2_joint"):
        load_params(bad)


def test_nonpositive_mass_rejected(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text(URDF_PATH.read_text().replace('<mass value="0.027"/>', '<mass value="-1"/>'))
    with pytest.raises(ConfigError, match="mass"):
        load_params(bad)
