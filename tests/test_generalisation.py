"""The generalisation task set: disjoint from the dataset and the evaluation set, seeded, within its ranges."""

from __future__ import annotations

import numpy as np
import pytest

from quadmppi.core.errors import ConfigError
from quadmppi.data.dataset import DatasetConfig
from quadmppi.evaluation.runner import EVAL_SEED, eval_tasks, task_set_trajectories
from quadmppi.tasks.families import TASK_KINDS, sample_tasks
from quadmppi.tasks.generalisation import (
    GEN_HEIGHT_RANGE,
    GEN_SHAPES,
    GEN_SPEED_RANGE,
    GEN_SPLITS,
    MAX_ACC,
    SLOW_MAX_ACC,
    SLOW_SHAPES,
    SLOW_SPEED_RANGE,
    SLOW_SPLITS,
    GenTask,
    gen_tasks,
    slow_tasks,
)
from quadmppi.tasks.trajectories import SineCurve, ramped_phase

N = 24


@pytest.fixture(scope="module")
def halves():
    return gen_tasks(N, "tune"), gen_tasks(N, "report")


def test_disjoint_from_the_dataset_and_the_evaluation_set(halves):
    tune, report = halves
    assert not set(GEN_SHAPES) & set(TASK_KINDS)  # other shapes than lines and figure-8s
    ds_seed = DatasetConfig().seed
    assert len({*GEN_SPLITS.values(), EVAL_SEED, ds_seed}) == len(GEN_SPLITS) + 2
    assert {t.kind for t in eval_tasks(20)} | {t.kind for t in sample_tasks(20, np.random.default_rng(ds_seed))} \
        <= set(TASK_KINDS)
    key = lambda t: (t.shape, round(t.speed, 9), round(t.height, 9), round(t.heading, 9))  # noqa: E731
    assert not {key(t) for t in tune} & {key(t) for t in report}  # the two halves share no task
    assert {t.split for t in tune} == {"tune"} and {t.split for t in report} == {"report"}


def test_seeded_and_every_family_and_start_present(halves):
    assert gen_tasks(N, "tune") == halves[0]
    for half in halves:
        assert {t.shape for t in half} == set(GEN_SHAPES)
        assert {(t.shape, t.start) for t in half if t.shape != "polygon"} == \
            {(s, st) for s in GEN_SHAPES if s != "polygon" for st in ("rest", "moving")}
        assert {t.start for t in half if t.shape == "polygon"} == {"rest"}


def test_ranges_speeds_heights_and_peak_acceleration(halves):
    speeds = []
    for t in halves[0] + halves[1]:
        tr = t.trajectory()
        s = tr.sample(np.linspace(0.0, tr.duration, 1500))
        assert GEN_SPEED_RANGE[0] <= t.speed <= GEN_SPEED_RANGE[1]
        assert GEN_HEIGHT_RANGE[0] <= s.pos[0, 2] <= GEN_HEIGHT_RANGE[1]
        assert s.pos[:, 2].min() >= t.height - 1e-9 or t.shape == "helix"
        assert s.pos[:, 2].min() >= GEN_HEIGHT_RANGE[0] - 1e-9 and s.pos[:, 2].max() <= 2.5
        assert np.linalg.norm(s.acc, axis=-1).max() <= MAX_ACC * 1.01
        v0 = np.linalg.norm(s.vel[0])
        if t.start == "rest":
            assert v0 < 1e-9
        else:
            assert v0 > 0.4
        np.testing.assert_allclose(s.vel[-1], 0.0, atol=1e-9)  # every task ends at rest
        speeds.append(t.speed)
    assert max(speeds) > 2.0  # faster than anything in the data (≤ 1.5 m/s)


def test_sine_curve_derivatives_are_consistent():
    c = SineCurve((0.2, -0.1, 1.0), ((0.0, 0.0, -0.1), (1.0, 0.0, 0.0), (0.0, 0.5, 0.0)), (1.0, 2.0, 3.0),
                  ((0.0, 0.0, np.pi / 2), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), speed=1.3, ramp_in=False, heading=0.7)
    t, h = np.array([0.3, 1.7, c.duration - 0.4]), 1e-5
    for a, b in (("pos", "vel"), ("vel", "acc"), ("acc", "jerk")):
        d = (getattr(c.sample(t + h), a) - getattr(c.sample(t - h), a)) / (2 * h)
        np.testing.assert_allclose(d, getattr(c.sample(t), b), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(c.sample(np.zeros(1)).pos[0], (0.2, -0.1, 1.0), atol=1e-12)


def test_circle_mean_speed_and_immediate_start():
    c = SineCurve((0.0, 0.0, 1.0), ((1.0, 1.0, 0.0),), (1.0,), ((np.pi / 2, 0.0, 0.0),), speed=1.5, ramp_in=False)
    s = c.sample(np.array([0.0, 0.5 * c.duration]))
    np.testing.assert_allclose(np.linalg.norm(s.vel, axis=-1), 1.5, rtol=1e-9)
    np.testing.assert_allclose(c.rate, 1.5, rtol=1e-9)  # radius 1 m: ω = v / r
    phi, rate, _, _ = ramped_phase(np.array([-0.1, 0.0, 0.1]), 2.0, 1.0, 5.0, ramp_in=False)
    np.testing.assert_allclose(phi, [0.0, 0.0, 0.2])
    np.testing.assert_allclose(rate, [0.0, 2.0, 2.0])


def test_task_set_columns_and_bad_names():
    trajs, cols = task_set_trajectories("gen-report", 8, 0, "explicit")
    assert len(trajs) == 8 and cols["task"][:4] == list(GEN_SHAPES) and "start" in cols
    with pytest.raises(ConfigError, match="task_set='gen' unknown"):
        task_set_trajectories("gen", 8, 0, "explicit")
    with pytest.raises(ConfigError, match="split='test' unknown"):
        gen_tasks(4, "test")
    with pytest.raises(ConfigError, match="shape='line' unknown"):
        GenTask("line", "rest", 1.0, 1.0, 1.0, 0.0, 0.0, "tune")


def test_the_slow_family_is_slow_smooth_from_rest_and_its_own_draw():
    tune, report = slow_tasks(N, "tune"), slow_tasks(N, "report")
    assert slow_tasks(N, "tune") == tune
    assert not set(SLOW_SPLITS.values()) & set(GEN_SPLITS.values())
    key = lambda t: (t.shape, round(t.speed, 9), round(t.height, 9))  # noqa: E731
    assert not {key(t) for t in tune} & {key(t) for t in report}
    assert not {key(t) for t in tune + report} & {key(t) for t in gen_tasks(N, "tune") + gen_tasks(N, "report")}
    for t in tune + report:
        tr = t.trajectory()
        s = tr.sample(np.linspace(0.0, tr.duration, 1500))
        assert SLOW_SPEED_RANGE[0] <= t.speed <= SLOW_SPEED_RANGE[1] and t.start == "rest"
        assert np.linalg.norm(s.vel[0]) < 1e-9 and np.linalg.norm(s.vel[-1]) < 1e-9  # from rest, to rest
        assert np.linalg.norm(s.acc, axis=-1).max() <= SLOW_MAX_ACC * 1.01 < MAX_ACC  # smooth: a tilt of ≈ 17°
        assert tr.duration <= 7.5  # a cruise of at most 6 s between two 1 s ramps
    assert [t.shape for t in tune[:3]] == list(SLOW_SHAPES) and set(SLOW_SHAPES) < set(GEN_SHAPES)
    trajs, cols = task_set_trajectories("slow-report", 3, 0, "explicit")
    assert len(trajs) == 3 and cols["start"] == ["rest"] * 3 and cols["task"] == list(SLOW_SHAPES)
    with pytest.raises(ConfigError, match="split='gen' unknown"):
        slow_tasks(2, "gen")
