"""Trajectories and differential flatness (quadmppi.tasks.trajectories)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import cf2x
from quadmppi.tasks.trajectories import (
    GRAVITY,
    Figure8,
    Hover,
    Line,
    MinSnap,
    Trajectory,
    TrajectorySample,
    flat_attitude,
    flat_body_rates,
    flat_rotation,
    reference,
)

WAYPOINTS = [[0.0, 0.0, 1.0], [1.0, 0.5, 1.2], [1.5, 1.5, 1.0], [0.5, 2.0, 0.8], [0.0, 1.0, 1.0]]
TIMES = [1.0, 1.3, 0.8, 1.5]
BUILTINS = {
    "hover": Hover((0.1, -0.2, 1.0), duration=3.0, yaw=0.4),
    "line": Line((0, 0, 1), (2, -1, 1.5), speed=0.8),
    "figure8-xy": Figure8((0, 0, 1), scale=1.0, speed=1.0, laps=2, ramp=1.5),
    "figure8-yz": Figure8((0.5, 0, 1.5), scale=0.6, speed=0.7, plane="yz", laps=1.5, ramp=1.0),
    "minsnap": MinSnap(WAYPOINTS, times=TIMES),
}


def vee_rates(traj: Trajectory, t: np.ndarray, h: float = 1e-5) -> np.ndarray:
    """Body rates vee(Rᵀ Ṙ) (M, 3) from central differences of the flat rotation."""
    rot = [flat_rotation(s.acc, s.yaw) for s in (traj.sample(t - h), traj.sample(t), traj.sample(t + h))]
    omega = rot[1].swapaxes(-1, -2) @ (rot[2] - rot[0]) / (2 * h)
    return np.stack([omega[:, 2, 1], omega[:, 0, 2], omega[:, 1, 0]], axis=-1)


@pytest.mark.parametrize("name", BUILTINS)
def test_derivatives_match_finite_differences(name):
    traj = BUILTINS[name]
    assert isinstance(traj, Trajectory)
    rng = np.random.default_rng(0)
    t, h = np.concatenate([rng.uniform(0, traj.duration, 200), [0.3, traj.duration - 0.3]]), 1e-5
    lo, mid, hi = traj.sample(t - h), traj.sample(t), traj.sample(t + h)
    for f, df in (("pos", "vel"), ("vel", "acc"), ("acc", "jerk"), ("yaw", "yaw_rate")):
        fd = (getattr(hi, f) - getattr(lo, f)) / (2 * h)
        exact = getattr(mid, df)
        np.testing.assert_allclose(exact, fd, rtol=1e-4, atol=1e-4 * (1 + np.abs(exact).max()), err_msg=f"{name}.{df}")


@pytest.mark.parametrize("name", BUILTINS)
def test_sample_shapes_and_holds_outside_duration(name):
    traj = BUILTINS[name]
    s = traj.sample(np.array([-1.0, 0.0, traj.duration, traj.duration + 2.0]))
    assert isinstance(s, TrajectorySample)
    assert s.pos.shape == s.vel.shape == s.acc.shape == s.jerk.shape == (4, 3) and s.yaw.shape == (4,)
    np.testing.assert_allclose(s.pos[0], s.pos[1], atol=1e-12)
    np.testing.assert_allclose(s.pos[3], s.pos[2], atol=1e-12)
    for x in (s.vel, s.acc, s.jerk):
        np.testing.assert_allclose(x, 0.0, atol=1e-9)


def test_line_rest_to_rest_mean_and_peak_speed():
    line = Line((0.5, 0, 1), (2.5, 1, 0.5), speed=0.7, hold=2.0)
    length = math.dist(line.start, line.goal)
    assert line.travel_time == pytest.approx(length / 0.7) and line.duration == pytest.approx(line.travel_time + 2)
    ends = line.sample([0.0, line.travel_time, line.duration])
    np.testing.assert_allclose(ends.pos, [line.start, line.goal, line.goal], atol=1e-12)
    np.testing.assert_allclose(np.stack([ends.vel, ends.acc, ends.jerk]), 0.0, atol=1e-12)
    t = np.linspace(0, line.travel_time, 20001)
    speed = np.linalg.norm(line.sample(t).vel, axis=1)
    assert np.trapezoid(speed, t) / line.travel_time == pytest.approx(0.7, rel=1e-6)
    assert speed.max() == pytest.approx(35 / 16 * 0.7, rel=1e-6)
    rel, unit = line.sample(t).pos - line.start, np.subtract(line.goal, line.start) / length
    along = rel @ unit  # on the segment, monotone
    np.testing.assert_allclose(rel - np.outer(along, unit), 0.0, atol=1e-12)
    assert np.all(np.diff(along) >= -1e-12)


def test_figure8_starts_at_rest_cruises_at_speed_and_is_smooth():
    f8 = Figure8((1, 2, 1.5), scale=1.2, speed=1.1, laps=3, ramp=2.0)
    ends = f8.sample([0.0, f8.duration])
    np.testing.assert_allclose(ends.pos, [f8.center, f8.center], atol=1e-9)
    np.testing.assert_allclose(np.stack([ends.vel, ends.acc, ends.jerk]), 0.0, atol=1e-12)
    t = np.linspace(f8.ramp, f8.ramp + f8.lap_period, 20001)  # one lap in cruise
    s = f8.sample(t)
    assert np.linalg.norm(s.vel, axis=1).mean() == pytest.approx(1.1, rel=0.02)
    path = np.linalg.norm(np.diff(s.pos, axis=0), axis=1).sum()  # from positions alone
    assert path / f8.lap_period == pytest.approx(1.1, rel=0.02)
    t = np.arange(-0.5, f8.duration + 0.5, 1e-4)
    s = f8.sample(t)
    for x, bound in ((s.vel, 1e-2), (s.acc, 1e-2), (s.jerk, 1e-2)):
        assert np.linalg.norm(np.diff(x, axis=0), axis=1).max() < bound
    assert np.linalg.norm(s.vel, axis=1)[t < 0.01].max() < 1e-3  # speeds up from rest, no jump


@pytest.mark.parametrize(("plane", "flat_axis"), [("xy", 2), ("xz", 1), ("yz", 0)])
def test_figure8_lies_in_its_plane(plane, flat_axis):
    f8 = Figure8((0.3, -0.4, 2.0), scale=0.8, speed=1.0, plane=plane)
    s = f8.sample(np.linspace(0, f8.duration, 2001))
    np.testing.assert_allclose(s.pos[:, flat_axis], f8.center[flat_axis], atol=1e-12)
    np.testing.assert_allclose(np.stack([s.vel, s.acc, s.jerk])[..., flat_axis], 0.0, atol=1e-12)
    first, second = (a for a in range(3) if a != flat_axis)
    assert np.ptp(s.pos[:, first]) == pytest.approx(1.6, rel=1e-3)  # ±scale
    assert np.ptp(s.pos[:, second]) == pytest.approx(0.8, rel=1e-3)  # ±scale/2


def test_minsnap_interpolates_and_is_continuous_to_sixth_derivative():
    ms = MinSnap(WAYPOINTS, times=TIMES)
    np.testing.assert_allclose(ms.knots, np.concatenate([[0], np.cumsum(TIMES)]))
    np.testing.assert_allclose(ms.sample(ms.knots).pos, WAYPOINTS, atol=1e-10)
    inner, eps = ms.knots[1:-1], 1e-9
    for order in range(7):
        before, after = ms.derivative(inner - eps, order), ms.derivative(inner + eps, order)
        scale = 1 + np.abs(ms.derivative(np.linspace(0, ms.duration, 500), order)).max()
        np.testing.assert_allclose(before, after, atol=1e-6 * scale, err_msg=f"derivative {order}")
    # the 7th derivative is free to jump (a C⁷ spline would be a single polynomial)
    assert np.abs(ms.derivative(inner - eps, 7) - ms.derivative(inner + eps, 7)).max() > 1e-3
    for order in (1, 2, 3):
        np.testing.assert_allclose(ms.derivative([0.0, ms.duration], order), 0.0, atol=1e-9)


def test_minsnap_is_snap_optimal():
    """∫ snap·snap_δ dt = 0 for every admissible δ (zero at waypoints, C³, rest at ends)."""
    ms = MinSnap(WAYPOINTS, times=TIMES)
    k, nodes, weights = ms.knots, *np.polynomial.legendre.leggauss(8)
    t = np.concatenate([(a + b) / 2 + (b - a) / 2 * nodes for a, b in zip(k[:-1], k[1:], strict=True)])
    w = np.concatenate([(b - a) / 2 * weights for a, b in zip(k[:-1], k[1:], strict=True)])
    snap = ms.derivative(t, 4)
    P = np.polynomial.Polynomial
    for j in range(1, len(k) - 1):
        support = (t > k[j - 1]) & (t < k[j + 1])
        for m in (1, 2, 3):  # moves the knot's velocity, acceleration or jerk
            delta = P.fromroots([k[j]] * m + [k[j - 1]] * 4 + [k[j + 1]] * 4)
            snap_delta = np.where(support, delta.deriv(4)(t), 0.0)
            inner = (w * snap_delta) @ snap  # one per axis
            np.testing.assert_allclose(inner, 0.0, atol=1e-9 * np.sqrt((w @ snap**2).max() * (w @ snap_delta**2)))
    # a feasible but non-optimal interpolant (the knots' jerk moved) has more snap
    delta = P.fromroots([k[2]] * 3 + [k[1]] * 4 + [k[3]] * 4)
    worse = snap[:, 0] + 1e-3 * np.where((t > k[1]) & (t < k[3]), delta.deriv(4)(t), 0.0)
    assert w @ worse**2 > w @ snap[:, 0] ** 2


def test_minsnap_two_points_is_the_rest_to_rest_line_and_default_times():
    ms, line = MinSnap([[0, 0, 1], [2, 1, 2]], speed=0.5), Line((0, 0, 1), (2, 1, 2), speed=0.5, hold=0.0)
    assert ms.duration == pytest.approx(line.duration)
    t = np.linspace(-0.5, ms.duration + 0.5, 301)
    for f in ("pos", "vel", "acc", "jerk"):
        np.testing.assert_allclose(getattr(ms.sample(t), f), getattr(line.sample(t), f), atol=1e-9)
    auto = MinSnap(WAYPOINTS, speed=2.0)
    np.testing.assert_allclose(np.diff(auto.knots), np.linalg.norm(np.diff(WAYPOINTS, axis=0), axis=1) / 2.0)


def test_gravity_default_is_the_crazyflie_value():
    assert GRAVITY == cf2x().gravity


def test_flat_attitude_of_hover_is_level_with_its_yaw():
    yaw = np.array([0.0, 0.7, -2.0, 3.1, -3.1])
    quat, rpy = flat_attitude(np.zeros((5, 3)), yaw)
    np.testing.assert_allclose(rpy, np.stack([0 * yaw, 0 * yaw, yaw], axis=1), atol=1e-12)
    ref = rotations.rpy_to_quat(rpy)
    np.testing.assert_allclose(np.abs(np.sum(quat * ref, axis=1)), 1.0, atol=1e-12)


def test_flat_attitude_tilts_thrust_along_acceleration():
    _, rpy = flat_attitude(np.array([[2.0, 0, 0]]), np.array([0.0]))
    assert rpy[0, 1] > 0 and abs(rpy[0, 0]) < 1e-12  # +x acceleration: nose down, positive pitch
    assert rpy[0, 1] == pytest.approx(math.atan2(2.0, GRAVITY))
    rng = np.random.default_rng(1)
    acc, yaw = rng.normal(0, 3, (100, 3)), rng.uniform(-np.pi, np.pi, 100)
    quat, rpy = flat_attitude(acc, yaw)
    R = rotations.quat_to_matrix(quat)
    np.testing.assert_allclose(R, flat_rotation(acc, yaw), atol=1e-12)
    np.testing.assert_allclose(R.swapaxes(1, 2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    thrust = acc + [0, 0, GRAVITY]
    np.testing.assert_allclose(R[:, :, 2], thrust / np.linalg.norm(thrust, axis=1, keepdims=True), atol=1e-12)
    np.testing.assert_allclose(rpy[:, 2], yaw, atol=1e-12)  # heading = trajectory yaw in R = Rz·Ry·Rx
    with pytest.raises(ConfigError, match="acc"):
        flat_attitude(np.array([[0, 0, -GRAVITY]]), np.array([0.0]))


@dataclass(frozen=True)
class Wobble:
    """A test trajectory outside the built-ins, with turning yaw (exercises the protocol and ψ̇)."""

    duration: float = 6.0

    def sample(self, t) -> TrajectorySample:
        t = np.asarray(t, dtype=float)
        w = np.array([1.0, 1.7, 2.3])
        amp = np.array([0.8, 0.6, 0.3])
        pos = amp * np.sin(np.outer(t, w))
        d = [amp * w**n * np.sin(np.outer(t, w) + n * np.pi / 2) for n in range(1, 4)]
        return TrajectorySample(pos, *d, 0.4 * t + 0.5 * np.sin(t), 0.4 + 0.5 * np.cos(t))


@pytest.mark.parametrize(
    "traj", [BUILTINS["figure8-xy"], BUILTINS["figure8-yz"], Wobble()], ids=["figure8-xy", "figure8-yz", "wobble"]
)
def test_flat_body_rates_match_finite_differences_of_attitude(traj):
    t = np.linspace(0.05, traj.duration - 0.05, 300)
    s = traj.sample(t)
    rates = flat_body_rates(s.acc, s.jerk, s.yaw, s.yaw_rate)
    np.testing.assert_allclose(rates, vee_rates(traj, t), atol=1e-6 * (1 + np.abs(rates).max()))
    assert np.abs(rates).max() > 0.1


def test_reference_stacks_the_papers_12_vector():
    traj, t = Wobble(), np.linspace(0, 5, 50)
    assert isinstance(traj, Trajectory)
    ref, s = reference(traj, t), traj.sample(t)
    assert ref.shape == (50, 12)
    np.testing.assert_allclose(ref[:, 0:3], s.pos)
    np.testing.assert_allclose(ref[:, 3:6], flat_attitude(s.acc, s.yaw)[1])
    np.testing.assert_allclose(ref[:, 6:9], s.vel)
    np.testing.assert_allclose(ref[:, 9:12], flat_body_rates(s.acc, s.jerk, s.yaw, s.yaw_rate))
    np.testing.assert_allclose(ref[:, 5], rotations.wrap_angle(s.yaw), atol=1e-12)


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: Line((0, 0, 1), (1, 0, 1), speed=0.0), "speed"),
        (lambda: Line((0, 0, 1), (1, 0, 1), speed=-1.0), "speed"),
        (lambda: Line((np.nan, 0, 1), (1, 0, 1), speed=1.0), "start"),
        (lambda: Line((0, 0, 1), (1, 0), speed=1.0), "goal"),
        (lambda: Line((0, 0, 1), (1, 0, 1), speed=1.0, hold=-1.0), "hold"),
        (lambda: Figure8((0, 0, 1), 1.0, 1.0, plane="xx"), "plane"),
        (lambda: Figure8((0, 0, 1), 1.0, math.inf), "speed"),
        (lambda: Figure8((0, 0, 1), 0.0, 1.0), "scale"),
        (lambda: Figure8((0, 0, 1), 1.0, 1.0, laps=0.2, ramp=5.0), "ramp"),
        (lambda: MinSnap([[0, 0, 1]]), "waypoints"),
        (lambda: MinSnap([[0, 0, 1], [0, 0, 1]]), "waypoints"),
        (lambda: MinSnap([[0, 0, 1], [1, 0, np.inf]]), "waypoints"),
        (lambda: MinSnap([[0, 0, 1], [1, 0, 1]], times=[0.0]), "times"),
        (lambda: MinSnap([[0, 0, 1], [1, 0, 1]], times=[1.0, 1.0]), "times"),
        (lambda: Hover((0, 0, 1), duration=0.0), "duration"),
        (lambda: Line((0, 0, 1), (1, 0, 1), 1.0).sample([0.0, np.nan]), "t"),
    ],
)
def test_bad_parameters_raise_config_error_naming_the_field(make, field):
    with pytest.raises(ConfigError, match=rf"^{field}\b") as info:
        make()
    assert isinstance(info.value, ValueError)
