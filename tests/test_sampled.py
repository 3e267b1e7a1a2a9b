"""Trajectories given by samples (quadmppi.tasks.sampled): the held stream's steps and the smoothing spline's filter."""

from __future__ import annotations

import numpy as np
import pytest

from quadmppi.core.errors import ConfigError
from quadmppi.tasks.sampled import SetpointStream, SmoothedStream

H = 0.01
"""NanoBench's setpoint logging interval (s)."""


def _line_with_jump(jump: float = 0.6) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, 4.0, H)
    p = np.stack([0.5 * t, 0 * t, 1.0 + 0 * t], axis=1)  # 0.5 m/s along x
    p[t >= 2.0, 2] -= jump  # a step down at t = 2 s
    return t, p


def test_stream_slope_is_its_velocity_and_a_step_has_none():
    t, p = _line_with_jump()
    held = SetpointStream(t, p)
    stepped = SetpointStream(t, p, max_speed=5.0)
    at_step = np.array([2.0 - H / 2])
    assert held.sample(at_step).vel[0, 2] == pytest.approx(-0.6 / H)  # the slope over the jump: 60 m/s down
    np.testing.assert_allclose(stepped.sample(at_step).vel[0], [0.0, 0.0, 0.0])  # a step: no velocity to follow
    between = np.array([0.5, 1.5, 3.0])
    np.testing.assert_allclose(stepped.sample(between).vel, held.sample(between).vel)
    np.testing.assert_allclose(stepped.sample(between).vel[:, 0], 0.5)
    np.testing.assert_array_equal(stepped.sample(t).pos, held.sample(t).pos)  # positions are the logged ones


@pytest.mark.parametrize("f_over_fc", [0.25, 1.0, 2.0])
def test_smoothing_is_the_low_pass_of_its_formula(f_over_fc):
    fc = 2.0
    t = np.arange(0.0, 20.0, H)
    f = f_over_fc * fc
    p = np.stack([np.sin(2 * np.pi * f * t), 0 * t, 1.0 + 0 * t], axis=1)
    s = SmoothedStream(t, p, cutoff_hz=fc)
    mid = (t > 5) & (t < 15)  # away from the ends
    gain = np.std(s.sample(t[mid]).pos[:, 0]) / np.std(p[mid, 0])
    assert gain == pytest.approx(1 / (1 + f_over_fc ** 4), rel=0.03, abs=0.01)


def test_smoothed_derivatives_are_the_curve_s():
    t = np.arange(0.0, 10.0, H)
    w = 1.2  # rad/s: well below the cutoff
    p = np.stack([np.sin(w * t), np.cos(w * t), 1.0 + 0.2 * t], axis=1)
    s = SmoothedStream(t, p)
    g = np.linspace(2.0, 8.0, 50)
    out = s.sample(g)
    np.testing.assert_allclose(out.pos[:, 0], np.sin(w * g), atol=1e-3)
    np.testing.assert_allclose(out.vel[:, 0], w * np.cos(w * g), atol=5e-3)
    np.testing.assert_allclose(out.vel[:, 2], 0.2, atol=1e-3)
    np.testing.assert_allclose(out.acc[:, 1], -w ** 2 * np.cos(w * g), atol=2e-2)
    np.testing.assert_allclose(out.jerk[:, 0], -w ** 3 * np.cos(w * g), atol=0.1)
    after = s.sample(np.array([-1.0, 20.0]))
    np.testing.assert_allclose(after.pos, p[[0, -1]], atol=2e-2)  # the ends hold (a natural spline: f'' = 0 there)
    np.testing.assert_array_equal(after.vel, 0.0)


def test_smoothed_stream_keeps_a_step_as_a_step():
    t, p = _line_with_jump()
    s = SmoothedStream(t, p, max_speed=5.0)
    before, after = s.sample(np.array([2.0 - 2 * H])), s.sample(np.array([2.0 + H]))
    assert before.pos[0, 2] - after.pos[0, 2] == pytest.approx(0.6, abs=1e-3)  # the full jump, at once
    np.testing.assert_allclose(s.sample(np.array([1.0, 3.0])).vel[:, 0], 0.5, atol=1e-3)
    smeared = SmoothedStream(t, p)  # without the step: one curve through it, which starts down ahead of time
    assert smeared.sample(np.array([2.0 - 0.1])).pos[0, 2] < 1.0 - 0.05


def test_a_short_piece_between_steps_is_held():
    t = np.arange(0.0, 2.0, H)
    p = np.zeros((t.size, 3))
    p[100:103] = 1.0  # three samples at 1 m, then back: two steps around a piece too short to smooth
    s = SmoothedStream(t, p, max_speed=5.0)
    np.testing.assert_allclose(s.sample(t[100:103]).pos, 1.0)
    np.testing.assert_array_equal(s.sample(t[100:103]).vel, 0.0)


@pytest.mark.parametrize(("make", "match"), [
    (lambda t, p: SetpointStream(t, p, max_speed=0.0), "max_speed"),
    (lambda t, p: SmoothedStream(t, p, max_speed=-1.0), "max_speed"),
    (lambda t, p: SmoothedStream(t, p, cutoff_hz=0.0), "cutoff_hz"),
    (lambda t, p: SmoothedStream(t[::-1], p), "increasing"),
    (lambda t, p: SmoothedStream(t, p[:, :2]), "positions"),
])
def test_bad_settings_are_named(make, match):
    t, p = _line_with_jump()
    with pytest.raises(ConfigError, match=match):
        make(t, p)
