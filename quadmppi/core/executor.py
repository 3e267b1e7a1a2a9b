"""Where independent tasks run: in this process (``serial``), in forked workers (``processes``) or on Ray (``ray``).

The tasks are evaluation setups, sweep points, dataset episodes or report GIFs.

An executor maps a function over items (one Table 1 setup each in
:func:`~quadmppi.evaluation.runner.run_table`) and hands every result back to the caller, in item order,
in this process. All give bit-identical results for the same seeds: a task computes exactly what it
would compute here, and a Ray task first takes on this process's numeric settings (torch's intra-op
thread count and the flush-subnormals flag: :func:`numeric_settings`), because the thread count
changes how torch's kernels split their sums (``core/threads.py``).

``processes``: ``workers`` forked processes of this one (default: the cores it may use), each task on
``threads_per_task`` torch threads (default 1, so that the workers do not contend for cores), taken by
whichever worker is free. Fork shares what this process holds (the function, its closures, loaded
modules) without pickling; only results travel back. Linux and macOS only (``fork``).

``ray``: each item is one Ray task reserving ``cpus_per_task`` CPUs and running torch with
``threads_per_task`` threads (default: this process's thread count, so the numbers equal serial's).
``ray.init()`` without an address starts a local Ray on this machine (``num_cpus`` CPUs, default all);
an ``address`` (or the ``RAY_ADDRESS`` environment variable, e.g. ``127.0.0.1:6379`` or ``auto``)
connects to a running cluster started with ``ray start --head``. The nodes must have the same
environment (this project installed from ``environment.lock``); a task changes into the driver's
working directory where that exists on its node, so relative paths (``models/``) mean the same on one
machine or on a shared filesystem.

Failures: a task that raises is reported with its label (the setup) and the other tasks still run to
the end; then :class:`TasksFailed` is raised, listing every failed task, holding the results of the
others (``results``, None where failed) — those were already handed to ``on_result``. The serial
executor does the same with ``keep_going=True``; by default it stops at the first error (today's
behaviour) and re-raises it unchanged, with a note naming the task.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from types import ModuleType
from typing import Any, TypeVar

from quadmppi.core import isa
from quadmppi.core.errors import ConfigError
from quadmppi.core.threads import available_cores

T = TypeVar("T")
R = TypeVar("R")

EXECUTORS = ("serial", "processes", "ray")
"""The executor names :func:`get_executor` accepts."""
ADDRESS_ENV = "RAY_ADDRESS"
"""The environment variable naming a running Ray cluster (Ray's own)."""
FORWARDED_ENV = ("OMP_WAIT_POLICY", "MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_",
                 "QUADMPPI_THREADS")
"""Variables of this process that a local Ray's workers get too (Makefile's ENVVARS: set before torch starts);
the SIMD pins of :data:`quadmppi.core.isa.PINS` go to a cluster's workers as well."""


def worker_env(environ: Mapping[str, str], local: bool) -> dict[str, str]:
    """The variables of ``environ`` that Ray's workers get.

    :data:`FORWARDED_ENV` on a local Ray, and on any Ray the SIMD pins (:data:`quadmppi.core.isa.PINS`: they decide
    results, so a cluster's workers need them too).
    """
    names = (*FORWARDED_ENV, *isa.PINS) if local else tuple(isa.PINS)
    return {k: environ[k] for k in names if k in environ}


@dataclass(frozen=True)
class TaskFailure:
    """One task that raised."""

    index: int
    label: str
    error: str
    """``ExceptionType: message``."""
    traceback: str


class TasksFailed(RuntimeError):
    """Some tasks raised; the others completed. ``failures`` names each, ``results`` holds the rest."""

    def __init__(self, failures: Sequence[TaskFailure], results: list[Any]) -> None:
        """Message: how many failed, then one line per failed task (its label and error)."""
        self.failures = list(failures)
        self.results = results
        lines = [f"  {f.label}: {f.error}" for f in self.failures]
        super().__init__(f"{len(self.failures)} of {len(results)} tasks failed (the others completed):\n"
                         + "\n".join(lines))

    @property
    def labels(self) -> list[str]:
        """The labels of the failed tasks."""
        return [f.label for f in self.failures]


def numeric_settings() -> dict[str, Any]:
    """This process's torch settings that change results: intra-op threads and the flush-subnormals flag."""
    import torch

    return {"threads": torch.get_num_threads(),
            # torch has no getter for the flag: 1e-39 (a subnormal) reads 0 when flushing is on
            "flush_denormal": torch.tensor([1e-37]).mul_(0.01).item() == 0.0}


def torch_threads() -> int:
    """The intra-op thread count of torch in this process."""
    import torch

    return torch.get_num_threads()


def apply_numeric_settings(settings: dict[str, Any]) -> None:
    """Take on settings from :func:`numeric_settings` (in a worker, before the task)."""
    import torch

    torch.set_num_threads(int(settings["threads"]))
    torch.set_flush_denormal(bool(settings["flush_denormal"]))


def _labels(items: Sequence[Any], labels: Sequence[str] | None) -> list[str]:
    if labels is None:
        return [str(it) for it in items]
    if len(labels) != len(items):
        raise ConfigError(f"{len(labels)} labels given for {len(items)} items; give one label per item")
    return [str(x) for x in labels]


def start_order(n: int, cost: Sequence[float] | None = None) -> list[int]:
    """The order to start ``n`` tasks in: costliest first (ties and ``cost`` None: item order)."""
    if cost is None:
        return list(range(n))
    cost = list(cost)
    if len(cost) != n or not all(isinstance(c, int | float) and not isinstance(c, bool) and c == c for c in cost):
        raise ConfigError(f"cost must hold one number per item ({n}); got {cost!r}")
    return sorted(range(n), key=lambda i: -cost[i])


def _failure(index: int, label: str, exc: BaseException) -> TaskFailure:
    tb = "".join(traceback.format_exception(exc))
    return TaskFailure(index, label, f"{type(exc).__name__}: {exc}".strip(), tb)


class Executor:
    """Runs ``fn`` over items; subclasses say where. Use as a context manager to release what it started."""

    name = "base"

    def map(self, fn: Callable[[T], R], items: Sequence[T], labels: Sequence[str] | None = None,
            on_result: Callable[[int, R], None] | None = None, cost: Sequence[float] | None = None) -> list[R]:
        """``[fn(item) for item in items]``; each result also goes to ``on_result(index, result)`` when it is done.

        ``on_result`` is called in item order by the serial and Ray executors and as the tasks finish by
        ``processes`` (a progress display then moves with the work); the returned list is in item order.

        ``cost``: an estimate of each task's cost (any unit). Executors that run tasks side by side start
        the costliest first (longest-processing-time order: a short task, not a long one, ends the map
        while the other workers idle); results still come in item order. Serial ignores it.
        """
        raise NotImplementedError

    def task_settings(self) -> dict[str, Any]:
        """The numeric settings (:func:`numeric_settings`) a task runs under here: part of a cached result's key."""
        return numeric_settings()

    def close(self) -> None:
        """Release what this executor started (nothing for serial)."""

    def __enter__(self) -> Executor:
        """The executor itself."""
        return self

    def __exit__(self, *exc: object) -> None:
        """:meth:`close`."""
        self.close()


class SerialExecutor(Executor):
    """Every task in this process, one after the other (today's behaviour).

    ``keep_going=False``: the first error propagates unchanged (with a note naming its task);
    ``True``: every task runs, then :class:`TasksFailed`.
    """

    name = "serial"

    def __init__(self, keep_going: bool = False) -> None:
        """See the class."""
        self.keep_going = keep_going

    def map(self, fn: Callable[[T], R], items: Sequence[T], labels: Sequence[str] | None = None,
            on_result: Callable[[int, R], None] | None = None, cost: Sequence[float] | None = None) -> list[R]:
        """See :meth:`Executor.map` (``cost`` is not used: one task at a time, in item order)."""
        names = _labels(items, labels)
        results: list[Any] = []
        failures = []
        for i, item in enumerate(items):
            try:
                r = fn(item)
            except Exception as exc:
                if not self.keep_going:
                    exc.add_note(f"(in task {names[i]!r})")
                    raise
                failures.append(_failure(i, names[i], exc))
                results.append(None)
                continue
            results.append(r)
            if on_result is not None:
                on_result(i, r)
        if failures:
            raise TasksFailed(failures, results)
        return results


def _run_in_worker(fn: Callable[[T], R], item: T, settings: dict[str, Any], cwd: str) -> R:
    """A Ray task's body: the driver's numeric settings and working directory, then ``fn(item)``."""
    if os.path.isdir(cwd):
        os.chdir(cwd)
    apply_numeric_settings(settings)
    return fn(item)


_FORKED: tuple[Callable[[Any], Any], Sequence[Any], dict[str, Any]] | None = None
"""The job of the forked pool being run: (fn, items, numeric settings); its workers inherit it by fork."""


def _forked_task(index: int) -> object:
    """A forked worker's task: item ``index`` of the inherited job, under the job's numeric settings."""
    assert _FORKED is not None, "a forked task ran outside ProcessExecutor.map"
    fn, items, settings = _FORKED
    apply_numeric_settings(settings)
    return fn(items[index])


def die_with_parent(parent: int) -> None:
    """A forked worker's initializer: the kernel kills it when the process that forked it dies (Linux).

    A stage killed hard (``kill -9`` of ``make report``'s process group) takes its notebook's kernel with it; without
    this its evaluation workers would run on as orphans, both cores busy, with nobody to receive their results. A worker
    whose parent is already gone exits at once. Elsewhere than Linux it only checks the parent.
    """
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL))
        except (OSError, AttributeError):  # no prctl in this libc: the check below still runs
            pass
    if os.getppid() != parent:
        os._exit(1)


PR_SET_PDEATHSIG = 1
"""Linux's prctl option: the signal a process gets when the thread that forked it exits."""


class ProcessExecutor(Executor):
    """Each item a task in a pool of ``workers`` forked processes with ``threads_per_task`` torch threads.

    ``workers`` None: the cores this process may use (at most one per item). A task's results equal
    the serial executor's at the same thread count (``SerialExecutor`` in a process with
    ``threads_per_task`` threads). Failures as for Ray: the other tasks complete, then
    :class:`TasksFailed`. A worker that dies (a crash, a signal) breaks the pool: its task and every task
    not yet finished fail (named, ``BrokenProcessPool``), the finished ones are kept.
    Ctrl-C stops the workers and propagates. ``timeout_s``: a limit on one :meth:`map` call, as for Ray.
    """

    name = "processes"

    def __init__(self, workers: int | None = None, threads_per_task: int = 1, timeout_s: float | None = None) -> None:
        """See the class."""
        for what, v, none in (("workers", workers, " (or None: the cores)"),
                              ("threads_per_task", threads_per_task, "")):
            if (v is not None or not none) and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise ConfigError(f"{what}={v!r} must be an integer ≥ 1{none}")
        if timeout_s is not None and (isinstance(timeout_s, bool) or not isinstance(timeout_s, int | float)
                                      or not timeout_s > 0):
            raise ConfigError(f"timeout_s={timeout_s!r} must be a number of seconds > 0 (or None: no limit)")
        self.workers = workers
        self.threads_per_task = threads_per_task
        self.timeout_s = timeout_s

    def task_settings(self) -> dict[str, Any]:
        """This process's numeric settings with ``threads_per_task`` threads."""
        return {**numeric_settings(), "threads": self.threads_per_task}

    def map(self, fn: Callable[[T], R], items: Sequence[T], labels: Sequence[str] | None = None,
            on_result: Callable[[int, R], None] | None = None, cost: Sequence[float] | None = None) -> list[R]:
        """See :meth:`Executor.map`; ``on_result`` is called as the workers finish, the list is in item order."""
        import multiprocessing as mp
        from concurrent.futures import TimeoutError as FutureTimeout
        from concurrent.futures import as_completed

        global _FORKED
        names = _labels(items, labels)
        if not items:
            return []
        if _FORKED is not None:
            raise ConfigError("ProcessExecutor.map called inside a forked task; nest no pools (use 'serial' there)")
        settings = self.task_settings()
        n = min(self.workers or available_cores(), len(items))
        _FORKED = (fn, list(items), settings)
        pool = ProcessPoolExecutor(n, mp_context=mp.get_context("fork"), initializer=die_with_parent,
                                   initargs=(os.getpid(),))
        results: list[Any] = [None] * len(items)
        failures = []
        deadline = None if self.timeout_s is None else time.monotonic() + self.timeout_s
        try:
            futures: list[Any] = [None] * len(items)
            for i in start_order(len(items), cost):
                futures[i] = pool.submit(_forked_task, i)
            index = {fut: i for i, fut in enumerate(futures)}
            handled: set[int] = set()

            def take(fut: Future) -> None:
                i = index[fut]
                handled.add(i)
                try:
                    r = fut.result()
                except Exception as exc:  # the task's own exception, or BrokenProcessPool if its worker died
                    failures.append(_failure(i, names[i], exc))
                    return
                results[i] = r
                if on_result is not None:
                    on_result(i, r)

            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                for fut in as_completed(futures, timeout=left):
                    take(fut)
            except FutureTimeout:  # what finished counts; every other task fails and the workers are stopped
                for fut in futures:
                    if index[fut] not in handled and fut.done() and not fut.cancelled() and fut.exception() is None:
                        take(fut)
                _stop_workers(pool)
                failures.extend(TaskFailure(i, names[i], f"not done within timeout_s={self.timeout_s:g} s (of the "
                                            "whole map); cancelled", "") for i in range(len(items)) if i not in handled)
            failures.sort(key=lambda f: f.index)
        except BaseException:  # Ctrl-C, or an error in on_result: no worker outlives the call
            _stop_workers(pool)
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
            _FORKED = None
        if failures:
            raise TasksFailed(failures, results)
        return results


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Terminate a ProcessPoolExecutor's worker processes (Python 3.11 has no public call for it)."""
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        if proc.is_alive():
            proc.terminate()


class RayExecutor(Executor):
    """Each item one Ray task with ``cpus_per_task`` CPUs and ``threads_per_task`` torch threads.

    ``address``: a running cluster (default ``$RAY_ADDRESS``; neither: a local Ray with ``num_cpus``
    CPUs, started on first use and shut down by :meth:`close`). A Ray that is already initialised in
    this process is used as it is (and left running). ``threads_per_task`` None: this process's thread
    count when :meth:`map` is called (bit-identical to serial); ``cpus_per_task`` None: the thread count.
    ``timeout_s``: a limit on one :meth:`map` call; tasks not done by then are cancelled and reported as
    failed (None: no limit).
    """

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None, cpus_per_task: float | None = None,
                 threads_per_task: int | None = None, init_kwargs: dict[str, Any] | None = None,
                 timeout_s: float | None = None) -> None:
        """See the class."""
        if timeout_s is not None and (isinstance(timeout_s, bool) or not isinstance(timeout_s, int | float)
                                      or not timeout_s > 0):
            raise ConfigError(f"timeout_s={timeout_s!r} must be a number of seconds > 0 (or None: no limit)")
        self.timeout_s = timeout_s
        for what, v in (("num_cpus", num_cpus), ("threads_per_task", threads_per_task)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise ConfigError(f"{what}={v!r} must be an integer ≥ 1 (or None)")
        if cpus_per_task is not None and (isinstance(cpus_per_task, bool)
                                          or not isinstance(cpus_per_task, int | float) or not cpus_per_task > 0):
            raise ConfigError(f"cpus_per_task={cpus_per_task!r} must be a number > 0 (or None: the thread count)")
        if address is not None and not (isinstance(address, str) and address.strip()):
            raise ConfigError(f"address={address!r} must be a Ray address such as '127.0.0.1:6379' or 'auto' "
                              f"(or None: ${ADDRESS_ENV}, else a local Ray)")
        self.address = address or os.environ.get(ADDRESS_ENV) or None
        if self.address and num_cpus is not None:
            raise ConfigError(f"num_cpus={num_cpus!r} is for a local Ray only; with a cluster address "
                              f"({self.address!r}, from address or ${ADDRESS_ENV}) its nodes' CPUs count")
        self.num_cpus = num_cpus
        self.cpus_per_task = cpus_per_task
        self.threads_per_task = threads_per_task
        self.init_kwargs = dict(init_kwargs or {})
        self._started = False

    def start(self) -> ModuleType:
        """Initialise Ray unless it is (see the class); return the ``ray`` module."""
        try:
            import ray
        except ImportError as e:  # pragma: no cover - ray is in environment.lock
            raise ConfigError("executor='ray' needs the ray package (pinned in environment.lock): "
                              "pip install -r environment.lock") from e
        if not ray.is_initialized():
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True, **self.init_kwargs}
            kw["address"] = self.address or "local"  # 'local': a new Ray, never one a `ray start` left here
            if not self.address:
                # at least this process's thread count, so that a default task fits on a 1-core machine
                kw["num_cpus"] = self.num_cpus or max(available_cores(), torch_threads())
            env = worker_env(os.environ, local=not self.address)
            if env:
                kw.setdefault("runtime_env", {"env_vars": env})
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # nothing leaves the machine
            ray.init(**kw)
            self._started = True
        return ray

    def task_settings(self) -> dict[str, Any]:
        """This process's numeric settings, with ``threads_per_task`` threads where it is set."""
        settings = numeric_settings()
        if self.threads_per_task is not None:
            settings["threads"] = self.threads_per_task
        return settings

    def map(self, fn: Callable[[T], R], items: Sequence[T], labels: Sequence[str] | None = None,
            on_result: Callable[[int, R], None] | None = None, cost: Sequence[float] | None = None) -> list[R]:
        """See :meth:`Executor.map`; every task is submitted first (costliest first), results come in item order."""
        names = _labels(items, labels)
        if not items:
            return []
        ray = self.start()
        settings = self.task_settings()
        cpus = float(self.cpus_per_task if self.cpus_per_task is not None else settings["threads"])
        biggest = max((n["Resources"].get("CPU", 0.0) for n in ray.nodes() if n.get("Alive")), default=0.0)
        if cpus > biggest:  # such a task would wait for ever
            raise ConfigError(f"cpus_per_task={cpus:g} is more than any Ray node has (largest: {biggest:g} CPUs); "
                              f"give cpus_per_task ≤ {biggest:g} (and threads_per_task to match)")
        remote = ray.remote(num_cpus=cpus, max_retries=0)(_run_in_worker)
        fn_ref = ray.put(fn)  # one copy of the function (and what it closes over) for all tasks
        cwd = os.getcwd()
        refs: list[Any] = [None] * len(items)
        for i in start_order(len(items), cost):
            refs[i] = remote.options(name=f"quadmppi:{names[i]}"[:100]).remote(fn_ref, items[i], settings, cwd)
        results: list[Any] = []
        failures = []
        deadline = None if self.timeout_s is None else time.monotonic() + self.timeout_s
        for i, ref in enumerate(refs):
            try:
                r = ray.get(ref, timeout=None if deadline is None else max(0.0, deadline - time.monotonic()))
            except ray.exceptions.GetTimeoutError:
                ray.cancel(ref, force=True)
                failures.append(TaskFailure(i, names[i], f"not done within timeout_s={self.timeout_s:g} s "
                                            "(of the whole map); cancelled", ""))
                results.append(None)
                continue
            except Exception as exc:  # RayTaskError (the task's own exception as its cause) or a lost worker
                cause = getattr(exc, "cause", None)
                failures.append(_failure(i, names[i], cause if isinstance(cause, BaseException) else exc))
                results.append(None)
                continue
            results.append(r)
            if on_result is not None:
                on_result(i, r)
        if failures:
            raise TasksFailed(failures, results)
        return results

    def close(self) -> None:
        """Shut down the Ray this executor started (a cluster's nodes stay; this driver disconnects)."""
        if self._started:
            import ray

            ray.shutdown()
            self._started = False


@contextlib.contextmanager
def using_executor(executor: str | Executor | None = "serial") -> Iterator[Executor]:
    """:func:`get_executor` for a block: an executor made here from its name is closed at the end, one given is not."""
    ex = get_executor(executor)
    try:
        yield ex
    finally:
        if ex is not executor:
            ex.close()


def get_executor(executor: str | Executor | None = "serial", address: str | None = None) -> Executor:
    """An executor from its name (``EXECUTORS``) or itself; ``address`` only for 'ray'.

    ``None`` or ``''`` mean 'serial'. Raises ConfigError naming a bad name and the allowed ones.
    """
    if isinstance(executor, Executor):
        return executor
    name = "serial" if executor in (None, "") else executor
    if name == "serial":
        if address:
            raise ConfigError(f"address={address!r} is only for executor='ray' (executor={name!r})")
        return SerialExecutor()
    if name == "processes":
        if address:
            raise ConfigError(f"address={address!r} is only for executor='ray' (executor={name!r})")
        return ProcessExecutor()
    if name == "ray":
        return RayExecutor(address=address)
    raise ConfigError(f"executor={executor!r} unknown; allowed: {EXECUTORS} or an Executor instance")

