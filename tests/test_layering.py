"""The layering: the model never imports the optimisation layer; its core never the robot."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: The robot-agnostic core: every module of ocp but its command line (which composes the robot
#: layer) and the robot's own subpackage ocp.rolling. Found, not listed, so a new module is held
#: to the rule from the start.
CORE = sorted(str(p.relative_to(ROOT / "ocp")) for p in (ROOT / "ocp").rglob("*.py")
              if not p.name.startswith("cli") and "rolling" not in p.parts)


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


def test_ocp_core__is_found_with_its_modules():
    assert {"problem.py", "transcription.py", "mpc.py", "compile.py", "sweep.py"} <= set(CORE)


@pytest.mark.parametrize("name", CORE)
def test_ocp_core__never_imports_sphererobot(name):
    assert "sphererobot" not in _imports(ROOT / "ocp" / name)
