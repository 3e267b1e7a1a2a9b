"""File and provenance helpers: atomic writes, file hashes, the git commit of the code."""

from __future__ import annotations

import errno
import hashlib
import os
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parents[1]


class ArtifactWriteError(OSError):
    """An artifact could not be written (folder not writable, disk full, …); the target is unchanged."""


def _write_failure(path: Path, exc: BaseException) -> ArtifactWriteError:
    """The error a user sees when writing ``path`` failed with ``exc``: what, why, what is left."""
    code = getattr(exc, "errno", None)
    if code == errno.ENOSPC or "unexpected pos" in str(exc):  # torch's zip writer on a full disk
        why = "the disk is full"
        try:
            why += f" ({shutil.disk_usage(path.parent).free / 1e6:.1f} MB free in {path.parent})"
        except OSError:
            pass
    elif code in (errno.EACCES, errno.EPERM, errno.EROFS):
        why = f"the folder {path.parent} is not writable"
    elif isinstance(exc, FileExistsError | NotADirectoryError):
        why = f"a file, not a folder, stands where the folder {path.parent} should be"
    else:
        why = f"{type(exc).__name__}: {exc}"
    return ArtifactWriteError(code or errno.EIO, f"cannot write {path}: {why}; nothing was written "
                              f"({path.name} is unchanged) — free space or fix the folder, then rerun")


def atomic_write(path: str | Path, writer: Callable[[Path], object]) -> Path:
    """Call ``writer(tmp)`` and rename ``tmp`` to ``path`` only if it returned normally.

    ``tmp`` is a hidden file in the same folder (so the rename is atomic) and keeps ``path``'s
    suffix (writers that pick the format from it, or append it, still work). On failure ``tmp`` is
    removed and ``path`` is left as it was; an I/O failure (an unwritable folder, a full disk — also as
    torch's "unexpected pos" error) is raised as :class:`ArtifactWriteError` naming the file and the
    reason. The parent folder is created. Returns ``path``.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        writer(tmp)
        os.replace(tmp, path)
    except ArtifactWriteError:
        raise
    except OSError as exc:
        raise _write_failure(path, exc) from exc
    except RuntimeError as exc:
        if "unexpected pos" not in str(exc) and "write" not in str(exc).lower():
            raise
        raise _write_failure(path, exc) from exc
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
