import copy
import math
import re
from dataclasses import replace

import numpy as np
import pytest

from quadmppi.core.errors import ConfigError
from quadmppi.core.params import (
    CF_PWM_TO_RPM_OFFSET,
    CF_PWM_TO_RPM_SLOPE,
    PWM_FULL,
    URDF_PATH,
    QuadParams,
    load_params,
)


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


# -- SI coefficients, the maximum motor speed, the motor map ---------------------------------------


def test_si_coefficients_are_the_rpm_ones_converted(params):
    # hand value: 1 RPM = 2π/60 rad/s, so kf per (rad/s)² = 3.16e-10 · (60 / 2π)² = 2.8815e-8 N/(rad/s)²
    assert params.kf_si == pytest.approx(2.88155e-8, rel=1e-5)
    assert params.km_si == pytest.approx(7.94e-12 * (60 / (2 * math.pi)) ** 2, rel=1e-12)
    assert params.max_speed == pytest.approx(21702.64 * 2 * math.pi / 60, rel=1e-6)


def test_from_si_rebuilds_the_cf2x(params):
    si = QuadParams.from_si(params.mass, params.inertia, params.kf_si, params.km_si, params.max_speed, params.arm,
                            pwm_to_rpm=params.pwm_to_rpm)
    for name in ("mass", "kf", "km", "thrust2weight", "arm", "gravity", "drag_xy"):
        assert getattr(si, name) == pytest.approx(getattr(params, name), rel=1e-12), name
    assert si.hover_rpm == pytest.approx(params.hover_rpm, rel=1e-12)
    assert si.motor_positions[:, :2] == pytest.approx(params.motor_positions[:, :2], abs=1e-6)
    assert si.yaw_signs == params.yaw_signs


def test_from_si_takes_another_drone(params):
    # a 35 g drone, kf 3e-8 N/(rad/s)², top speed 2500 rad/s: thrust2weight = 4·3e-8·2500² / (0.035·9.8)
    drone = QuadParams.from_si(0.035, (2e-5, 2e-5, 3e-5), 3e-8, 8e-10, 2500.0, 0.046, yaw_signs=(1, -1, 1, -1))
    assert drone.thrust2weight == pytest.approx(4 * 3e-8 * 2500**2 / (0.035 * 9.8), rel=1e-12)
    assert drone.max_rpm == pytest.approx(2500 * 60 / (2 * math.pi), rel=1e-12)
    assert drone.kf_si == pytest.approx(3e-8, rel=1e-12)
    assert np.hypot(*drone.motor_positions[:, :2].T) == pytest.approx(np.full(4, 0.046), rel=1e-12)
    # the default motor map is the Crazyflie's, scaled so that full PWM is the top speed
    a, b = drone.pwm_to_rpm
    assert a * PWM_FULL + b == pytest.approx(drone.max_rpm, rel=1e-12)


@pytest.mark.parametrize(("kw", "named"), [
    ({"max_speed": 100.0}, "max_speed=100.0 rad/s must exceed the hover speed"),
    ({"kf": -1.0}, "kf=-1.0"),
    ({"arm": float("nan")}, "arm=nan"),
    ({"thrust2weight": 2.0}, "derived field"),
    ({"colour": "red"}, "unknown"),
    ({"yaw_signs": (1, 1, 1, -1)}, "yaw_signs"),
    ({"pwm_to_rpm": (0.0, 10.0)}, "pwm_to_rpm"),
])
def test_from_si_names_a_bad_value(params, kw, named):
    args = {"mass": 0.027, "inertia": (1.4e-5, 1.4e-5, 2.17e-5), "kf": 2.9e-8, "km": 7e-10, "max_speed": 2270.0,
            "arm": 0.04}
    with pytest.raises(ConfigError, match=re.escape(named)):
        QuadParams.from_si(**{**args, **kw})


def test_the_pid_commands_through_its_drones_motor_map(params):
    from quadmppi.control.pid import PIDController
    from quadmppi.core.state import DroneState

    fast = QuadParams.from_si(params.mass, params.inertia, params.kf_si, params.km_si, 1.5 * params.max_speed,
                              params.arm)
    far_below = DroneState.hover(np.array([[0.0, 0.0, 0.5]]))
    for p, top in ((params, CF_PWM_TO_RPM_SLOPE * PWM_FULL + CF_PWM_TO_RPM_OFFSET), (fast, fast.max_rpm)):
        rpm = PIDController(1, p).compute(far_below, [0.0, 0.0, 50.0])  # 49.5 m below its target: full thrust
        assert rpm == pytest.approx(np.full((1, 4), top), rel=1e-9)
    assert fast.max_rpm > CF_PWM_TO_RPM_SLOPE * PWM_FULL + CF_PWM_TO_RPM_OFFSET  # beyond the Crazyflie's ceiling


def test_the_lowest_motor_speed_is_a_parameter_every_controller_respects(params):
    from quadmppi.control.pid import PIDController
    from quadmppi.control.quad import quad_mppi
    from quadmppi.core.state import DroneState
    from quadmppi.models.analytical import AnalyticalModel
    from quadmppi.sim import ExplicitSim

    idle = QuadParams.from_si(params.mass, params.inertia, params.kf_si, params.km_si, params.max_speed, params.arm,
                              min_speed=1100.0)  # 10 504 RPM, above the PID's PWM floor (9456 RPM)
    assert idle.min_rpm == pytest.approx(1100.0 * 60 / (2 * math.pi), rel=1e-12) and params.min_rpm == 0.0
    far_above = DroneState.hover(np.array([[0.0, 0.0, 50.0]]))
    assert PIDController(1, idle).compute(far_above, [0.0, 0.0, 0.5]) == pytest.approx(np.full((1, 4), idle.min_rpm))
    assert ExplicitSim(1, params=idle).check_rpm(np.zeros((1, 4))) == pytest.approx(np.full((1, 4), idle.min_rpm))
    mppi = quad_mppi(AnalyticalModel(idle), params=idle)
    assert float(mppi.u_min.min()) == pytest.approx(idle.min_rpm, rel=1e-6)
    with pytest.raises(ConfigError, match="min_rpm"):
        replace(params, min_rpm=params.hover_rpm)
