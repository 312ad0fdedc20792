"""The layering: the model never imports the optimisation layer; its core never the robot."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CORE = ["problem", "transcription", "solvers", "result", "integrators", "compile", "mpc",
        "closed_loop", "examples", "__init__"]


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("path", sorted((ROOT / "sphererobot").glob("*.py")), ids=lambda p: p.name)
def test_sphererobot__never_imports_ocp(path):
    assert "ocp" not in _imports(path)


@pytest.mark.parametrize("name", CORE)
def test_ocp_core__never_imports_sphererobot(name):
    assert "sphererobot" not in _imports(ROOT / "ocp" / f"{name}.py")
