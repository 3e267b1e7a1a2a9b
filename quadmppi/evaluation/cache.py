"""Per-setup results of the evaluation, kept so that a rebuild flies only the setups whose inputs changed.

:func:`~quadmppi.evaluation.runner.run_tables` with a :class:`SetupCache` reads a setup's episodes back
instead of flying them when the setup's *key* is unchanged. The key is a sha256 over everything the setup's
numbers depend on:

- the setup (physics, model, controller, Q preset), the task set, its episode count and seeds;
- the MPPI configuration, device, compile flag, duration cap and whether a trace is kept;
- the bytes of every file it reads: the files ``inputs(setup)`` names (its checkpoint, its dataset) and, for a
  searched row, the search result;
- the source of every module the evaluation runs (:data:`SOURCE_PACKAGES`), the versions of the numerical
  libraries (:data:`LIBRARIES`), the SIMD levels NumPy and torch dispatch to and the SIMD pins in the environment
  (``core.isa``), the CPU model and core count (the read-back wall times are that machine's), and the numeric
  settings a task runs under (threads, flush-subnormals: ``Executor.task_settings``).

A world registered from outside the package (``sim.register_world``) is keyed by its physics entry's ``repr``, not
by its source: after changing such a world's code, delete the folder. The model a setup flies must be what
``inputs(setup)`` names (notebook 03: ``learning.checkpoints.get_model`` and ``model_inputs``). Entries are pickles
written by this package on this machine; do not read a folder from elsewhere.

What is read back is what was flown, pickled: the per-episode frame, the wall time, the task columns and the
trace, so the tables are bit-identical to a build from scratch (``tests/test_eval_cache.py``). An entry stores
its key's parts and is used only if they equal the ones asked for; an unreadable entry is flown again.
Entries are never removed (``make clean`` removes the folder with the other results).
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from quadmppi.core.io import atomic_write, file_hash

Entry = tuple  # what run_tables stores: (episodes frame, wall s, task columns, trace or None)

PACKAGE_DIR = Path(__file__).resolve().parents[1]
SOURCE_PACKAGES = ("core", "sim", "tasks", "data", "control", "evaluation", "models", "learning")
"""The subpackages of ``quadmppi`` an evaluation runs; their ``.py`` files, the package's ``__init__.py`` and its
``assets`` are hashed into every key, but for :data:`NOT_EVALUATED`."""
NOT_EVALUATED = ("evaluation/closed_loop.py",)
"""Modules of those subpackages that no evaluation imports: notebook 06's driver (tested: nothing else imports it)."""
LIBRARIES = ("torch", "numpy", "scipy", "pandas", "pybullet", "crazyflow", "jax", "jaxlib", "mujoco", "mujoco-mjx")
"""Distributions whose version is part of every key (one that is not installed counts as absent)."""
FORMAT = 1
"""The entry layout; a new one invalidates every entry."""


@lru_cache(maxsize=8)
def source_hash(root: Path = PACKAGE_DIR) -> str:
    """sha256 over the relative paths and bytes of the evaluation's source under ``root`` (once per process)."""
    files = [root / "__init__.py", *sorted((root / "assets").glob("*"))]
    for pkg in SOURCE_PACKAGES:
        files += sorted(f for f in (root / pkg).glob("*.py") if f"{pkg}/{f.name}" not in NOT_EVALUATED)
    h = hashlib.sha256()
    for f in files:
        if f.is_file():
            h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def library_versions() -> dict[str, str | None]:
    """The installed version of each of :data:`LIBRARIES` (None: not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    out: dict[str, str | None] = {}
    for name in LIBRARIES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


_HASHES: dict[tuple[str, int, int, int, int], str] = {}


def input_hash(path: str | Path) -> str | None:
    """sha256 of a file (None: it does not exist), remembered per (path, size, mtime, ctime, inode) in a process."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        return None
    k = (str(p.resolve()), st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino)
    if k not in _HASHES:
        _HASHES[k] = file_hash(p)
    return _HASHES[k]


def _no_inputs(setup: object) -> Sequence[Path]:
    return ()


@lru_cache(maxsize=1)
def machine() -> dict[str, object]:
    """The CPU model (``/proc/cpuinfo``'s, else ``platform.processor()``) and the cores this process may use."""
    import platform

    from quadmppi.core.threads import available_cores

    model = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": model, "cores": available_cores()}


def simd() -> dict[str, object]:
    """The SIMD levels NumPy and torch dispatch to here, and the SIMD pins set in the environment."""
    from quadmppi.core import isa

    return {**isa.in_use(), "pins": {k: os.environ.get(k) for k in sorted(isa.PINS)}}


@dataclass(frozen=True)
class SetupCache:
    """A folder of per-setup evaluation results (see the module docstring).

    ``directory``: where the entries live (created on the first write). ``inputs(setup)``: the files a setup
    reads besides the source (its checkpoint, its dataset; ``learning.checkpoints.model_inputs`` for notebook
    03's models). ``source_root``: the package whose source is hashed (tests point it elsewhere).
    """

    directory: Path
    inputs: Callable[[object], Sequence[Path]] = _no_inputs
    source_root: Path = field(default=PACKAGE_DIR)

    def key_parts(self, setup: object, settings: dict[str, Any], **run: object) -> dict[str, Any]:
        """Everything a setup's numbers depend on, as plain data: ``run`` holds the evaluation's own arguments."""
        from dataclasses import asdict

        from quadmppi.sim import get_physics

        files = {str(p): input_hash(p) for p in self.inputs(setup)}
        physics = getattr(setup, "physics", None)
        return {"format": FORMAT, "setup": asdict(setup), "run": run, "inputs": files,
                "physics": None if physics is None else repr(get_physics(physics)),
                "source": source_hash(Path(self.source_root)), "libraries": library_versions(), "simd": simd(),
                "machine": machine(), "settings": settings}

    @staticmethod
    def key(parts: dict[str, Any]) -> str:
        """The sha256 of the parts' canonical JSON."""
        text = json.dumps(parts, sort_keys=True, default=repr)
        return hashlib.sha256(text.encode()).hexdigest()

    def path(self, parts: dict[str, Any]) -> Path:
        """The entry's file for these parts."""
        return Path(self.directory) / f"{self.key(parts)}.pkl"

    def get(self, parts: dict[str, Any]) -> Entry | None:
        """The stored value for these parts, or None (no entry, an unreadable one, or one stored for other parts)."""
        path = self.path(parts)
        if not path.is_file():
            return None
        try:
            with open(path, "rb") as f:
                entry = pickle.load(f)
        except Exception:  # a truncated or foreign file: fly the setup again (and overwrite it)
            return None
        canon = json.loads(json.dumps(parts, sort_keys=True, default=repr))
        if not isinstance(entry, dict) or entry.get("parts") != canon:
            return None
        return entry["value"]

    def put(self, parts: dict[str, Any], value: Entry) -> Path | None:
        """Store ``value`` for these parts (atomically: a reader never sees half an entry).

        Best effort: a folder that cannot be written (a full disk, no permission) costs the cache, not the
        evaluation — a progress line says so and None is returned.
        """
        from quadmppi.core.progress import progress_line

        canon = json.loads(json.dumps(parts, sort_keys=True, default=repr))

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as f:
                pickle.dump({"parts": canon, "value": value}, f, protocol=pickle.HIGHEST_PROTOCOL)

        try:
            os.makedirs(self.directory, exist_ok=True)
            return atomic_write(self.path(parts), write)
        except OSError as exc:
            progress_line(f"cache: not stored ({exc}); the result stands, the next build flies this setup again")
            return None
