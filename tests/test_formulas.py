"""One home per formula: each shared formula has one definition; its numpy, torch and
structure-of-arrays (SoA: one tensor per component) uses agree, and the float32 MPPI hot path is
bit-identical to the code it replaced (copied inline below as ``_old_*``)."""

import inspect
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from quadmppi.control import cost
from quadmppi.core import aero, constants, rotations
from quadmppi.core.io import atomic_write, atomic_write_text, file_hash, git_commit
from quadmppi.core.params import cf2x
from quadmppi.core.state import crash_flags
from quadmppi.models.analytical import AnalyticalModel, oracle
from quadmppi.sim.explicit import ExplicitSim
from quadmppi.tasks import families, trajectories
from quadmppi.tasks.trajectories import Figure8, Hover, Line, stack_samples


def _quats(n=2000, seed=0):
    """Random unit quaternions (x, y, z, w), plus level, upside-down and gimbal-lock ones."""
    q = Rotation.random(n, random_state=seed).as_quat()
    special = Rotation.from_euler("xyz", [[0, 0, 0], [math.pi, 0, 0], [0, math.pi / 2, 0], [0, -math.pi / 2, 0.3],
                                          [math.pi / 2, 0, 0], [0.1, 0.2, math.pi]]).as_quat()
    return np.concatenate([q, special])


def _parts(q):
    return [q[..., i] for i in range(q.shape[-1])]


def _bits_equal(a: torch.Tensor, b: torch.Tensor) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and bool(
        (a.view(torch.int32 if a.dtype == torch.float32 else torch.int64)
         == b.view(torch.int32 if b.dtype == torch.float32 else torch.int64)).all())


# -- 1. quaternion → Euler ---------------------------------------------------------------------------------------


def _old_rpy_components(qx, qy, qz, qw):  # control/cost.py before the merge
    roll = torch.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    pitch = torch.asin(torch.clamp(2 * (qw * qy - qx * qz), -1.0, 1.0))
    yaw = torch.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    return roll, pitch, yaw


def test_quat_to_rpy_numpy_torch_soa_agree_with_scipy():
    q = _quats()
    want = Rotation.from_quat(q[:-6]).as_euler("xyz")
    got_np = rotations.quat_to_rpy(q)
    got_t = rotations.quat_to_rpy(torch.tensor(q)).numpy()
    got_soa = np.stack([a.numpy() for a in rotations.quat_to_rpy_parts(*_parts(torch.tensor(q)))], -1)
    np.testing.assert_allclose(got_np[:-6], want, atol=1e-9)
    np.testing.assert_allclose(got_t, got_np, atol=1e-12)
    np.testing.assert_array_equal(got_soa, got_t)
    assert np.all(np.abs(got_np[:, 1]) <= math.pi / 2)


def test_quat_to_rpy_float32_is_bit_identical_to_the_old_cost_formula():
    q = torch.tensor(_quats(), dtype=torch.float32)
    for new, old in zip(rotations.quat_to_rpy_parts(*_parts(q)), _old_rpy_components(*_parts(q)), strict=True):
        assert _bits_equal(new, old)
    assert not hasattr(cost, "rpy_components")


# -- 2. angle wrap -----------------------------------------------------------------------------------------------


def test_wrap_angle_float32_is_bit_identical_to_the_old_soa_wrap_and_agrees_with_numpy():
    g = torch.Generator().manual_seed(0)
    a = torch.cat([torch.randn(5000, generator=g) * 10,
                   torch.tensor([0.0, math.pi, -math.pi, 2 * math.pi, -2 * math.pi, 3 * math.pi, 1e-8, -1e-8])])
    for dtype in (torch.float32, torch.float64):
        x = a.to(dtype)
        ref = torch.full_like(x, 0.25)
        old = torch.remainder(x - ref + torch.pi, 2 * torch.pi) - torch.pi
        assert _bits_equal(rotations.wrap_angle(x - ref), old)
    wrapped = rotations.wrap_angle(a.double().numpy())
    np.testing.assert_allclose(wrapped, rotations.wrap_angle(a.double()).numpy(), atol=1e-12)
    assert np.all((wrapped >= -math.pi) & (wrapped < math.pi))


def _old_soa_angle_errors(s, ref):
    return [torch.remainder(a - r + torch.pi, 2 * torch.pi) - torch.pi
            for a, r in zip(_old_rpy_components(s[3], s[4], s[5], s[6]), ref[3:6], strict=True)]


def test_soa_error_float32_angles_are_bit_identical_to_the_old_code():
    g = torch.Generator().manual_seed(1)
    q = torch.tensor(_quats(500, seed=1), dtype=torch.float32)
    s = [torch.randn(len(q), generator=g) for _ in range(13)]
    s[3:7] = _parts(q)
    ref = [torch.randn(len(q), generator=g) * 3 for _ in range(12)]
    err = cost.soa_error(s, ref, [True] * 12)
    for new, old in zip(err[3:6], _old_soa_angle_errors(s, ref), strict=True):
        assert _bits_equal(new, old)
    # the flat (…, 13) form computes the same errors, bit for bit
    assert _bits_equal(cost.state_error(torch.stack(s, -1), torch.stack(ref, -1)), torch.stack(err, -1))


# -- 3. upright --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("lib", ["numpy", "torch"])
def test_body_z_up_is_r22_and_upright_matches_the_old_euler_test(lib):
    q = _quats()
    rpy = rotations.quat_to_rpy(q)
    old_upright = (np.abs(rpy[:, 0]) < np.pi / 2) & (np.abs(rpy[:, 1]) < np.pi / 2)  # sim/pybullet.py before
    qq = q if lib == "numpy" else torch.tensor(q)
    r22 = rotations.body_z_up_parts(qq[:, 0], qq[:, 1])
    up = rotations.upright_parts(qq[:, 0], qq[:, 1])
    r22, up = (r22, up) if lib == "numpy" else (r22.numpy(), up.numpy())
    np.testing.assert_allclose(r22, rotations.quat_to_matrix(q)[:, 2, 2], atol=1e-15)
    assert up.dtype == np.bool_
    np.testing.assert_array_equal(up, r22 > 0)
    # the same as the old |roll|, |pitch| < π/2 test, except exactly sideways (R22 within rounding of 0)
    clear = np.abs(r22) > 1e-12
    assert clear.sum() >= len(q) - 3
    np.testing.assert_array_equal(up[clear], old_upright[clear])


def test_oracle_ground_effect_switches_off_when_flipped():
    m = oracle()
    hover = m.params.hover_rpm
    x = torch.zeros(2, 13, dtype=torch.float64)
    x[:, 2] = 0.05
    x[0, 6] = 1.0  # level: ground effect adds thrust
    x[1, 3] = 1.0  # upside down (180° about x): none
    u = torch.full((2, 4), hover, dtype=torch.float64)
    with_ge = m.step(x, u)
    no_ge = AnalyticalModel(effects=("drag", "damping")).step(x, u)
    assert with_ge[0, 9] > no_ge[0, 9]
    assert with_ge[1, 9] == no_ge[1, 9]


# -- 4. crash test -----------------------------------------------------------------------------------------------


def _old_detect_crash(x, half_h):  # sim/base.py before
    q = x[:, 3:7]
    body_z_up = 1.0 - 2.0 * (q[:, 0] ** 2 + q[:, 1] ** 2)
    return (x[:, 2] - half_h < 0.0) | (body_z_up < 0.0) | ~np.all(np.isfinite(x), axis=1)


def _old_crashed(x, half_h):  # control/cost.py before
    qx, qy = x[..., 3], x[..., 4]
    return (x[..., 2] < half_h) | (1 - 2 * (qx * qx + qy * qy) < 0) | ~torch.isfinite(x).all(-1)


def _old_soa_crashed(s, half_h):
    qx, qy = s[3], s[4]
    bad = (s[2] < half_h) | (1 - 2 * (qx * qx + qy * qy) < 0)
    total = s[0]
    for c in s[1:]:
        total = total + c
    return bad | ~torch.isfinite(total)


def _crash_cases(n=400):
    rng = np.random.default_rng(2)
    x = np.zeros((n, 13))
    x[:, 0:3] = rng.normal(size=(n, 3)) * [1, 1, 0.2] + [0, 0, 0.15]  # around the ground
    x[:, 3:7] = _quats(n - 6, seed=3)
    x[:, 7:] = rng.normal(size=(n, 6))
    x[:5, 2] = [0.0, 0.0125, 0.0125 + 1e-9, -1.0, 1.0]
    x[5, 3:7] = [math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)]  # exactly 90° roll: R22 = 0
    x[6, 8], x[7, 12], x[8, 0], x[9, 11] = np.nan, np.inf, -np.inf, np.nan
    x[10, 7], x[10, 8] = np.inf, -np.inf  # a sum of inf − inf is nan: still caught
    return x


def test_crash_flags_numpy_torch_soa_agree_and_match_the_old_copies():
    half_h = 0.5 * cf2x().collision_height
    x = _crash_cases()
    flags = _old_detect_crash(x, half_h)
    assert flags.any() and not flags.all()
    new_np = crash_flags(x[:, 2], x[:, 3], x[:, 4], np.all(np.isfinite(x), axis=1), half_h)
    np.testing.assert_array_equal(new_np, flags)
    np.testing.assert_array_equal(ExplicitSim(len(x))._detect_crash(x), flags)
    for dtype in (torch.float32, torch.float64):
        xt = torch.tensor(x, dtype=dtype)
        s = list(xt.unbind(-1))
        np.testing.assert_array_equal(cost.crashed(xt, half_h).numpy(), _old_crashed(xt, half_h).numpy())
        np.testing.assert_array_equal(cost.soa_crashed(s, half_h).numpy(), _old_soa_crashed(s, half_h).numpy())
        np.testing.assert_array_equal(cost.soa_crashed(s, half_h).numpy(), cost.crashed(xt, half_h).numpy())
    np.testing.assert_array_equal(cost.crashed(torch.tensor(x), half_h).numpy(), flags)


# -- 5. quaternion exponential map -------------------------------------------------------------------------------


def _old_substep_attitude(qx, qy, qz, qw, wx, wy, wz, dt):  # models/analytical.py substep_soa before
    h = 0.5 * dt
    hx, hy, hz = wx * h, wy * h, wz * h
    n2 = hx * hx + hy * hy + hz * hz
    n = torch.sqrt(n2)
    k = torch.where(n < 1e-4, 1 - n2 / 6, torch.sin(n) / torch.clamp(n, min=1e-12))
    c = torch.cos(n)
    dx, dy, dz = hx * k, hy * k, hz * k
    nqx = qw * dx + qx * c + qy * dz - qz * dy
    nqy = qw * dy - qx * dz + qy * c + qz * dx
    nqz = qw * dz + qx * dy - qy * dx + qz * c
    nqw = qw * c - qx * dx - qy * dy - qz * dz
    inv = torch.rsqrt(nqx * nqx + nqy * nqy + nqz * nqz + nqw * nqw)
    return [nqx * inv, nqy * inv, nqz * inv, nqw * inv]


def _rates(n, seed=4):
    w = np.random.default_rng(seed).normal(size=(n, 3)) * 5
    w[:4] = [[0, 0, 0], [1e-6, 0, 0], [0, 3e-4, -2e-4], [40, -30, 20]]  # zero, Taylor branch, fast
    return w


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_integrate_body_rates_parts_is_bit_identical_to_the_old_analytical_code(dtype):
    q = torch.tensor(_quats(1000, seed=5), dtype=dtype)
    w = torch.tensor(_rates(len(q)), dtype=dtype)
    for dt in (1 / 240, 1 / 48, 0.37):
        args = (*_parts(q), *_parts(w), dt)
        for new, old in zip(rotations.integrate_body_rates_parts(*args), _old_substep_attitude(*args), strict=True):
            assert _bits_equal(new, old)


def test_integrate_body_rates_numpy_torch_soa_agree_with_scipy():
    q = _quats(1000, seed=6)
    w = _rates(len(q), seed=7)
    dt = 1 / 240
    want = (Rotation.from_quat(q) * Rotation.from_rotvec(w * dt)).as_matrix()
    got_np = rotations.integrate_body_rates(q, w, dt)
    got_t = rotations.integrate_body_rates(torch.tensor(q), torch.tensor(w), dt).numpy()
    got_soa = np.stack(rotations.integrate_body_rates_parts(*_parts(q), *_parts(w), dt), -1)
    np.testing.assert_allclose(rotations.quat_to_matrix(got_np), want, atol=1e-12)
    np.testing.assert_allclose(got_t, got_np, atol=1e-14)
    np.testing.assert_array_equal(got_soa, got_np)
    np.testing.assert_allclose(np.linalg.norm(got_np, axis=-1), 1.0, atol=1e-14)


def test_rotvec_to_quat_uses_the_same_exp_map():
    v = _rates(200, seed=8) * 0.1
    q = rotations.rotvec_to_quat(v)
    np.testing.assert_allclose(q, Rotation.from_rotvec(v).as_quat(), atol=1e-15)
    np.testing.assert_allclose(rotations.rotvec_to_quat(torch.tensor(v)).numpy(), q, atol=1e-15)
    np.testing.assert_allclose(rotations.integrate_body_rates(np.tile([0, 0, 0, 1.0], (200, 1)), v, 1.0), q,
                               atol=1e-15)


def test_analytical_model_attitude_is_the_shared_exp_map():
    m = AnalyticalModel()
    x = torch.zeros(len(_quats(50)), 13)
    x[:, 2] = 1.0
    x[:, 3:7] = torch.tensor(_quats(50), dtype=torch.float32)
    x[:, 10:13] = torch.tensor(_rates(len(x)), dtype=torch.float32)
    s = list(x.unbind(-1))
    u = [torch.full((len(x),), m.params.hover_rpm)] * 4
    thrust, tau, w2 = m.motor_accelerations(u)
    nxt = m.substep_soa(s, thrust, tau, w2, 1 / 240)
    want = rotations.integrate_body_rates_parts(*s[3:7], *nxt[10:13], 1 / 240)
    for a, b in zip(nxt[3:7], want, strict=True):
        assert _bits_equal(a, b)


# -- 6. reference stacking ---------------------------------------------------------------------------------------


def test_stack_samples_shapes_and_values():
    trajs = [Line((0, 0, 1), (2, 0, 1), 1.0), Figure8((0, 0, 1), 0.8, 1.0, "xy"), Hover((1, 1, 0.5), 2.0)]
    t = np.linspace(0, 3, 31)
    s = stack_samples(trajs, t)
    assert s.pos.shape == s.vel.shape == s.acc.shape == s.jerk.shape == (31, 3, 3)
    assert s.yaw.shape == s.yaw_rate.shape == (31, 3)
    for i, tr in enumerate(trajs):
        one = tr.sample(t)
        for f in ("pos", "vel", "acc", "jerk", "yaw", "yaw_rate"):
            np.testing.assert_array_equal(getattr(s, f)[:, i], getattr(one, f))


# -- 7. atomic writes, hashes, commits ---------------------------------------------------------------------------


def test_atomic_write_success_failure_and_suffix(tmp_path):
    path = tmp_path / "sub" / "a.npz"
    atomic_write(path, lambda tmp: np.savez_compressed(tmp, x=np.arange(3)))  # savez appends .npz if missing
    with np.load(path) as z:
        np.testing.assert_array_equal(z["x"], np.arange(3))
    before = path.read_bytes()

    def fail(tmp):
        tmp.write_bytes(b"partial")
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        atomic_write(path, fail)
    assert path.read_bytes() == before
    assert sorted(p.name for p in path.parent.iterdir()) == ["a.npz"]  # no tmp left behind
    atomic_write_text(tmp_path / "t.txt", "héllo")
    assert (tmp_path / "t.txt").read_text(encoding="utf-8") == "héllo"
    assert len(file_hash(tmp_path / "t.txt")) == 64


def test_git_commit_forms():
    from quadmppi.report import provenance

    plain = git_commit(dirty_check=False)
    assert plain == "unknown" or (len(plain) == 40 and all(c in "0123456789abcdef" for c in plain))
    if plain != "unknown":
        assert git_commit().startswith(plain)
        assert git_commit(short=True, dirty_check=False) == plain[:10]
        assert provenance.git_commit().split(" ")[0] == plain


# -- 9. constants ------------------------------------------------------------------------------------------------


def test_constants_have_one_definition():
    assert cf2x().gravity == constants.GRAVITY
    assert trajectories.GRAVITY is constants.GRAVITY
    assert aero.RPM_TO_RAD_S is constants.RPM_TO_RAD_S == 2 * math.pi / 60
    from quadmppi.sim.pybullet import PyBulletSim

    assert inspect.signature(PyBulletSim).parameters["damping"].default == constants.PYBULLET_DEFAULT_DAMPING
    assert AnalyticalModel().damping == oracle().damping == constants.PYBULLET_DEFAULT_DAMPING
    defaults = inspect.signature(families.sample_tasks).parameters
    assert defaults["speed"].default == families.SPEED_RANGE
    assert defaults["height"].default == families.HEIGHT_RANGE
    assert defaults["low_height"].default == families.LOW_HEIGHT_RANGE
    # the low-altitude threshold separates the two height ranges
    assert families.LOW_HEIGHT_RANGE[1] < constants.LOW_ALTITUDE_M < families.HEIGHT_RANGE[0]


def test_sampled_tasks_lie_in_the_named_ranges():
    tasks = families.sample_tasks(200, np.random.default_rng(0), low_altitude_fraction=0.5)
    for t in tasks:
        lo, hi = families.LINE_LENGTH_RANGE if t.kind == "line" else families.FIGURE8_SCALE_RANGE
        assert lo <= t.scale <= hi
        assert families.SPEED_RANGE[0] <= t.speed <= families.SPEED_RANGE[1]
        hr = families.LOW_HEIGHT_RANGE if t.height < constants.LOW_ALTITUDE_M else families.HEIGHT_RANGE
        assert hr[0] <= t.height <= hr[1]
        assert t.kind == "line" or t.laps in families.FIGURE8_LAPS


# -- failures a user meets when writing artifacts ----------------------------------------------------
def test_full_disk_and_unwritable_folder_give_a_named_error_and_leave_nothing(tmp_path):
    import errno

    import pytest

    from quadmppi.core.io import ArtifactWriteError, atomic_write

    target = tmp_path / "table1.csv"
    target.write_text("old\n")

    def full(p):
        p.write_text("partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(ArtifactWriteError, match=r"cannot write .*table1.csv: the disk is full .*MB free"):
        atomic_write(target, full)
    assert target.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["table1.csv"]

    def torch_full(p):  # what torch.save says when the disk fills mid-write
        raise RuntimeError("[enforce fail at inline_container.cc:603] . unexpected pos 8896 vs 8792")

    with pytest.raises(ArtifactWriteError, match="the disk is full"):
        atomic_write(tmp_path / "m.pt", torch_full)

    def denied(p):
        raise PermissionError(errno.EACCES, "Permission denied")

    with pytest.raises(ArtifactWriteError, match="is not writable"):
        atomic_write(tmp_path / "x.csv", denied)
    (tmp_path / "results").write_text("a file where a folder should be")
    with pytest.raises(ArtifactWriteError, match="a file, not a folder"):
        atomic_write(tmp_path / "results" / "table1.csv", lambda p: p.write_text("x"))
    with pytest.raises(ValueError, match="not an I/O error"):  # other errors pass through unchanged
        atomic_write(tmp_path / "y.csv", lambda p: (_ for _ in ()).throw(ValueError("not an I/O error")))


def test_a_real_full_disk_through_torch_save(tmp_path, monkeypatch):
    """save_model on a disk that fills up: the named error, and no checkpoint (old or partial) is lost."""
    import errno

    import pytest
    import torch

    from quadmppi.core.io import ArtifactWriteError, atomic_write

    real_open = open

    class Tiny:
        def __init__(self, f):
            self.f, self.n = f, 0

        def write(self, b):
            self.n += len(b)
            if self.n > 2048:
                raise OSError(errno.ENOSPC, "No space left on device")
            return self.f.write(b)

        def __getattr__(self, k):
            return getattr(self.f, k)

    with pytest.raises(ArtifactWriteError, match="disk is full"):
        atomic_write(tmp_path / "m.pt", lambda p: torch.save({"w": torch.zeros(10000)}, Tiny(real_open(p, "wb"))))
    assert not list(tmp_path.iterdir())
