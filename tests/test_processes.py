"""The forked-process executor (quadmppi.core.executor.ProcessExecutor): serial's numbers, failures named."""

from __future__ import annotations

import os
import signal
import time

import pandas as pd
import pytest
import torch

from quadmppi.control.mppi import MPPIConfig
from quadmppi.core.errors import ConfigError
from quadmppi.core.executor import ProcessExecutor, SerialExecutor, TasksFailed, get_executor
from quadmppi.evaluation.runner import Setup, TableRun, run_table, run_tables
from quadmppi.models.analytical import AnalyticalModel

SETUPS = [Setup("explicit", "none", "pid", "none"), Setup("explicit", "analytical", "mppi", "controlled"),
          Setup("explicit", "analytical", "mppi", "aggressive")]
RUN = {"n_episodes": 2, "mppi_cfg": MPPIConfig(K=32, T=5), "progress": False, "max_duration_s": 0.5}


def load(physics: str, name: str) -> AnalyticalModel:
    """Every model is the analytical one; 'mlp-paper' has no checkpoint here (a failing setup)."""
    if name == "mlp-paper":
        raise RuntimeError(f"no checkpoint for {physics}-{name}")
    return AnalyticalModel()


def results_only(df: pd.DataFrame) -> pd.DataFrame:
    """Without the wall-clock column."""
    return df.drop(columns=["ms_per_step"])


def square(x: int) -> int:
    """x², or a failure for 3, a dead worker for -1, a long sleep for -2."""
    if x == 3:
        raise ValueError("three is not allowed")
    if x == -1:
        os.kill(os.getpid(), signal.SIGKILL)
    if x == -2:
        time.sleep(60)
    return x * x


def test_processes_give_the_serial_table_bit_for_bit():
    threads = torch.get_num_threads()
    serial, _ = run_table(SETUPS, load, **RUN)
    forked, times = run_table(SETUPS, load, executor=ProcessExecutor(2, threads_per_task=threads), **RUN)
    pd.testing.assert_frame_equal(results_only(forked), results_only(serial), check_exact=True)
    assert list(times.model) == [s.model for s in SETUPS]  # setup order kept


def test_a_closure_runs_without_pickling_and_results_come_in_item_order():
    offset = 10
    seen = []
    out = ProcessExecutor(2).map(lambda x: x + offset, list(range(7)), on_result=lambda i, r: seen.append((i, r)))
    assert out == [10 + i for i in range(7)]
    assert sorted(seen) == list(enumerate(out))  # on_result as the tasks finish, once each


def test_on_result_follows_the_work_not_the_item_order():
    seen = []
    ProcessExecutor(2).map(lambda x: time.sleep(x) or x, [1.0, 0.0, 0.0], on_result=lambda i, r: seen.append(i))
    assert seen[-1] == 0  # the slow first item is reported last, when it is done


def test_a_task_that_raises_is_named_and_the_others_complete():
    with pytest.raises(TasksFailed) as e:
        ProcessExecutor(2).map(square, [1, 2, 3, 4], labels=["a", "b", "c", "d"])
    assert e.value.labels == ["c"]
    assert "ValueError: three is not allowed" in str(e.value)
    assert e.value.results == [1, 4, None, 16]


def test_a_failing_setup_is_named_and_the_other_setups_complete():
    setups = [*SETUPS[:2], Setup("explicit", "mlp-paper", "mppi", "controlled")]
    with pytest.raises(TasksFailed) as e:
        run_table(setups, load, executor="processes", **RUN)
    assert e.value.labels == ["explicit mlp-paper mppi controlled"]
    assert "no checkpoint for explicit-mlp-paper" in str(e.value)
    assert len(e.value.episodes) == 2 * RUN["n_episodes"]  # the two others' rows


def test_groups_in_one_map_give_each_groups_own_table(tmp_path):
    # two groups with other episodes and settings in one map of forked workers = each group's run_table alone
    other = MPPIConfig(K=16, T=4, sigma=0.02, ess=8.0)
    kw = {k: v for k, v in RUN.items() if k not in ("n_episodes", "mppi_cfg")}
    threads = torch.get_num_threads()
    runs = [TableRun(SETUPS[:2], 2, RUN["mppi_cfg"], trace_dir=tmp_path), TableRun(SETUPS[1:], 1, other)]
    got = run_tables(runs, load, executor=ProcessExecutor(2, threads_per_task=threads), **kw)
    for (ep, tm), r in zip(got, runs, strict=True):
        want, _ = run_table(list(r.setups), load, r.n_episodes, r.mppi_cfg, **kw)
        pd.testing.assert_frame_equal(results_only(ep), results_only(want), check_exact=True)
        assert list(tm.q_preset) == [s.q_preset for s in r.setups] and set(tm.n_episodes) == {r.n_episodes}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["explicit-analytical-mppi-controlled.npz",
                                                          "explicit-none-pid-none.npz"]  # the first group's traces
    assert run_tables([TableRun([], 3, other), runs[1]], load, **kw)[0][0].empty  # an empty group: empty tables


def test_a_failing_setup_in_one_group_keeps_every_groups_completed_rows():
    runs = [TableRun(SETUPS[:1], 2, RUN["mppi_cfg"]),
            TableRun([SETUPS[1], Setup("explicit", "mlp-paper", "mppi", "controlled")], 1, RUN["mppi_cfg"])]
    kw = {k: v for k, v in RUN.items() if k not in ("n_episodes", "mppi_cfg")}
    with pytest.raises(TasksFailed) as e:
        run_tables(runs, load, executor="processes", **kw)
    assert e.value.labels == ["explicit mlp-paper mppi controlled"]
    assert [len(ep) for ep, _ in e.value.tables] == [2, 1]


def test_a_dead_worker_fails_its_task_and_keeps_the_finished_ones():
    with pytest.raises(TasksFailed) as e:
        ProcessExecutor(1).map(square, [2, -1, 5])
    assert e.value.results[0] == 4
    assert e.value.labels[0] == "-1"
    assert "BrokenProcessPool" in str(e.value)


def test_the_timeout_cancels_what_is_not_done():
    t0 = time.monotonic()
    with pytest.raises(TasksFailed) as e:
        ProcessExecutor(2, timeout_s=3).map(square, [2, -2, 3 + 1])
    assert time.monotonic() - t0 < 30
    assert e.value.labels == ["-2"]
    assert "timeout_s=3" in str(e.value)
    assert e.value.results[0] == 4 and e.value.results[2] == 16


def test_tasks_take_the_thread_count_given():
    assert ProcessExecutor(2, threads_per_task=1).map(lambda _: torch.get_num_threads(), [0, 1]) == [1, 1]
    assert ProcessExecutor(1, threads_per_task=2).map(lambda _: torch.get_num_threads(), [0]) == [2]


def test_no_pool_inside_a_pool():
    with pytest.raises(TasksFailed, match="nest no pools"):
        ProcessExecutor(1).map(lambda _: ProcessExecutor(1).map(abs, [1, 2]), [0])


@pytest.mark.parametrize(("kw", "msg"), [({"workers": 0}, "workers=0"), ({"threads_per_task": 1.5}, "threads_per_task"),
                                         ({"timeout_s": -1}, "timeout_s=-1")])
def test_bad_settings_are_named(kw, msg):
    with pytest.raises(ConfigError, match=msg):
        ProcessExecutor(**kw)


def test_get_executor_knows_processes():
    assert isinstance(get_executor("processes"), ProcessExecutor)
    assert isinstance(get_executor(""), SerialExecutor)
    with pytest.raises(ConfigError, match="only for executor='ray'"):
        get_executor("processes", address="127.0.0.1:6379")


def test_dataset_forked_serial_and_processes_give_the_same_file(tmp_path):
    from quadmppi.data.dataset import DatasetConfig, generate_dataset, load_dataset

    cfg = DatasetConfig(n_episodes=3, n_drones=2, seed=5)
    forked = load_dataset(generate_dataset(cfg, tmp_path / "forked", progress=False, workers=2)).df
    serial = load_dataset(generate_dataset(cfg, tmp_path / "serial", progress=False, workers=1)).df
    named = load_dataset(generate_dataset(cfg, tmp_path / "named", progress=False, executor="processes")).df
    pd.testing.assert_frame_equal(forked, serial, check_exact=True)
    pd.testing.assert_frame_equal(named, serial, check_exact=True)


def test_the_costliest_tasks_start_first_and_results_keep_item_order(tmp_path):
    from quadmppi.core.executor import start_order

    assert start_order(4, [1.0, 3.0, 2.0, 3.0]) == [1, 3, 2, 0]
    assert start_order(3) == [0, 1, 2]
    with pytest.raises(ConfigError, match="one number per item"):
        start_order(2, [1.0])

    def stamp(i: int) -> int:
        (tmp_path / f"{i}").write_text(str(time.monotonic_ns()))
        return i

    assert ProcessExecutor(1).map(stamp, [0, 1, 2], cost=[1, 5, 3]) == [0, 1, 2]
    started = sorted(range(3), key=lambda i: int((tmp_path / f"{i}").read_text()))
    assert started == [1, 2, 0]


def _running(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie waiting to be reaped."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc to see the processes")
def test_a_stage_killed_hard_takes_its_kernel_and_workers_with_it(tmp_path):
    """kill -9 of the stage runner's process group during a ProcessExecutor map: no kernel or worker outlives it."""
    import subprocess
    import sys

    import nbformat

    pids = tmp_path / "pids"
    pids.mkdir()
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("x = 1", metadata={"tags": ["parameters"]}),
                nbformat.v4.new_code_cell(
                    "import os, time\nfrom quadmppi.core.executor import ProcessExecutor\n"
                    f"open({str(pids / 'kernel')!r}, 'w').write(str(os.getpid()))\n"
                    f"def work(i):\n    open(os.path.join({str(pids)!r}, f'w{{i}}'), 'w').write(str(os.getpid()))\n"
                    "    time.sleep(120)\n    return i\n"
                    "ProcessExecutor(workers=2).map(work, [0, 1])")]
    nbformat.write(nb, str(tmp_path / "nb.ipynb"))
    runner = subprocess.Popen([sys.executable, "-m", "quadmppi.pipeline", str(tmp_path / "nb.ipynb"),
                               str(tmp_path / "out.ipynb")], start_new_session=True,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while len(list(pids.iterdir())) < 3 and time.monotonic() < deadline:
            time.sleep(0.2)
        started = {p.name: int(p.read_text()) for p in pids.iterdir() if p.read_text()}
        assert set(started) == {"kernel", "w0", "w1"}, started
        assert all(_running(p) for p in started.values())
        os.killpg(runner.pid, signal.SIGKILL)
        runner.wait(10)
        deadline = time.monotonic() + 15
        while any(_running(p) for p in started.values()) and time.monotonic() < deadline:
            time.sleep(0.2)
        alive = [name for name, p in started.items() if _running(p)]
        assert alive == [], f"left running after the stage was killed: {alive}"
    finally:
        for p in pids.iterdir():
            try:
                os.kill(int(p.read_text()), signal.SIGKILL)
            except (OSError, ValueError):
                pass
