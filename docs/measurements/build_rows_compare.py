"""Per-setup wall times of two notebook-03 runs (rendered HTML or executed notebook): ratio per row, totals by crash.

    python docs/measurements/build_rows_compare.py OLD.html NEW.(html|ipynb)

Rows are matched by (group, physics, controller, model, preset) in order of appearance; group 0 is Table 1's map,
1 the generalisation set, 2 the sweep (whose points share one key, so they pair in completion order). A row's time
includes its compiles (a cold cache makes the first row of each graph longer).
"""

from __future__ import annotations

import collections
import html
import json
import re
import sys

ROW = re.compile(r"(\S+)\s+(mppi|pid)\s+(\S+)\s+(\S+)\s+pos (\S+) m\s+rot (\S+) rad\s+crash (\S+)\s+(\d+\.\d) s$")


def rows(path: str) -> list[tuple[int, ...]]:
    """(group, physics, controller, model, preset, pos, rot, crash, wall_s) per printed setup line."""
    text = open(path).read()
    if path.endswith(".ipynb"):
        text = "".join("".join(o["text"]) for c in json.loads(text)["cells"] for o in c.get("outputs", [])
                       if o.get("name") == "stdout")
    else:
        text = html.unescape(re.sub("<[^>]+>", "", text))
    out, group = [], 0
    for line in text.splitlines():
        if line.startswith(("evaluation of", "generalisation set")):
            group += 1
        m = ROW.match(line.strip())
        if m:
            out.append((group, *m.groups()))
    return out


def main(old_path: str, new_path: str) -> None:
    """Print each matched row's times and ratio, then the totals of rows without, with some and with many crashes."""
    old, new = collections.defaultdict(list), collections.defaultdict(list)
    for r in rows(old_path):
        old[r[:5]].append(r)
    for r in rows(new_path):
        new[r[:5]].append(r)
    total: collections.Counter = collections.Counter()
    for k, rs in new.items():
        for a, b in zip(old.get(k, []), rs, strict=False):
            crash = float(a[7])
            cls = "crash>=0.5" if crash >= 0.5 else ("crash>0" if crash > 0 else "nocrash")
            total[cls, "old"] += float(a[8])
            total[cls, "new"] += float(b[8])
            print(f"g{k[0]} {k[1]:16s} {k[2]:4s} {k[3]:12s} {k[4]:10s} pos {a[5]}->{b[5]} crash {a[7]}->{b[7]}  "
                  f"{a[8]:>6s}->{b[8]:>6s} s  x{float(b[8]) / float(a[8]):.2f}")
    for cls in ("nocrash", "crash>0", "crash>=0.5"):
        o, n = total[cls, "old"], total[cls, "new"]
        print(cls, "old", round(o), "new", round(n), "ratio", round(n / max(o, 1.0), 2))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
