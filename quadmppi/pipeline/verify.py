"""``make verify``: run the smoke stages up to Table 1 twice from scratch and compare their artifacts.

    python -m quadmppi.pipeline.verify [--physics explicit] [--keep] [--dir DIR]

Each run is ``make PROFILE=smoke ART=<DIR>/run-a OUT=<DIR>/run-a/report PHYSICS=<physics>
<DIR>/run-a/build/03_evaluate.done`` into its own new folder. Compared: the datasets
(``data/*.parquet``), the checkpoints (``models/*.pt``) and ``results/table1.csv``, as named by the
runs' completion stamps. Files with the same sha256 are identical; otherwise their contents are
compared without the wall-clock measurements (the columns / checkpoint history fields named in
:data:`WALL_CLOCK`, which differ on every run), and the first difference is printed. Exit status 0:
the same content; 1: a difference; 2: a run failed. The folders are removed on success unless
``--keep``.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

from quadmppi.core.io import file_hash
from quadmppi.pipeline.stamps import done_stamps

if TYPE_CHECKING:
    import pandas as pd

ROOT = Path(__file__).resolve().parents[2]
TARGET = "build/03_evaluate.done"
WALL_CLOCK = ("wall_s", "ms_per_step")
"""Fields that measure wall time: left out of the content comparison (they differ on every run)."""


def run_pipeline(art: Path, physics: str, make: str | None = None) -> int:
    """The smoke stages up to Table 1 into ``art`` (a fresh folder); returns make's exit status."""
    make = make or os.environ.get("MAKE", "make")
    cmd = [make, "--no-print-directory", "PROFILE=smoke", f"ART={art}", f"OUT={art}/report", f"PHYSICS={physics}",
           f"{art}/{TARGET}"]
    print("$ " + " ".join(cmd), flush=True)
    return subprocess.run(cmd, cwd=ROOT).returncode


def compared_artifacts(art: Path) -> list[str]:
    """Paths, relative to ``art``, of the datasets, checkpoints and table1.csv its stamps record."""
    out = []
    for s in done_stamps(art / "build"):
        for p in s.get("outputs", {}):
            rel = os.path.relpath(Path(p).resolve(), art.resolve())
            if rel.endswith((".pt", "table1.csv")) or (rel.startswith("data" + os.sep) and rel.endswith(".parquet")):
                out.append(rel)
    return sorted(set(out))


def _same_scalar(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def first_difference_obj(a: object, b: object, where: str = "") -> str | None:
    """The first difference between two nested dict/list/tensor/scalar values, skipping WALL_CLOCK keys."""
    import torch

    if isinstance(a, dict) and isinstance(b, dict):
        if list(a) != list(b):
            return f"{where or 'top level'}: keys {sorted(set(a) ^ set(b)) or 'in another order'} differ"
        for k in a:
            if k in WALL_CLOCK:
                continue
            d = first_difference_obj(a[k], b[k], f"{where}[{k!r}]")
            if d:
                return d
        return None
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        if len(a) != len(b):
            return f"{where}: length {len(a)} vs {len(b)}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            d = first_difference_obj(x, y, f"{where}[{i}]")
            if d:
                return d
        return None
    if isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor):
        if a.shape != b.shape or a.dtype != b.dtype:
            return f"{where}: {a.dtype}{tuple(a.shape)} vs {b.dtype}{tuple(b.shape)}"
        ne = (a != b) & ~(a.isnan() & b.isnan()) if a.is_floating_point() else a != b
        if ne.any():
            idx = tuple(int(i) for i in ne.nonzero()[0])
            gap = (a.double() - b.double()).abs().max().item()
            return f"{where}{list(idx)}: {a[idx].item()!r} vs {b[idx].item()!r} (max |difference| {gap:.3g})"
        return None
    if type(a) is not type(b) or not _same_scalar(a, b):
        return f"{where}: {a!r} vs {b!r}"
    return None


def _frame(path: Path) -> pd.DataFrame:
    import pandas as pd

    return pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)


def first_difference(a: Path, b: Path) -> tuple[str | None, list[str]]:
    """``(first difference or None, wall-clock fields that were left out)`` of two artifacts' contents."""
    if a.suffix in (".csv", ".parquet"):
        fa, fb = _frame(a), _frame(b)
        skipped = [c for c in WALL_CLOCK if c in fa.columns or c in fb.columns]
        fa, fb = fa.drop(columns=skipped, errors="ignore"), fb.drop(columns=skipped, errors="ignore")
        if list(fa.columns) != list(fb.columns):
            return f"columns {list(fa.columns)} vs {list(fb.columns)}", skipped
        if len(fa) != len(fb):
            return f"{len(fa)} rows vs {len(fb)}", skipped
        for c in fa.columns:
            x, y = fa[c], fb[c]
            differ = (x != y) & ~(x.isna() & y.isna())
            if differ.any():
                i = int(differ.to_numpy().nonzero()[0][0])
                key = ", ".join(f"{k}={fa[k].iloc[i]}" for k in ("physics", "model", "controller", "q_preset",
                                                                  "episode", "drone", "t") if k in fa.columns)
                va, vb = (v.item() if hasattr(v, "item") else v for v in (x.iloc[i], y.iloc[i]))
                return f"row {i}{f' ({key})' if key else ''}, column {c!r}: {va!r} vs {vb!r}", skipped
        return None, skipped
    if a.suffix == ".pt":
        import torch

        pa = torch.load(a, map_location="cpu", weights_only=True)
        pb = torch.load(b, map_location="cpu", weights_only=True)
        skipped = [f"history[{c!r}]" for c in WALL_CLOCK if c in (pa.get("history") or {})]
        return first_difference_obj(pa, pb), skipped
    return "the files differ (no content comparison for this type)", []


def compare_runs(a: Path, b: Path) -> int:
    """Print one line per artifact; returns the number whose contents differ."""
    names = compared_artifacts(a)
    others = compared_artifacts(b)
    if names != others:
        print(f"DIFFERENT artifact lists: {names} vs {others}")
        return 1
    if not names:
        print("no artifacts to compare (no completion stamps?)")
        return 1
    bad = 0
    for rel in names:
        fa, fb = a / rel, b / rel
        ha, hb = file_hash(fa), file_hash(fb)
        if ha == hb:
            print(f"same       {rel}  sha256 {ha[:16]}")
            continue
        diff, skipped = first_difference(fa, fb)
        if diff is None:
            print(f"same       {rel}  (the bytes differ only in wall-clock fields {skipped}: "
                  f"{ha[:12]} vs {hb[:12]})")
            continue
        bad += 1
        print(f"DIFFERENT  {rel}  sha256 {ha[:12]} vs {hb[:12]}; first difference: {diff}"
              + (f" (wall-clock fields {skipped} not compared)" if skipped else ""))
    return bad


def main(argv: list[str] | None = None) -> int:
    """Command line: two runs (or ``--compare-only``), then the comparison; the exit status as above."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--physics", default="explicit", help="physics to run (space-separated; default explicit)")
    ap.add_argument("--dir", help="folder for the two runs (default: a new temporary folder)")
    ap.add_argument("--keep", action="store_true", help="keep the runs' folders")
    ap.add_argument("--compare-only", action="store_true", help="compare <dir>/run-a and <dir>/run-b, run nothing")
    args = ap.parse_args(argv)
    base = Path(args.dir) if args.dir else Path(tempfile.mkdtemp(prefix="quadmppi-verify-"))
    runs = [base / "run-a", base / "run-b"]
    if not args.compare_only:
        for r in runs:
            if r.exists():
                shutil.rmtree(r)
            r.mkdir(parents=True)
            rc = run_pipeline(r, args.physics)
            if rc != 0:
                print(f"verify: the run into {r} failed (make exit {rc}); kept {base}", file=sys.stderr)
                return 2
    bad = compare_runs(*runs)
    if bad:
        print(f"verify: {bad} artifact(s) differ between two runs from scratch; kept {base}", file=sys.stderr)
        return 1
    print("verify: both runs produced the same artifacts")
    if not args.keep and not args.dir and not args.compare_only:
        shutil.rmtree(base, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
