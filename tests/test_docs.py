"""The documentation stays true to the tree: the layout names every subpackage and notebook, the README stays
short, and every relative link points at a file that exists."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DESIGN = ROOT / "docs" / "design.md"
BUILT = {ROOT / "report" / "headline.png"}
"""Files a link may point at although they are not committed: the build writes them."""

_HEADING = re.compile(r"^(#+)\s+(.*?)\s*$")
_FENCE = re.compile(r"^```.*?^```", re.S | re.M)
_CODE = re.compile(r"`[^`\n]*`")
_LINK = re.compile(r"!?\[[^\]\n]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def section(text: str, title: str) -> str:
    """The body of the first heading whose title (after an optional number such as '3.1') is ``title``, up to the
    next heading of the same or a higher level."""
    lines = text.splitlines()
    for i, line in enumerate(lines):
        m = _HEADING.match(line)
        if m and re.fullmatch(rf"(?:[\d.]+\s+)?{re.escape(title)}", m.group(2)):
            level, body = len(m.group(1)), []
            for rest in lines[i + 1:]:
                h = _HEADING.match(rest)
                if h and len(h.group(1)) <= level and not rest.startswith("#!"):
                    break
                body.append(rest)
            return "\n".join(body)
    raise AssertionError(f"no heading {title!r} in the text")


def missing_from_layout(layout: str, root: Path = ROOT) -> list[str]:
    """Subpackages of quadmppi/ (folders with an ``__init__.py``) and notebooks that ``layout`` does not name."""
    subpackages = sorted(p.name for p in (root / "quadmppi").iterdir() if (p / "__init__.py").is_file())
    notebooks = sorted(p.stem for p in (root / "notebooks").glob("*.ipynb"))
    out = [f"quadmppi/{s}/" for s in subpackages if not re.search(rf"(?<![\w/]){re.escape(s)}/", layout)]
    out += [f"notebooks/{n}.ipynb" for n in notebooks if not re.search(rf"(?<![\w]){re.escape(n)}(?![\w])", layout)]
    return out


def relative_links(path: Path) -> list[str]:
    """The link targets of a Markdown file that are neither web addresses nor in-page anchors, without their
    fragments; code blocks and inline code are not read."""
    text = _CODE.sub("", _FENCE.sub("", path.read_text(encoding="utf-8")))
    out = []
    for target in _LINK.findall(text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I) or target.startswith("#"):
            continue  # http(s):, mailto: and the like; anchors within the page
        out.append(target.split("#", 1)[0])
    return out


def test_the_layout_names_every_subpackage_and_notebook():
    missing = missing_from_layout(section(DESIGN.read_text(encoding="utf-8"), "Layout"))
    assert not missing, f"docs/design.md's Layout section does not name {missing}"


def test_the_layout_check_catches_a_missing_line():
    layout = section(DESIGN.read_text(encoding="utf-8"), "Layout")
    cut = "\n".join(line for line in layout.splitlines() if "tune/" not in line)
    assert missing_from_layout(cut) == ["quadmppi/tune/"]
    cut = "\n".join(line for line in layout.splitlines() if "05_real_flights" not in line)
    assert missing_from_layout(cut) == ["notebooks/05_real_flights.ipynb"]


def test_the_readme_is_short_and_holds_the_two_commands():
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 150, f"README.md has {len(text.splitlines())} lines (at most 150)"
    for command in ("make report", "make test"):
        assert command in text, f"README.md does not contain {command!r}"


@pytest.mark.parametrize("doc", [README, *sorted((ROOT / "docs").glob("*.md"))], ids=lambda p: p.name)
def test_every_relative_link_points_at_a_file(doc: Path):
    broken = []
    for target in relative_links(doc):
        resolved = (doc.parent / target).resolve() if target else doc
        if resolved not in BUILT and not resolved.exists():
            broken.append(target)
    assert not broken, f"{doc.relative_to(ROOT)} links to missing files: {broken}"


def test_the_link_reader_skips_web_addresses_anchors_and_code(tmp_path: Path):
    doc = tmp_path / "x.md"
    doc.write_text("[a](docs/a.md#part) ![b](b.png) [c](https://x.org) [d](#top) `[e](e.md)`\n"
                   "```\n[f](f.md)\n```\n", encoding="utf-8")
    assert relative_links(doc) == ["docs/a.md", "b.png"]
