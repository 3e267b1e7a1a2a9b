"""Tests of the closed-loop evaluation (quadmppi.evaluation.runner): metrics, PID and MPPI flights, crash
isolation, Table 1 aggregation, the evaluation task draw, the setup list and bad inputs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from quadmppi.control.mppi import MPPIConfig
from quadmppi.core import rotations
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL
from quadmppi.evaluation.runner import (
    EVAL_SEED,
    eval_tasks,
    evaluate,
    first_figure8,
    run_table,
    summarize,
    table_setups,
    tracking_metrics,
)
from quadmppi.models.analytical import AnalyticalModel
from quadmppi.tasks.families import sample_tasks
from quadmppi.tasks.trajectories import Hover, Line, Trajectory, TrajectorySample, reference

TABLE1_COLUMNS = ["physics", "model", "controller", "q_preset", "n_episodes", "pos_err_mean", "pos_err_std",
                  "rot_err_mean", "rot_err_std", "crash_rate", "ms_per_step"]
TINY_MPPI = MPPIConfig(K=32, T=5)


class SlowCircle:
    """A user-defined trajectory (not a built-in): a circle of radius r at height h, yaw 0."""

    def __init__(self, r=0.3, w=0.5, h=1.0, duration=3.0):
        self.r, self.w, self.h, self._duration = r, w, h, duration

    @property
    def duration(self) -> float:
        return self._duration

    def sample(self, t) -> TrajectorySample:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        r, w, z = self.r, self.w, np.zeros_like(t)
        c, s = np.cos(w * t), np.sin(w * t)
        pos = np.stack([r * c, r * s, self.h + z], -1)
        vel = np.stack([-r * w * s, r * w * c, z], -1)
        acc = np.stack([-r * w**2 * c, -r * w**2 * s, z], -1)
        jerk = np.stack([r * w**3 * s, -r * w**3 * c, z], -1)
        return TrajectorySample(pos, vel, acc, jerk, z, z.copy())


# -- 1. tracking_metrics --------------------------------------------------------------------------
def _ref_and_rot(S=20, E=2, seed=0):
    rng = np.random.default_rng(seed)
    ref = np.zeros((S, E, 12))
    ref[..., 0:3] = rng.normal(size=(S, E, 3))
    ref[..., 3:6] = rng.uniform(-0.5, 0.5, size=(S, E, 3))
    return ref, rotations.rpy_to_matrix(ref[..., 3:6])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_tracking_metrics_constant_offset_and_rotation():
    ref, r_d = _ref_and_rot()
    pos = ref[..., 0:3] + np.array([0.1, 0.0, 0.0])
    rot = r_d @ _rz(0.2)  # constant body-frame rotation of 0.2 rad about z
    m = tracking_metrics(pos, rot, ref)
    for key in ("pos_err", "pos_rmse", "pos_max"):
        np.testing.assert_allclose(m[key], [0.1, 0.1], rtol=1e-12, err_msg=key)
    np.testing.assert_allclose(m["rot_err"], [0.2, 0.2], rtol=1e-9)
    # about another axis (and from the world side) the angle is the same
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    r_off = rotations.quat_to_matrix(rotations.rotvec_to_quat(0.3 * axis))
    np.testing.assert_allclose(tracking_metrics(ref[..., 0:3], r_off @ r_d, ref)["rot_err"], [0.3, 0.3], rtol=1e-9)
    # perfect tracking: all zero
    zero = tracking_metrics(ref[..., 0:3], r_d, ref)
    for key, v in zero.items():
        np.testing.assert_allclose(v, 0.0, atol=1e-7, err_msg=key)


def test_tracking_metrics_mask_keeps_only_selected_samples():
    S = 10
    ref, r_d = _ref_and_rot(S=S, E=2)
    off = np.zeros((S, 2, 3))
    off[: S // 2, 0, 0] = [0.1, 0.2, 0.1, 0.2, 0.1]  # episode 0 kept half: errors 0.1 / 0.2
    off[S // 2:, 0, 0] = 5.0  # masked out: must not count at all
    off[:, 1, 1] = 0.3  # episode 1 keeps everything
    rot = r_d.copy()
    rot[S // 2:, 0] = r_d[S // 2:, 0] @ _rz(1.0)  # masked-out rotation error
    mask = np.ones((S, 2), bool)
    mask[S // 2:, 0] = False
    m = tracking_metrics(ref[..., 0:3] + off, rot, ref, mask)
    np.testing.assert_allclose(m["pos_err"], [0.14, 0.3], rtol=1e-12)
    np.testing.assert_allclose(m["pos_rmse"], [np.sqrt((3 * 0.01 + 2 * 0.04) / 5), 0.3], rtol=1e-12)
    np.testing.assert_allclose(m["pos_max"], [0.2, 0.3], rtol=1e-12)
    np.testing.assert_allclose(m["rot_err"], [0.0, 0.0], atol=1e-7)
    # without the mask the far samples dominate
    assert tracking_metrics(ref[..., 0:3] + off, rot, ref)["pos_err"][0] > 2.0


# -- 2. PID flights, any Trajectory ---------------------------------------------------------------
def test_evaluate_pid_hover_line_and_custom_trajectory():
    trajs = [Hover((0.0, 0.0, 1.0), 1.5), Line((0.0, 0.0, 1.0), (1.0, 0.5, 1.2), 0.5, hold=0.5), SlowCircle()]
    assert isinstance(trajs[2], Trajectory)
    res = evaluate("explicit", "pid", trajs, progress=False)
    df = res.episodes
    assert len(df) == 3 and list(df.episode) == [0, 1, 2]
    for col in ("pos_err", "rot_err", "pos_rmse", "pos_max", "crashed", "duration_s", "ms_per_step"):
        assert col in df.columns, col
    assert not df.crashed.any()
    assert (df.pos_err < 0.02).all(), df.pos_err
    assert (df.pos_max < 0.05).all(), df.pos_max
    assert (df.rot_err < 0.05).all(), df.rot_err
    np.testing.assert_allclose(df.duration_s, [tr.duration + 0.5 for tr in trajs])
    assert df.ms_per_step.isna().all()  # only MPPI steps are timed
    # flight and references line up: the line episode really went to its goal
    n = res.flight.t.shape[0]
    assert res.ref.shape == (n, 3, 12) and res.flight.states.shape == (n, 3, 13)
    np.testing.assert_allclose(res.flight.pos[-1, 1], [1.0, 0.5, 1.2], atol=0.02)
    np.testing.assert_allclose(res.ref[:, 2], reference(trajs[2], res.flight.t))
    assert n - 1 == int(np.ceil(max(df.duration_s) / DT_CTRL))
    # each episode's metrics cover only its own [0, duration + tail]: recompute by hand
    for e in range(3):
        keep = res.flight.t <= df.duration_s[e] + 1e-9
        assert 0 < keep.sum() < n or e == 2
        p, r = res.flight.pos[keep, e], res.ref[keep, e]
        err = np.linalg.norm(p - r[:, 0:3], axis=-1)
        np.testing.assert_allclose(df.pos_err[e], err.mean(), rtol=1e-12)
        np.testing.assert_allclose(df.pos_max[e], err.max(), rtol=1e-12)


# -- 3. one crash never stops the others --------------------------------------------------------
@pytest.mark.parametrize("controller", ["pid", "mppi"])
def test_crash_in_one_episode_does_not_stop_the_others(controller):
    trajs = [Hover((0.0, 0.0, 1.0), 1.0), Hover((0.5, 0.0, 0.005), 1.0)]  # the second starts in the ground
    kw = {"model": AnalyticalModel(), "mppi_cfg": TINY_MPPI} if controller == "mppi" else {}
    res = evaluate("explicit", controller, trajs, progress=False, max_duration_s=1.0, **kw)
    df = res.episodes
    assert list(df.crashed) == [False, True]
    assert res.flight.crashed[1:, 1].all() and not res.flight.crashed[:, 0].any()
    assert df.pos_err[0] < (0.02 if controller == "pid" else 0.05), df.pos_err[0]
    # the healthy drone flew the whole time: still near its hover point at the end
    np.testing.assert_allclose(res.flight.pos[-1, 0], [0.0, 0.0, 1.0], atol=0.05)
    np.testing.assert_allclose(df.duration_s, [1.0, 1.0])
    if controller == "mppi":
        assert np.isfinite(df.ms_per_step).all() and (df.ms_per_step > 0).all()


def test_crash_in_mid_flight_keeps_counting_error():
    """A trajectory diving far underground: that drone crashes part-way and its error keeps counting."""
    dive = Line((0.0, 0.0, 0.3), (0.0, 0.0, -2.0), 1.0, hold=0.5)
    res = evaluate("explicit", "pid", [SlowCircle(duration=2.0), dive], progress=False)
    df = res.episodes
    assert list(df.crashed) == [False, True]
    assert df.pos_err[0] < 0.02
    k = int(np.argmax(res.flight.crashed[:, 1]))
    assert 0 < k < len(res.flight.t) - 10
    np.testing.assert_allclose(res.flight.states[k:, 1], res.flight.states[k:k + 1, 1].repeat(len(res.flight.t) - k, 0))
    assert df.pos_err[1] > 0.5  # the frozen drone stays far from the reference at −2 m


def test_mppi_drops_a_crashed_episode_without_changing_the_others():
    """A drone diving into the ground leaves MPPI's batch at the step after its crash: it is sent HOVER_RPM from
    then on, its post-crash commands leave the control-quality metrics, and the healthy drone flies exactly as
    beside a drone that never crashes (retain_episodes() is exact)."""
    from quadmppi.core.params import cf2x
    from quadmppi.evaluation.runner import control_quality

    kw = {"model": AnalyticalModel(), "mppi_cfg": TINY_MPPI, "progress": False, "tail_s": 0.0}
    b = Line((0.0, 0.0, 1.0), (0.5, 0.0, 1.0), 1.5)
    dive = Line((0.5, 0.5, 0.3), (0.5, 0.5, -2.0), 0.6, hold=0.9)
    crash = evaluate("explicit", "mppi", [dive, b], **kw)
    calm = evaluate("explicit", "mppi", [Hover((0.5, 0.5, 0.3), dive.duration), b], **kw)
    assert list(crash.episodes.crashed) == [True, False] and not calm.episodes.crashed.any()
    np.testing.assert_array_equal(crash.flight.states[:, 1], calm.flight.states[:, 1])
    np.testing.assert_array_equal(crash.flight.rpm[:, 1], calm.flight.rpm[:, 1])
    k = int(np.argmax(crash.flight.crashed[:, 0]))  # the first sample at which drone 0 has crashed
    assert 0 < k < len(crash.flight.t) - 10
    np.testing.assert_array_equal(crash.flight.rpm[k:, 0], cf2x().hover_rpm)  # the wreck: no MPPI any more
    assert not np.all(crash.flight.rpm[:k, 0] == cf2x().hover_rpm)
    # its control quality counts commands 0 … k−1 only (command k − 1 led into the crash)
    f = crash.flight
    rot = rotations.quat_to_matrix(f.states[..., 3:7])
    mask = np.ones(f.crashed.shape, bool)
    mine = control_quality(f.rpm[:k, :1], rot[:k + 1, :1], mask[:k + 1, :1], cf2x().max_rpm)
    np.testing.assert_allclose(crash.episodes.du_mean[0], mine["du_mean"][0], rtol=1e-12)
    np.testing.assert_allclose(crash.episodes.motor_limit_frac[0], mine["motor_limit_frac"][0], rtol=1e-12)


def test_mppi_retires_finished_episodes_without_changing_the_others():
    """Episode 0 ends after 0.5 s and leaves MPPI's batch: episode 1 flies exactly as when episode 0
    lasts the whole time, and episode 0's window is unchanged up to its end."""
    kw = {"model": AnalyticalModel(), "mppi_cfg": TINY_MPPI, "progress": False, "tail_s": 0.0}
    b = Line((0.0, 0.0, 1.0), (0.5, 0.0, 1.0), 1.0)
    short = evaluate("explicit", "mppi", [Hover((0.0, 0.0, 1.0), 0.5), b], **kw)
    long = evaluate("explicit", "mppi", [Hover((0.0, 0.0, 1.0), 1.0), b], **kw)
    np.testing.assert_array_equal(short.flight.states[:, 1], long.flight.states[:, 1])
    n = int(round(0.5 / DT_CTRL)) + 1
    np.testing.assert_array_equal(short.flight.states[:n, 0], long.flight.states[:n, 0])
    np.testing.assert_allclose(short.flight.rpm[n - 1:, 0], AnalyticalModel().params.hover_rpm)  # hovers on
    assert not np.allclose(long.flight.rpm[n - 1:, 0], AnalyticalModel().params.hover_rpm)
    assert short.episodes.pos_err[0] == pytest.approx(
        np.linalg.norm(long.flight.pos[:n, 0] - long.ref[:n, 0, 0:3], axis=-1).mean(), rel=1e-12)


# -- 4. summarize -------------------------------------------------------------------------------
def test_summarize_columns_and_aggregation():
    rows = []
    for i, (pe, re, cr, ms) in enumerate([(0.1, 0.01, False, 2.0), (0.3, 0.03, True, 4.0), (0.2, 0.05, False, 9.0)]):
        rows.append({"physics": "explicit", "model": "analytical", "controller": "mppi", "q_preset": "controlled",
                     "episode": i, "pos_err": pe, "rot_err": re, "crashed": cr, "ms_per_step": ms,
                     "pos_rmse": pe + 0.01, "pos_max": 2 * pe})
    rows.append({"physics": "explicit", "model": "none", "controller": "pid", "q_preset": "none", "episode": 0,
                 "pos_err": 0.5, "rot_err": 0.1, "crashed": False, "ms_per_step": np.nan, "pos_rmse": 0.6,
                 "pos_max": 0.9})
    rows.append({**rows[-1], "episode": 1, "pos_err": 0.7, "crashed": True})
    out = summarize(pd.DataFrame(rows))
    assert list(out.columns[: len(TABLE1_COLUMNS)]) == TABLE1_COLUMNS
    assert len(out) == 2
    m = out[out.controller == "mppi"].iloc[0]
    assert m.n_episodes == 3
    np.testing.assert_allclose(m.pos_err_mean, 0.2)
    np.testing.assert_allclose(m.pos_err_std, 0.1)  # sample std (ddof 1) of 0.1, 0.3, 0.2
    np.testing.assert_allclose(m.rot_err_mean, 0.03)
    np.testing.assert_allclose(m.rot_err_std, 0.02)
    np.testing.assert_allclose(m.crash_rate, 1 / 3)
    np.testing.assert_allclose(m.ms_per_step, 4.0)  # median
    np.testing.assert_allclose(m.pos_rmse, 0.21)
    np.testing.assert_allclose(m.pos_max, 0.6)
    p = out[out.controller == "pid"].iloc[0]
    assert (p.physics, p.model, p.q_preset, p.n_episodes) == ("explicit", "none", "none", 2)
    np.testing.assert_allclose([p.pos_err_mean, p.pos_err_std, p.crash_rate], [0.6, np.sqrt(0.02), 0.5])
    assert np.isnan(p.ms_per_step)


# -- 5. eval_tasks ------------------------------------------------------------------------------
def test_eval_tasks_seeded_and_distinct_from_dataset_draw():
    a, b = eval_tasks(20), eval_tasks(20)
    assert a == b
    assert eval_tasks(20, seed=EVAL_SEED + 1) != a
    dataset = sample_tasks(20, np.random.default_rng(0))
    assert [(t.speed, t.height) for t in a] != [(t.speed, t.height) for t in dataset]
    assert eval_tasks(20, seed=0) == dataset  # the only difference is the seed
    assert {t.kind for t in a} == {"line", "figure8"}
    assert all(0.5 <= t.speed <= 1.5 for t in a)
    assert all(0.5 <= t.height <= 1.5 for t in a)
    low = eval_tasks(20, low_altitude=True)
    assert all(0.05 <= t.height <= 0.3 for t in low)
    assert {t.kind for t in low} == {"line", "figure8"} and all(0.5 <= t.speed <= 1.5 for t in low)
    assert a[first_figure8(a)].kind == "figure8"


# -- 6. table_setups ----------------------------------------------------------------------------
PHYSICS = ["explicit", "pybullet", "pybullet-aero"]


def test_table_setups_rows():
    setups = table_setups(PHYSICS, ["controlled", "aggressive"], preset_models=("analytical", "oracle"))
    for ph in PHYSICS:
        mine = [s for s in setups if s.physics == ph]
        pids = [s for s in mine if s.controller == "pid"]
        assert len(pids) == 1 and pids[0].model == "none" and pids[0].q_preset == "none"
        has_oracle = any(s.model == "oracle" for s in mine)
        assert has_oracle == (ph == "pybullet-aero")
        first = {s.model for s in mine if s.q_preset == "controlled"}
        expected = {"analytical", "mlp-paper", "mlp-residual"} | ({"oracle"} if ph == "pybullet-aero" else set())
        assert first == expected
        second = {s.model for s in mine if s.q_preset == "aggressive"}
        assert second == {"analytical"} | ({"oracle"} if ph == "pybullet-aero" else set())
    assert len(setups) == len(set(setups))  # no duplicates
    # preset_models=None: every model gets every preset
    every = table_setups(["explicit"], ["controlled", "aggressive", "hand-tuned"])
    assert len(every) == 1 + 3 * 3
    assert all(s.controller == "mppi" for s in every[1:])


def test_run_table_small(tmp_path):
    setups = [s for s in table_setups(["explicit"], ["controlled"], learned=()) if s.model in ("none", "analytical")]
    calls = []

    def load_model(physics, name):
        calls.append((physics, name))
        return AnalyticalModel()

    eps, times = run_table(setups, load_model, n_episodes=2, mppi_cfg=TINY_MPPI, trace_dir=tmp_path,
                           progress=False, max_duration_s=0.5)
    assert calls == [("explicit", "analytical")]  # no model for the PID
    assert len(eps) == 4 and set(eps.controller) == {"pid", "mppi"}
    assert set(eps.task) == {"line", "figure8"} and not eps.crashed.any()
    assert list(times.wall_s > 0) == [True, True]
    for s in setups:
        with np.load(tmp_path / f"{s.physics}-{s.model}-{s.controller}-{s.q_preset}.npz") as z:
            assert z["states"].shape[1] == 13 and z["ref"].shape[1] == 12
    t1 = summarize(eps)
    assert list(t1.n_episodes) == [2, 2]


# -- 7. bad input -------------------------------------------------------------------------------
def test_bad_inputs():
    tr = [Hover((0.0, 0.0, 1.0), 0.5)]
    with pytest.raises(ConfigError, match="controller='lqr'"):
        evaluate("explicit", "lqr", tr, progress=False)
    with pytest.raises(ConfigError, match="model"):
        evaluate("explicit", "mppi", tr, progress=False)
    with pytest.raises(ConfigError, match="empty"):
        evaluate("explicit", "pid", [], progress=False)
    with pytest.raises(ConfigError, match="physics"):
        evaluate("nope", "pid", tr, progress=False)


def test_control_quality_against_hand_values():
    from quadmppi.evaluation.runner import control_quality, mean_abs_delta_u

    rpm = np.array([[[100.0, 100, 100, 100]], [[110.0, 90, 100, 100]], [[110.0, 90, 100, 0]]])  # (S=3, E=1, 4)
    mask = np.array([[True], [True], [True], [False]])  # states 0..2 in the window, state 3 not
    # commands 0 and 1 lead to states 1, 2 (in the window); command 2 leads to state 3 (outside)
    assert mean_abs_delta_u(rpm, mask[1:])[0] == pytest.approx((10 + 10 + 0 + 0) / 4)
    rot = np.tile(np.eye(3), (4, 1, 1, 1))
    c, s = np.cos(0.3), np.sin(0.3)
    rot[2, 0] = [[1, 0, 0], [0, c, -s], [0, s, c]]  # a 0.3 rad roll at sample 2
    rot[3, 0] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]  # 90° outside the window: not counted
    q = control_quality(rpm, rot, mask, max_rpm=110.0)
    assert q["du_mean"][0] == pytest.approx(5.0)
    assert q["motor_limit_frac"][0] == pytest.approx(0.5)  # command 1 has motor 0 at MAX_RPM; command 2 is outside
    assert q["tilt_max"][0] == pytest.approx(0.3)
    # crashed at sample 2: command 1 (which led into the crash) still counts, command 2 would not
    crashed = np.array([[False], [False], [True], [True]])
    q = control_quality(rpm, rot, np.ones((4, 1), bool), 110.0, crashed)
    assert q["du_mean"][0] == pytest.approx(5.0) and q["motor_limit_frac"][0] == pytest.approx(0.5)
    assert q["tilt_max"][0] == pytest.approx(np.pi / 2)  # the wreck's attitude is still the flight's
    q = control_quality(rpm, rot, np.ones((4, 1), bool), 110.0)  # without crash flags command 2 counts
    assert q["du_mean"][0] == pytest.approx((5.0 + 25.0) / 2) and q["motor_limit_frac"][0] == pytest.approx(2 / 3)
