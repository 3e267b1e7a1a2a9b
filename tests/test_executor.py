"""The evaluation's executors (quadmppi.core.executor): serial and Ray give the same table.

The Ray tests start a Ray of their own on this machine (a local one, or a head started with
``ray start --head`` on 127.0.0.1 — the cluster path on one machine) and shut it down at the end, also
on failure. Nothing but 127.0.0.1 is reached. Starting Ray and its workers (which import torch) takes
10–30 s, so they are marked slow.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pandas as pd
import pytest

from quadmppi.control.mppi import MPPIConfig
from quadmppi.core.errors import ConfigError
from quadmppi.core.executor import (
    RayExecutor,
    SerialExecutor,
    TasksFailed,
    get_executor,
    numeric_settings,
)
from quadmppi.evaluation.runner import Setup, run_table
from quadmppi.models.base import DynamicsModel

ray = pytest.importorskip("ray")

SETUPS = [Setup("explicit", "none", "pid", "none"), Setup("explicit", "analytical", "mppi", "controlled"),
          Setup("explicit", "analytical", "mppi", "aggressive")]
CFG = MPPIConfig(K=32, T=5)
RUN = {"n_episodes": 2, "mppi_cfg": CFG, "progress": False, "max_duration_s": 0.5}
LIMIT_S = 300.0
"""A Ray map that is not done by then fails the test instead of hanging it."""
WALL_CLOCK = ("ms_per_step",)
"""Columns that are wall time, not results (everything else must be bit-identical)."""


def make_loader(fail: str | None = None) -> Callable[[str, str], DynamicsModel]:
    """A model loader; nested, so that Ray ships it by value (workers cannot import this test module)."""

    def load(physics: str, name: str) -> DynamicsModel:
        from quadmppi.models.analytical import AnalyticalModel

        if name == fail:
            raise RuntimeError(f"no checkpoint for {physics}-{name}")
        return AnalyticalModel()

    return load


def results_only(df: pd.DataFrame) -> pd.DataFrame:
    """The per-episode metric columns (wall-clock columns dropped)."""
    return df.drop(columns=[c for c in WALL_CLOCK if c in df.columns])


@pytest.fixture(scope="module")
def serial_table() -> pd.DataFrame:
    """The serial table of SETUPS (this process's thread count and flags, as the Ray tasks take them)."""
    episodes, _ = run_table(SETUPS, make_loader(), **RUN)
    return episodes


@pytest.fixture
def no_ray_left(monkeypatch) -> Iterator[None]:
    """Ray is shut down after the test, whatever happened (and no RAY_ADDRESS of the caller's is used)."""
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    try:
        yield
    finally:
        if ray.is_initialized():
            ray.shutdown()


# -- no Ray needed ------------------------------------------------------------------------------------


def test_get_executor_names_the_bad_value():
    assert isinstance(get_executor(), SerialExecutor) and isinstance(get_executor(None), SerialExecutor)
    assert isinstance(get_executor("ray"), RayExecutor)
    ex = SerialExecutor()
    assert get_executor(ex) is ex
    with pytest.raises(ConfigError, match=r"executor='dask' unknown; allowed: \('serial', 'processes', 'ray'\)"):
        get_executor("dask")
    with pytest.raises(ConfigError, match="address='x:1' is only for executor='ray'"):
        get_executor("serial", address="x:1")
    for kw, pat in (({"num_cpus": 0}, "num_cpus=0 must be an integer ≥ 1"),
                    ({"threads_per_task": 1.5}, "threads_per_task=1.5 must be an integer ≥ 1"),
                    ({"cpus_per_task": -1}, "cpus_per_task=-1 must be a number > 0"),
                    ({"address": " "}, "address=' ' must be a Ray address"),
                    ({"timeout_s": 0}, "timeout_s=0 must be a number of seconds > 0")):
        with pytest.raises(ConfigError, match=pat):
            RayExecutor(**kw)


def test_ray_address_comes_from_the_environment(monkeypatch):
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:6399")
    assert RayExecutor().address == "127.0.0.1:6399"
    with pytest.raises(ConfigError, match="num_cpus=2 is for a local Ray only"):
        RayExecutor(num_cpus=2)
    assert RayExecutor(address="127.0.0.1:7000").address == "127.0.0.1:7000"


def test_run_table_rejects_an_unknown_executor():
    with pytest.raises(ConfigError, match="executor='threads' unknown"):
        run_table(SETUPS[:1], make_loader(), executor="threads", **RUN)


def test_serial_executor_default_stops_at_the_first_error_and_names_its_task():
    def fn(x: int) -> int:
        if x == 1:
            raise ValueError("bad item")
        return x * 10

    with pytest.raises(ValueError, match="bad item") as e:
        SerialExecutor().map(fn, [0, 1, 2], labels=["a", "b", "c"])
    assert "(in task 'b')" in e.value.__notes__
    seen = []
    with pytest.raises(TasksFailed, match="1 of 3 tasks failed") as e:
        SerialExecutor(keep_going=True).map(fn, [0, 1, 2], labels=["a", "b", "c"],
                                            on_result=lambda i, r: seen.append((i, r)))
    assert e.value.labels == ["b"] and "ValueError: bad item" in str(e.value)
    assert e.value.results == [0, None, 20] and seen == [(0, 0), (2, 20)]


def test_serial_executor_is_todays_run_table(serial_table):
    episodes, _ = run_table(SETUPS, make_loader(), executor="serial", **RUN)
    pd.testing.assert_frame_equal(results_only(episodes), results_only(serial_table), check_exact=True)


# -- a local Ray ----------------------------------------------------------------------------------------


@pytest.mark.slow
def test_ray_local_gives_the_serial_table_bit_for_bit(serial_table, no_ray_left, tmp_path):
    settings = numeric_settings()
    with RayExecutor(num_cpus=2, cpus_per_task=1, timeout_s=LIMIT_S) as ex:
        episodes, times = run_table(SETUPS, make_loader(), executor=ex, trace_dir=tmp_path, **RUN)
        assert ray.is_initialized()
        assert ray.cluster_resources()["CPU"] == 2
        with pytest.raises(ConfigError, match="cpus_per_task=3 is more than any Ray node has"):
            RayExecutor(cpus_per_task=3).map(str, [1])  # would wait for ever: refused
    assert not ray.is_initialized()  # the executor shut down the Ray it started
    pd.testing.assert_frame_equal(results_only(episodes), results_only(serial_table), check_exact=True)
    assert list(times.model) == [s.model for s in SETUPS] and (times.wall_s > 0).all()
    assert len(list(tmp_path.glob("*.npz"))) == len(SETUPS)  # the traces are written by the driver
    assert numeric_settings() == settings


@pytest.mark.slow
def test_ray_failed_setup_is_named_and_the_others_complete(no_ray_left, capsys):
    setups = [*SETUPS[:2], Setup("explicit", "mlp-paper", "mppi", "controlled"), SETUPS[2]]
    with RayExecutor(num_cpus=2, cpus_per_task=1, timeout_s=LIMIT_S) as ex:
        with pytest.raises(TasksFailed) as e:
            run_table(setups, make_loader(fail="mlp-paper"), executor=ex, **RUN)
        with pytest.raises(TasksFailed, match="sleeper: not done within timeout_s=1 s"):  # a hung task
            RayExecutor(cpus_per_task=1, timeout_s=1).map(time.sleep, [60], labels=["sleeper"])
    err = e.value
    assert err.labels == ["explicit mlp-paper mppi controlled"]  # physics model controller q_preset
    assert "1 of 4 tasks failed" in str(err) and "RuntimeError: no checkpoint for explicit-mlp-paper" in str(err)
    assert list(err.times.model) == ["none", "analytical", "analytical"]  # the three others completed
    assert list(dict.fromkeys(err.episodes.q_preset)) == ["none", "controlled", "aggressive"]
    assert "explicit       mppi analytical   aggressive" in capsys.readouterr().out


# -- a head started here with `ray start --head` (the cluster path, on 127.0.0.1) ---------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _kill_group(proc: subprocess.Popen) -> None:
    """SIGTERM, then SIGKILL, to the process group of ``proc`` (the head and what it started), until it is gone."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            proc.poll()  # reap the head itself
            try:
                os.killpg(proc.pid, 0)
            except ProcessLookupError:
                return
            time.sleep(0.5)


@pytest.fixture
def ray_head(no_ray_left) -> Iterator[str]:
    """A Ray head on 127.0.0.1 (2 CPUs) in its own process group, killed at the end (also on failure)."""
    port = _free_port()
    temp_dir = tempfile.mkdtemp(prefix="rq", dir="/tmp")  # short: Ray's socket paths must fit 107 bytes
    ray_bin = Path(sys.executable).with_name("ray")
    log = open(Path(temp_dir) / "head.log", "w")  # noqa: SIM115 - closed in finally
    cmd = [str(ray_bin), "start", "--head", "--block", "--port", str(port), "--node-ip-address", "127.0.0.1",
           "--num-cpus", "2", "--include-dashboard=false", "--disable-usage-stats", "--temp-dir", temp_dir]
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                            env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"})
    try:
        deadline = time.monotonic() + 90
        while True:  # the GCS answers on its port once the head is up
            assert proc.poll() is None, f"ray start --head exited: {(Path(temp_dir) / 'head.log').read_text()}"
            assert time.monotonic() < deadline, "ray start --head not up after 90 s"
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.5)
        yield f"127.0.0.1:{port}"
    finally:
        if ray.is_initialized():
            ray.shutdown()
        _kill_group(proc)
        log.close()
        shutil.rmtree(temp_dir, ignore_errors=True)


@pytest.mark.slow
def test_ray_cluster_started_by_ray_start_head_gives_the_serial_table(serial_table, ray_head, monkeypatch):
    # Ray turns 127.0.0.1 into this node's interface address unless clusters are off: keep to loopback
    monkeypatch.setattr("ray._private.ray_constants.ENABLE_RAY_CLUSTER", False)
    with RayExecutor(address=ray_head, cpus_per_task=1, timeout_s=LIMIT_S) as ex:
        episodes, _ = run_table(SETUPS, make_loader(), executor=ex, **RUN)
        assert ray.is_initialized()
        assert ray.get_runtime_context().gcs_address == ray_head
    pd.testing.assert_frame_equal(results_only(episodes), results_only(serial_table), check_exact=True)


@pytest.mark.slow
def test_dataset_episodes_on_ray_give_the_same_file(no_ray_left, tmp_path):
    from quadmppi.data.dataset import DatasetConfig, generate_dataset, load_dataset

    cfg = DatasetConfig(n_episodes=3, n_drones=2, seed=5)
    want = load_dataset(generate_dataset(cfg, tmp_path / "forked", progress=False, workers=2)).df
    serial = load_dataset(generate_dataset(cfg, tmp_path / "serial", progress=False, executor="serial")).df
    with RayExecutor(num_cpus=2, cpus_per_task=1, timeout_s=LIMIT_S) as ex:
        on_ray = load_dataset(generate_dataset(cfg, tmp_path / "ray", progress=False, executor=ex)).df
    pd.testing.assert_frame_equal(serial, want, check_exact=True)
    pd.testing.assert_frame_equal(on_ray, want, check_exact=True)
