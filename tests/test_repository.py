"""The repository describes the present: no development history in tracked files, nothing outside it cited."""

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

HISTORY = re.compile(r"\b(?:session|sessions)\s+[0-9]+|\bissues?\s+#?[0-9]+", re.I)
"""A development session or an internal issue by number (the word, whitespace, a number; "#" allowed for issues)."""
OUTSIDE = re.compile(r"\.\./shared\b")
"""A path to the workplace's shared folder, which is not part of the repository."""


def tracked_text_files() -> list[Path]:
    """Every file git tracks (or would add) that reads as UTF-8 text."""
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout.splitlines()
    files = []
    for name in out:
        p = ROOT / name
        if not p.is_file() or p.suffix in (".parquet", ".npz", ".pt", ".png", ".gif"):
            continue
        try:
            p.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        files.append(p)
    return files


def offending_lines(pattern: re.Pattern[str], files: list[Path]) -> list[str]:
    """'file:line: text' of every match of ``pattern`` in ``files``."""
    hits = []
    for p in files:
        for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1):
            m = pattern.search(line)
            if m:
                name = p.relative_to(ROOT) if p.is_relative_to(ROOT) else p.name
                hits.append(f"{name}:{i}: {m.group(0)!r}")
    return hits


@pytest.fixture(scope="module")
def files() -> list[Path]:
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    return tracked_text_files()


def test_no_tracked_file_names_a_development_session_or_an_issue_number(files):
    assert len(files) > 50  # the scan sees the repository, the committed report included
    assert any(p.name == "index.html" and p.parent.name == "report" for p in files)
    assert offending_lines(HISTORY, files) == []


def test_no_tracked_file_cites_the_shared_folder(files):
    assert offending_lines(OUTSIDE, files) == []


def test_the_patterns_catch_what_they_are_for(tmp_path):
    page = tmp_path / "p.md"
    page.write_text("fine: scope=\"session\", a session of work, issue tracker\nbad: measured in " + "Session" + " 12\n"
                    "bad: see " + "issue" + " #13\nbad: ../" + "shared/DESIGN.md\n")
    hist = [h.split(": ", 1)[1] for h in offending_lines(HISTORY, [page])]
    assert hist == ["'" + "Session" + " 12'", "'" + "issue" + " #13'"]
    assert len(offending_lines(OUTSIDE, [page])) == 1


def test_no_file_name_carries_a_session_number(files):
    assert [str(p.relative_to(ROOT)) for p in files if re.search(r"session[-_]?[0-9]+", p.name, re.I)] == []
