"""Every notebook parameter is validated (type and range) by the notebook's first cell, with a message
naming it; the rules convert what papermill passes as strings (``-p compile false``). Thread count."""

import ast
import json
from pathlib import Path

import pytest
import torch

from quadmppi.core import threads
from quadmppi.core.errors import ConfigError
from quadmppi.pipeline.params import check_param, check_params

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


# -- the rules ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("value", ["false", "False", "FALSE", "no", "off", "0", " Off ", 0, False])
def test_bool_rule_converts_false_spellings(value):
    assert check_params(compile=(value, "bool")) == {"compile": False}
    assert check_params(compile=(value, "bool"))["compile"] is False


@pytest.mark.parametrize("value", ["true", "True", "YES", "on", "1", 1, True])
def test_bool_rule_converts_true_spellings(value):
    assert check_params(compile=(value, "bool"))["compile"] is True


@pytest.mark.parametrize("value", ["maybe", "", 2, -1, 0.5, None, [True]])
def test_bool_rule_refuses_the_rest_naming_the_parameter(value):
    with pytest.raises(ConfigError, match=r"compile=.*boolean"):
        check_params(compile=(value, "bool"))


@pytest.mark.parametrize("value", [0, 7, 12345, 2**32 - 1])
def test_seed_rule_accepts_non_negative_integers(value):
    assert check_params(seed=(value, "seed")) == {"seed": value}


@pytest.mark.parametrize("value", [-1, "abc", "3", 1.5, True, None, 2**32])
def test_seed_rule_refuses_negative_and_non_integers_naming_seed(value):
    with pytest.raises(ConfigError, match=r"parameter seed="):
        check_params(seed=(value, "seed"))


@pytest.mark.parametrize(("rule", "good", "bad"), [
    ("int", [-3, 0, 5], [1.0, "1", True]),
    ("str", ["a"], ["", "  ", 3, None]),
    ("path", ["data", "/tmp/x"], ["", 3, None, "a\0b"]),
    ("numbers", [[], [1, 2.5]], [[1, "a"], [float("nan")], "1,2", 3]),
    ("vec3", [[0.5, 0.0, 0.3]], [[1, 2], [1, 2, "3"]]),
    ("device", ["cpu", "cuda", "cuda:1"], ["gpu", "", 0]),
    ("positive", [0.1, 3], [0, -1, float("inf"), "1", True]),
    ("count0", [0, 3], [-1, 1.0]),
    ("fraction?", [None, 0.0, 1], [1.5, "0.5"]),
    ("path?", [None, "", "build"], [3]),
])
def test_other_rules(rule, good, bad):
    for v in good:
        check_param("x", v, rule)
    for v in bad:
        with pytest.raises(ConfigError, match=r"parameter x="):
            check_param("x", v, rule)


def test_converted_values_are_returned_in_order():
    got = check_params(K=(512, "count"), compile=("off", "bool"), out=(Path("/tmp"), "path"), step=((1, 2, 3), "vec3"))
    assert got == {"K": 512, "compile": False, "out": "/tmp", "step": [1, 2, 3]}
    assert list(got) == ["K", "compile", "out", "step"]


def test_allowed_values_and_unknown_rule():
    assert check_params(p=("a", ["a", "b"]), q=(["a", "b"], ("a", "b"))) == {"p": "a", "q": ["a", "b"]}
    with pytest.raises(ConfigError, match=r"p='c'.*choose from"):
        check_params(p=("c", ["a", "b"]))
    with pytest.raises(ConfigError, match=r"p=\[\]"):
        check_params(p=([], ["a"]))
    with pytest.raises(ConfigError, match="unknown rule 'bogus'"):
        check_params(p=(1, "bogus"))


# -- every notebook validates every parameter ---------------------------------------------------------------
def _cells(nb: Path):
    cells = json.loads(nb.read_text())["cells"]
    i = next(i for i, c in enumerate(cells) if "parameters" in c.get("metadata", {}).get("tags", []))
    j = next(j for j in range(i + 1, len(cells)) if cells[j]["cell_type"] == "code")
    return "".join(cells[i]["source"]), "".join(cells[j]["source"])


def _parameter_names(source: str) -> list[str]:
    return [t.id for n in ast.parse(source).body if isinstance(n, ast.Assign | ast.AnnAssign)
            for t in (n.targets if isinstance(n, ast.Assign) else [n.target]) if isinstance(t, ast.Name)]


def _check_statement(source: str) -> str:
    """The validation cell's imports and its check_params statement (the rest of the cell does work)."""
    tree = ast.parse(source)
    keep = [n for n in tree.body if isinstance(n, ast.Import | ast.ImportFrom)
            or any(isinstance(c, ast.Call) and getattr(c.func, "id", None) == "check_params" for c in ast.walk(n))]
    return "\n".join(ast.get_source_segment(source, n) for n in keep)


@pytest.mark.parametrize("nb", NOTEBOOKS, ids=lambda p: p.stem)
def test_validation_cell_checks_every_parameter(nb):
    params, check = _cells(nb)
    calls = [c for c in ast.walk(ast.parse(check)) if isinstance(c, ast.Call) and getattr(c.func, "id", None)
             == "check_params"]
    assert len(calls) == 1, f"{nb.name}: the cell after 'parameters' must call check_params once"
    checked = {k.arg for k in calls[0].keywords}
    missing = [n for n in _parameter_names(params) if n not in checked]
    assert not missing, f"{nb.name}: parameters {missing} are not validated by the first cell's check_params"


@pytest.mark.parametrize("nb", NOTEBOOKS, ids=lambda p: p.stem)
def test_defaults_pass_and_any_bad_parameter_is_named(nb):
    params, check = _cells(nb)
    code = _check_statement(check)
    ns: dict = {}
    exec(params, ns)  # the notebook's own cells
    exec(code, dict(ns))  # the defaults validate
    for name in _parameter_names(params):
        bad = dict(ns, **{name: object()})  # not valid under any rule
        with pytest.raises(ConfigError, match=rf"parameter {name}="):
            exec(code, bad)


def test_evaluation_notebook_converts_compile_false():
    params, check = _cells(ROOT / "notebooks" / "03_evaluate.ipynb")
    ns: dict = {}
    exec(params, ns)
    ns["compile"] = "false"  # what `-p compile false` injects
    exec(_check_statement(check), ns)
    assert ns["compile"] is False
    ns["seed"] = -1
    with pytest.raises(ConfigError, match="parameter seed=-1"):
        exec(_check_statement(check), ns)


# -- threads ------------------------------------------------------------------------------------------
def test_thread_count_follows_affinity_and_the_environment_variable():
    import os

    # results: the same fixed count on every machine (the thread count changes trained weights)
    assert threads.thread_count({}) == threads.RESULT_THREADS == 2
    # speed only (benchmarks): the cores this process may run on
    assert threads.thread_count({}, reproducible=False) == len(os.sched_getaffinity(0))
    assert threads.thread_count({"QUADMPPI_THREADS": "3"}) == 3
    assert threads.thread_count({"QUADMPPI_THREADS": "3"}, reproducible=False) == 3
    assert threads.thread_count({"QUADMPPI_THREADS": " "}, reproducible=False) == len(os.sched_getaffinity(0))
    for bad in ("0", "-2", "two", "1.5"):
        with pytest.raises(ConfigError, match=f"QUADMPPI_THREADS='{bad}'"):
            threads.thread_count({"QUADMPPI_THREADS": bad})


def test_configure_threads_sets_torch():
    old = torch.get_num_threads()
    try:
        assert threads.configure_threads({"QUADMPPI_THREADS": "1"}) == 1
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(old)


def test_no_hard_coded_thread_count_in_the_notebooks():
    for nb in NOTEBOOKS:
        text = nb.read_text()
        assert "set_num_threads" not in text, f"{nb.name}: use quadmppi.core.threads.configure_threads()"
    for name in ("02_train", "03_evaluate"):
        assert "configure_threads()" in (ROOT / "notebooks" / f"{name}.ipynb").read_text(), name
