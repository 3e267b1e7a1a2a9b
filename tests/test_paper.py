"""The report's page blocks (report/paper.py) and the findings they show (report/findings.py), by hand."""

import numpy as np
import pandas as pd
import pytest

from quadmppi.core.errors import ConfigError
from quadmppi.report import findings, paper
from quadmppi.report.check import check_html


def test_cells_are_written_once_for_the_whole_report():
    assert paper.fmt_number(0.5) == "0.500" and paper.fmt_number(1e-7) == "1.00e-07"  # as fmt_sig writes them
    assert paper.fmt_number(100.0) == "100" and paper.fmt_number(7) == "7"
    assert paper.fmt_number(float("nan")) == paper.fmt_number(None) == paper.fmt_number("nan") == paper.MISSING
    assert paper.fmt_number(np.bool_(True)) == "yes" and paper.fmt_number("explicit") == "explicit"
    assert paper.fmt_percent(0.25) == "25 %" and paper.fmt_percent(0.0) == "0 %"
    assert paper.fmt_percent(0.408) == "40.8 %"
    assert paper.fmt_percent(float("nan")) == paper.MISSING
    shown = paper.format_table(pd.DataFrame({"rate": [0.5, np.nan], "err": [0.0123456, 2.0]}), percent=["rate"])
    assert shown.to_dict("list") == {"rate": ["50 %", "—"], "err": ["0.0123", "2.00"]}


def test_a_page_numbers_its_blocks_and_passes_the_content_checks(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shared = {"Figure": 0, "Table": 0, "Video": 0}
    a, b = paper.Page("A", prefix="A", counters=shared), paper.Page("B", prefix="A", counters=shared)
    a.heading("One", "one")
    assert a.figure(plt.figure(), "A plot. **Conclusion:** it shows.", alt="an empty plot") == "Figure A1"
    assert a.table(pd.DataFrame({"x": [1.0, np.nan]}), "A table.") == "Table A1"
    a.conclusion("The first section holds.")
    assert b.table(pd.DataFrame({"y": [2.0]}), "Another.") == "Table A2"  # numbers run on across the appendices
    html = a.document()
    assert "<figcaption><strong>Figure A1.</strong> A plot." in html and 'alt="an empty plot"' in html
    assert "<caption><strong>Table A1.</strong> A table.</caption>" in html and "—" in html
    assert 'class="conclusion"' in html and "<th></th>" not in html  # no index column
    (tmp_path / "index.html").write_text("<p>main</p>")
    a.write(tmp_path / "appendix-a.html")
    assert check_html(tmp_path / "appendix-a.html", required_sections=[], required_pages=[]) == []
    with pytest.raises(ConfigError, match="alt text"):
        a.figure(plt.figure(), "No alt.", alt=" ")
    with pytest.raises(ConfigError, match="kind='Chart' unknown"):
        a.label("Chart")


def _episodes():
    """Two worlds' rows: analytical errors 1, 2, 3, 4 m; the residual half of them; the PID twice them."""
    rows = []
    for e in range(4):
        for model, controller, q, f in (("analytical", "mppi", "controlled", 1.0),
                                        ("mlp-residual", "mppi", "controlled", 0.5), ("none", "pid", "none", 2.0)):
            rows.append({"physics": "explicit", "model": model, "controller": controller, "q_preset": q,
                         "episode": e, "pos_err": f * (e + 1), "rot_err": 0.1, "crashed": False, "du_mean": 10.0 * f})
    return pd.DataFrame(rows)


def test_world_table_pairs_each_row_with_the_analytical_model():
    ep = _episodes()
    t1 = ep.groupby(["physics", "model", "controller", "q_preset"], sort=False).agg(
        n_episodes=("episode", "size"), pos_err_mean=("pos_err", "mean"), crash_rate=("crashed", "mean"),
        du_mean=("du_mean", "mean")).reset_index()
    t = findings.world_table(t1, ep, ["explicit"]).set_index("controller · model")
    assert t.loc["MPPI · mlp-residual", "error / analytical's [95 % CI]"] == "0.500× [0.500, 0.500]"
    assert t.loc["PID", "error / analytical's [95 % CI]"] == t.loc["MPPI · analytical",
                                                                  "error / analytical's [95 % CI]"] == paper.MISSING
    r = findings.realistic_table(t1, ep, ["explicit"]).set_index("controller · model")
    assert r.loc["MPPI · mlp-residual", "÷ PID"] == "0.250× [0.250, 0.250]"
    assert r.loc["PID", "÷ analytical"] == "2.00× [2.00, 2.00]" and r.loc["PID", "÷ PID"] == paper.MISSING
    assert r.loc["MPPI · analytical", "÷ oracle"] == paper.MISSING  # this world has no oracle row


def test_plain_form_is_paired_with_ours_on_its_own_episodes_only():
    ours = _episodes()
    plain = ours[(ours.model == "analytical") & (ours.episode < 2)].assign(pos_err=[4.0, 8.0], du_mean=500.0)
    out = findings.plain_vs_extended(ours, plain).iloc[0]
    assert out["episodes"] == 2 and out["plain: position (m)"] == 6.0
    assert out["ours: position (m)"] == 1.5  # episodes 0 and 1 of ours (1 and 2 m), not all four
    assert out["ours ÷ plain [95 % CI]"].startswith("0.250×")
    assert findings.plain_vs_extended(ours, None).empty
