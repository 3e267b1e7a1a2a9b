"""The experiments/ folders: every run.py answers --help, no script reaches into /tmp or sys.path, and the report's
gap table (experiments/recorded/realistic_gap.csv) equals the committed outputs it was copied from."""

import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "experiments"
RUNS = sorted(p.parent.name for p in EXPERIMENTS.glob("*/run.py"))
GAP = EXPERIMENTS / "recorded" / "realistic_gap.csv"
RATIO = ("ratio_b_over_a", "ratio_ci_lo", "ratio_ci_hi")


def _help(name):
    return subprocess.run([sys.executable, "-m", f"experiments.{name}.run", "--help"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def helps():
    """Every experiment's --help, run side by side (each in a process of its own)."""
    with ThreadPoolExecutor(max_workers=4) as pool:
        return dict(zip(RUNS, pool.map(_help, RUNS), strict=True))


def test_there_are_experiments():
    assert len(RUNS) >= 20, RUNS


@pytest.mark.parametrize("name", RUNS)
def test_run_answers_help(helps, name):
    r = helps[name]
    assert r.returncode == 0, r.stderr
    assert "usage" in r.stdout.lower()


@pytest.mark.parametrize("path", sorted(p.relative_to(ROOT).as_posix() for p in EXPERIMENTS.rglob("*.py")))
def test_no_sys_path_and_no_default_into_tmp(path):
    text = (ROOT / path).read_text()
    assert "sys.path" not in text
    assert not re.search(r"""(default\s*=\s*|else\s+|Path\()\s*["']/tmp""", text), path


RECORDED_FILES = {"README.md", "bench_mppi.csv", "bench_mppi_cuda.csv", "realistic_gap.csv", "realistic_ablation.csv",
                  "build_time.json", "lag_survival.csv", "pareto.csv"}


def test_recorded_holds_only_what_the_report_reads():
    """experiments/recorded/: the report page's direct inputs that `make report` does not rebuild, nothing else."""
    files = [p.relative_to(EXPERIMENTS / "recorded") for p in (EXPERIMENTS / "recorded").rglob("*") if p.is_file()]
    others = [f.as_posix() for f in files
              if f.as_posix() not in RECORDED_FILES and not (f.parent.as_posix() == "searched" and f.suffix == ".json")]
    assert not others, others


@pytest.fixture(scope="module")
def gap():
    return pd.read_csv(GAP, keep_default_na=False)


def test_gap_table_has_its_columns_and_attempts(gap):
    assert {"attempt", "world", "measure", "result", "ci_low", "ci_high", "status", "experiment"} <= set(gap.columns)
    assert set(gap.status) <= {"adopted", "rejected"}
    for folder in gap.experiment:
        assert (EXPERIMENTS / folder / "README.md").exists(), folder
    text = " ".join(gap.attempt)
    words = ("commands", "motions", "motor", "on-policy", "tilt", "ensemble", "told", "estimated", "base", "oracle")
    for word in words:
        assert word in text, word


def _value(x):
    return float(x) if x != "" else None


def _close(a, b):
    return a is None and b is None or (a is not None and b is not None and abs(a - b) < 6e-5)


def _row(gap, source, attempt_part):
    rows = gap[(gap.source == source) & gap.attempt.str.contains(attempt_part, regex=False)]
    assert len(rows) == 1, (source, attempt_part, rows)
    return rows.iloc[0]


@pytest.mark.parametrize("source,attempt,select,columns", [
    ("realistic_history_length/realistic_motion_paired.csv", "4 past motions",
     "physics == 'realistic' and a == 'oracle' and b == 'mlp-residual-motions' and metric == 'pos_err'",
     RATIO),
    ("realistic_history_length/realistic_motion8_paired.csv", "8 past motions",
     "physics == 'realistic' and a == 'oracle' and metric == 'pos_err'", RATIO),
    ("realistic_motor_estimates/realistic_motor_estimates_paired.csv", "motor-speed",
     "physics == 'realistic' and a == 'oracle' and b == 'motions8-motors' and metric == 'pos_err'",
     RATIO),
    ("realistic_family_oracle/realistic_random_oracle_paired.csv", "12 past motions",
     "a == 'oracle' and b == 'motions12' and metric == 'pos_err'", RATIO),
    ("realistic_family_oracle/realistic_random_oracle_paired.csv", "motor-speed",
     "a == 'oracle' and b == 'motions8-motors' and metric == 'pos_err'", RATIO),
    ("realistic_onpolicy/realistic_onpolicy_paired.csv", "on-policy",
     "reference == 'oracle' and metric == 'pos_err'", ("ratio", "ci_lo", "ci_hi")),
    ("realistic_identified_base/realistic_identify_paired.csv", "told",
     "sim_seed == 0 and model == 'told' and reference == 'oracle' and metric == 'pos_err'",
     ("ratio", "ratio_ci_lo", "ratio_ci_hi")),
    ("realistic_identified_base/realistic_identify_paired.csv", "every rollout step",
     "sim_seed == 0 and model == 'estimated' and reference == 'oracle' and metric == 'pos_err'",
     ("ratio", "ratio_ci_lo", "ratio_ci_hi")),
    ("realistic_identified_base/realistic_identify_paired.csv", "library form",
     "sim_seed == 0 and model == 'estimate' and reference == 'oracle' and metric == 'pos_err'",
     ("ratio", "ratio_ci_lo", "ratio_ci_hi")),
    ("realistic_identified_base/realistic_identify_paired.csv", "physics as the residual's base",
     "sim_seed == 0 and model == 'identified' and reference == 'oracle' and metric == 'pos_err'",
     ("ratio", "ratio_ci_lo", "ratio_ci_hi")),
])
def test_gap_row_equals_its_paired_source(gap, source, attempt, select, columns):
    row = _row(gap, source, attempt)
    src = pd.read_csv(EXPERIMENTS / source).query(select)
    assert len(src) == 1, src
    want = src.iloc[0]
    for got, col in zip(("result", "ci_low", "ci_high"), columns, strict=True):
        assert _close(_value(row[got]), float(want[col])), (attempt, got, row[got], want[col])


def test_gap_row_of_the_command_history_is_the_ratio_of_its_table_means(gap):
    row = _row(gap, "realistic_effects/realistic_table1.csv", "4 past commands")
    t = pd.read_csv(EXPERIMENTS / "realistic_effects" / "realistic_table1.csv").query("physics == 'realistic'")
    mean = t.set_index("model").pos_err_mean
    assert _close(_value(row.result), mean["mlp-residual"] / mean["oracle"])
    assert row.ci_low == "" and row.ci_high == ""


def test_gap_row_of_the_tilt_margin_is_its_best_setting_over_none(gap):
    row = _row(gap, "realistic_tilt/realistic_tilt_select.csv", "tilt")
    s = pd.read_csv(EXPERIMENTS / "realistic_tilt" / "realistic_tilt_select.csv").set_index("model").pos_err_mean
    assert _close(_value(row.result), s.drop("motions12").min() / s["motions12"])
    assert _value(row.result) > 1  # every tilt setting flew worse than none


@pytest.mark.parametrize("attempt,numbers", [("ensemble", ("0.4704", "0.5980")),
                                             ("batched", ("1.003", "0.977", "1.029"))])
def test_gap_rows_from_text_outputs_name_numbers_of_that_output(gap, attempt, numbers):
    row = gap[gap.attempt.str.contains(attempt)].iloc[0]
    text = (EXPERIMENTS / row.source).read_text()
    for n in numbers:
        assert n in text, (row.source, n)
    values = [float(n) for n in numbers]
    expected = values[0] / values[1] if len(values) == 2 else values[0]
    assert np.isclose(_value(row.result), round(expected, 4), atol=6e-5)
