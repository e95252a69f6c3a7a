"""Dependencies point one way (DESIGN.md): model and ros at the bottom, then control, sim, hw,
bringup. Read from the source with the standard library's ``ast``, so a lazy import inside a
function counts as much as one at the top of a module."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LAYERS = {"flexlink_model": 0, "flexlink_ros": 0, "flexlink_control": 1, "flexlink_sim": 2,
          "flexlink_hw": 3, "flexlink_bringup": 4}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
    return found & set(LAYERS)


@pytest.mark.parametrize("package", sorted(LAYERS))
def test_no_package_imports_a_higher_one(package):
    bad = []
    for path in sorted((ROOT / package).glob("*.py")):
        for target in _imports(path):
            if LAYERS[target] > LAYERS[package]:
                bad.append(f"{path.relative_to(ROOT)} imports {target}")
    assert not bad, bad


def test_control_imports_nothing_from_sim():
    offenders = [p.name for p in (ROOT / "flexlink_control").glob("*.py")
                 if "flexlink_sim" in _imports(p)]
    assert offenders == []


def test_the_model_and_the_plumbing_are_independent():
    for low, other in (("flexlink_model", "flexlink_ros"), ("flexlink_ros", "flexlink_model")):
        offenders = [p.name for p in (ROOT / low).glob("*.py") if other in _imports(p)]
        assert offenders == [], f"{low} imports {other}: {offenders}"
