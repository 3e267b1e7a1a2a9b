import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from quadmppi.core import rotations as r


@pytest.fixture(scope="module")
def quats():
    return Rotation.random(500, random_state=3).as_quat()  # scipy uses (x, y, z, w) too


@pytest.mark.parametrize("lib", ["numpy", "torch"])
def test_conversions_match_scipy(quats, lib):
    q = quats if lib == "numpy" else torch.tensor(quats)
    rot = Rotation.from_quat(quats)
    as_np = (lambda a: a) if lib == "numpy" else (lambda a: a.numpy())
    np.testing.assert_allclose(as_np(r.quat_to_matrix(q)), rot.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(as_np(r.quat_to_rpy(q)), rot.as_euler("xyz"), atol=1e-10)
    rpy = rot.as_euler("xyz")
    rpy = rpy if lib == "numpy" else torch.tensor(rpy)
    np.testing.assert_allclose(as_np(r.rpy_to_matrix(rpy)), rot.as_matrix(), atol=1e-12)
    back = r.quat_to_matrix(r.matrix_to_quat(r.quat_to_matrix(q)))
    np.testing.assert_allclose(as_np(back), rot.as_matrix(), atol=1e-12)


def test_batched_shapes():
    q = np.tile([0, 0, 0, 1.0], (2, 5, 1))
    assert r.quat_to_matrix(q).shape == (2, 5, 3, 3)
    assert r.quat_to_rpy(q).shape == (2, 5, 3)
    assert r.integrate_body_rates(q, np.ones((2, 5, 3)), 0.01).shape == (2, 5, 4)


def test_body_rate_integration_is_exact_for_constant_rates(quats):
    w = np.random.default_rng(0).normal(size=(500, 3))
    dt = 0.37
    expected = Rotation.from_quat(quats) * Rotation.from_rotvec(w * dt)  # body rates: right-multiply
    got = r.integrate_body_rates(quats, w, dt)
    np.testing.assert_allclose(r.quat_to_matrix(got), expected.as_matrix(), atol=1e-12)
    tw = r.integrate_body_rates(torch.tensor(quats), torch.tensor(w), dt)
    np.testing.assert_allclose(r.quat_to_matrix(tw).numpy(), expected.as_matrix(), atol=1e-12)


def test_small_angle_exp_map_is_accurate():
    v = np.array([[1e-9, -2e-9, 3e-9], [1e-5, 0, 0]])
    np.testing.assert_allclose(r.rotvec_to_quat(v), Rotation.from_rotvec(v).as_quat(), atol=1e-15)


def test_rotation_angle_against_hand_values():
    rz = Rotation.from_euler("z", 0.3).as_matrix()
    assert r.rotation_angle(np.eye(3), rz) == pytest.approx(0.3)
    flip = Rotation.from_euler("x", math.pi).as_matrix()
    assert r.rotation_angle(np.eye(3), flip) == pytest.approx(math.pi)
    a, b = Rotation.random(2, random_state=1)
    expected = (a.inv() * b).magnitude()
    assert r.rotation_angle(a.as_matrix(), b.as_matrix()) == pytest.approx(expected)
    t = r.rotation_angle(torch.tensor(a.as_matrix()), torch.tensor(b.as_matrix()))
    assert float(t) == pytest.approx(expected)


def test_rotate_and_inverse_roundtrip(quats):
    v = np.random.default_rng(1).normal(size=(500, 3))
    np.testing.assert_allclose(r.rotate(quats, v), Rotation.from_quat(quats).apply(v), atol=1e-12)
    np.testing.assert_allclose(r.rotate_inverse(quats, r.rotate(quats, v)), v, atol=1e-12)


def test_wrap_angle():
    wrapped = r.wrap_angle(np.array([3 * math.pi / 2, -3 * math.pi / 2, 0.1]))
    np.testing.assert_allclose(wrapped, [-math.pi / 2, math.pi / 2, 0.1])
