"""What notebook 04 computes from the artifacts: Table 1 beside the paper, headlines, provenance."""

from __future__ import annotations

import base64
import json
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd

PAPER_TABLE1 = pd.DataFrame(
    [
        ("explicit", "analytical", 0.3249, 0.1260, 0.8816, 0.4037),
        ("explicit", "mlp-paper", 0.6054, 0.2880, 1.4891, 0.3841),
        ("pybullet", "analytical", 0.3846, 0.1154, 0.9436, 0.4279),
    ],
    columns=["physics", "model", "paper_pos_err_mean", "paper_pos_err_std", "paper_rot_err_mean", "paper_rot_err_std"],
)
"""The paper's Table 1 (MPPI, Q = "controlled", 100 episodes)."""


def table1_vs_paper(table1: pd.DataFrame) -> pd.DataFrame:
    """Our Table 1 with the paper's values beside the three setups it reports, and ours/paper."""
    t = table1.merge(PAPER_TABLE1.assign(controller="mppi", q_preset="controlled"), how="left",
                     on=["physics", "model", "controller", "q_preset"])
    t["pos_ratio_ours_paper"] = t["pos_err_mean"] / t["paper_pos_err_mean"]
    t["rot_ratio_ours_paper"] = t["rot_err_mean"] / t["paper_rot_err_mean"]
    return t


def fmt_pm(mean, std, digits=4) -> str:
    return "—" if pd.isna(mean) else f"{mean:.{digits}f} ± {std:.{digits}f}"


def display_table(t: pd.DataFrame) -> pd.DataFrame:
    """Table 1 with 'mean ± std' strings for the page."""
    out = pd.DataFrame({
        "physics": t["physics"], "controller": t["controller"], "model": t["model"], "Q": t["q_preset"],
        "episodes": t["n_episodes"],
        "position error (m)": [fmt_pm(a, b) for a, b in zip(t.pos_err_mean, t.pos_err_std, strict=True)],
        "paper (m)": [fmt_pm(a, b) for a, b in zip(t.paper_pos_err_mean, t.paper_pos_err_std, strict=True)],
        "ours/paper pos": t["pos_ratio_ours_paper"].map(lambda v: "" if pd.isna(v) else f"{v:.3f}"),
        "rotation error (rad)": [fmt_pm(a, b) for a, b in zip(t.rot_err_mean, t.rot_err_std, strict=True)],
        "paper (rad)": [fmt_pm(a, b) for a, b in zip(t.paper_rot_err_mean, t.paper_rot_err_std, strict=True)],
        "ours/paper rot": t["rot_ratio_ours_paper"].map(lambda v: "" if pd.isna(v) else f"{v:.3f}"),
        "crash rate": t["crash_rate"].map(lambda v: f"{v:.2f}"),
        "ms / MPPI step": t["ms_per_step"].map(lambda v: "" if pd.isna(v) else f"{v:.2f}"),
    })
    return out


def row(table1: pd.DataFrame, physics: str, model: str, q: str = "controlled") -> pd.Series | None:
    sel = table1[(table1.physics == physics) & (table1.model == model) & (table1.q_preset == q)]
    return None if sel.empty else sel.iloc[0]


def aero_gap(table1: pd.DataFrame, q: str = "controlled") -> dict[str, float]:
    """On pybullet-aero: learned vs analytical improvement and the fraction of the analytical→oracle gap closed."""
    a, learned, o = (row(table1, "pybullet-aero", m, q) for m in ("analytical", "mlp-residual", "oracle"))
    if a is None or learned is None:
        return {}
    out = {"analytical": a.pos_err_mean, "mlp-residual": learned.pos_err_mean,
           "improvement": 1 - learned.pos_err_mean / a.pos_err_mean}
    if o is not None:
        out["oracle"] = o.pos_err_mean
        gap = a.pos_err_mean - o.pos_err_mean
        out["gap_closed"] = (a.pos_err_mean - learned.pos_err_mean) / gap if gap > 0 else float("nan")
    return out


def load_trace(results_dir, physics, model, controller="mppi", q="controlled") -> dict | None:
    path = Path(results_dir) / "traces" / f"{physics}-{model}-{controller}-{q}.npz"
    if not path.exists():
        return None
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def gif_html(gif: bytes, caption: str) -> str:
    """An <img> with the GIF embedded (works offline)."""
    b64 = base64.b64encode(gif).decode()
    return (f'<figure style="display:inline-block;margin:4px"><img src="data:image/gif;base64,{b64}"/>'
            f'<figcaption style="font-size:80%">{caption}</figcaption></figure>')


def git_commit(short: bool = False) -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        # the rendered report/ is this run's own output, not a change to what it was built from
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":!report"],
                               capture_output=True, text=True).stdout.strip()
        return (out[:10] if short else out) + (" (with uncommitted changes)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine() -> dict[str, str]:
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": str(os.cpu_count()), "python": platform.python_version(),
            "platform": platform.platform()}


def package_versions(names=("quadmppi", "torch", "pybullet", "numpy", "scipy", "pandas", "pyarrow", "matplotlib",
                            "gymnasium", "papermill", "nbconvert", "pytorch-mppi")) -> dict[str, str]:
    out = {}
    for n in names:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:
            out[n] = "not installed"
    return out


def stage_parameters(build_dir) -> pd.DataFrame:
    """Every executed notebook's papermill parameters (from its metadata)."""
    rows = []
    for nb in sorted(Path(build_dir).glob("*.ipynb")):
        if nb.name.endswith((".tmp.ipynb", ".failed.ipynb")):
            continue
        try:
            params = json.loads(nb.read_text())["metadata"].get("papermill", {}).get("parameters", {})
        except (OSError, json.JSONDecodeError):
            continue
        rows.append({"stage": nb.stem, "parameters": ", ".join(f"{k}={v!r}" for k, v in params.items())})
    return pd.DataFrame(rows)


def check_html(path) -> list[str]:
    """Problems with a rendered report page: no table, no images, broken local links or images,
    or content that needs the network (scripts/styles/images from http(s) URLs)."""
    import re
    from html.parser import HTMLParser

    path = Path(path)
    if not path.exists():
        return [f"{path} does not exist"]
    text = path.read_text(encoding="utf-8")

    class P(HTMLParser):
        def __init__(self):
            super().__init__()
            self.links, self.imgs, self.tables, self.remote = [], [], 0, []

        def handle_starttag(self, tag, attrs):
            a = dict(attrs)
            if tag == "table":
                self.tables += 1
            if tag == "img":
                self.imgs.append(a.get("src", ""))
            if tag == "a" and a.get("href"):
                self.links.append(a["href"])
            if tag in ("script", "img", "iframe") and re.match(r"https?://", a.get("src") or ""):
                self.remote.append(a["src"])

    p = P()
    p.feed(text)
    problems = []
    if p.tables == 0:
        problems.append("no <table> in the page")
    if not p.imgs:
        problems.append("no <img> in the page")
    for src in p.imgs:
        if not src.startswith("data:") and not (path.parent / src).exists():
            problems.append(f"image {src!r} does not exist")
    for href in p.links:
        if re.match(r"[a-z]+:", href) or href.startswith("#"):
            continue
        if not (path.parent / href.split("#")[0]).exists():
            problems.append(f"broken local link {href!r}")
    problems += [f"needs the network: {u}" for u in p.remote]
    return problems


def main(argv: list[str] | None = None) -> int:
    """``python -m quadmppi.report check PAGE.html``: exit 1 and list the problems of a rendered page."""
    import sys

    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2 or args[0] != "check":
        print("usage: python -m quadmppi.report check PAGE.html", file=sys.stderr)
        return 2
    problems = check_html(args[1])
    for p in problems:
        print(f"{args[1]}: {p}", file=sys.stderr)
    if not problems:
        print(f"{args[1]}: ok (table, images, links)")
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
