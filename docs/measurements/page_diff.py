"""The text lines that differ between two rendered pages, e.g. a committed stage page and a rebuild's.

    python docs/measurements/page_diff.py OLD.html NEW.html

Tags, scripts, styles and inline images are dropped, and so are tqdm progress lines; /tmp/repN paths read as one
path. What is left differing is what a rebuild printed otherwise (on an equal result: the wall times only).
"""

from __future__ import annotations

import difflib
import html
import re
import sys


def lines(path: str) -> list[str]:
    """The page's non-empty text lines, tags and progress bars removed."""
    t = open(path).read()
    t = re.sub(r"<(script|style)[^>]*>.*?</\1>", "", t, flags=re.S)
    t = re.sub(r'src="data:[^"]*"', "", t)
    t = html.unescape(re.sub("<[^>]+>", "\n", t))
    return [re.sub(r"/tmp/rep\d+", "/tmp/REP", l.strip()) for l in t.splitlines() if l.strip() and "%|" not in l]

a, b = lines(sys.argv[1]), lines(sys.argv[2])
d = [l for l in difflib.unified_diff(a, b, lineterm="", n=0) if l[:1] in "+-" and not l.startswith(("+++", "---"))]
print(f"{sys.argv[2]}: {len(a)} vs {len(b)} lines, {len(d)} differing")
for l in d[:40]:
    print("  ", l[:200])
