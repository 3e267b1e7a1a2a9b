"""File and provenance helpers: atomic writes, file hashes, the git commit of the code."""

from __future__ import annotations

import hashlib
import os
import subprocess
from collections.abc import Callable
from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parents[1]


def atomic_write(path: str | Path, writer: Callable[[Path], object]) -> Path:
    """Call ``writer(tmp)`` and rename ``tmp`` to ``path`` only if it returned normally.

    ``tmp`` is a hidden file in the same folder (so the rename is atomic) and keeps ``path``'s
    suffix (writers that pick the format from it, or append it, still work). On failure ``tmp`` is
    removed and ``path`` is left as it was. The parent folder is created. Returns ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    try:
        writer(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_write`)."""
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding=encoding))


def file_hash(path: str | Path) -> str:
    """sha256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def git_commit(short: bool = False, dirty_check: bool = True) -> str:
    """The commit of the repository holding this package ('unknown' without git).

    ``short``: its first 10 hex digits. ``dirty_check``: append ' (with uncommitted changes)' when
    tracked files differ from it, except under the top-level ``report/`` (the rendered report is a
    run's own output, not a change to what it was built from).
    """
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                             cwd=_PACKAGE_DIR).stdout.strip()
        dirty = ""
        if dirty_check:
            dirty = subprocess.run(["git", "--no-optional-locks", "status", "--porcelain", "--untracked-files=no",
                                    "--", ":(top)", ":(top,exclude)report"],
                                   capture_output=True, text=True, cwd=_PACKAGE_DIR).stdout.strip()
        return (out[:10] if short else out) + (" (with uncommitted changes)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
