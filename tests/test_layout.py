"""The package layout: imports only point downward through the layers (no cycles)."""

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "quadmppi"
LAYERS = ["core", "sim", "tasks", "models", "control", "data", "learning", "real", "evaluation", "tune", "pipeline",
          "report", "bench"]
"""Bottom to top: a subpackage may import from itself and from the ones before it only."""


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("quadmppi."):
            out.add(node.module.split(".")[1])
        elif isinstance(node, ast.Import):
            out |= {a.name.split(".")[1] for a in node.names if a.name.startswith("quadmppi.")}
    return out


def test_every_subpackage_is_in_a_layer():
    found = {p.name for p in PKG.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert found == set(LAYERS)
    assert not [p.name for p in PKG.glob("*.py") if p.name != "__init__.py"], "modules belong in a subpackage"


def test_imports_only_point_downward():
    bad = []
    for sub in LAYERS:
        allowed = set(LAYERS[: LAYERS.index(sub) + 1])
        for f in sorted((PKG / sub).glob("*.py")):
            for target in _imports(f) - allowed:
                bad.append(f"{f.relative_to(PKG)} imports quadmppi.{target}")
    assert not bad, bad


def test_the_simulator_knows_nothing_of_models_nor_models_of_controllers():
    for sub, forbidden in (("sim", {"models", "control", "learning", "evaluation"}),
                           ("models", {"control", "learning", "evaluation", "data"})):
        for f in (PKG / sub).glob("*.py"):
            assert not _imports(f) & forbidden, f
