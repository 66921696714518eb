"""The layers point one way: robot → tasks → lsf → experiments → lsf_cli.

Every import in a package file (module level, inside functions and under TYPE_CHECKING alike) is
read with ast; an import of a higher layer than the file's own is an edge against the order.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("robot", "tasks", "lsf", "experiments", "lsf_cli")
RANK = {name: i for i, name in enumerate(LAYERS)}


def imported_packages(path: Path) -> list[tuple[int, str]]:
    """(line, top-level package) of every absolute import in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name.split(".")[0]) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module.split(".")[0]))
    return out


def edges_against_the_order(root: Path) -> list[str]:
    """"file:line imports package" for every import of a higher layer."""
    bad = []
    for layer in LAYERS:
        for path in sorted((root / layer).rglob("*.py")):
            for line, pkg in imported_packages(path):
                if pkg in RANK and RANK[pkg] > RANK[layer]:
                    bad.append(f"{path.relative_to(root)}:{line} imports {pkg}")
    return bad


def test_no_layer_imports_a_higher_one() -> None:
    assert edges_against_the_order(ROOT) == []


def test_every_layer_is_walked() -> None:
    for layer in LAYERS:
        assert list((ROOT / layer).rglob("*.py")), f"no Python files under {layer}/"


@pytest.mark.parametrize("source, expected", [
    ("import experiments.config\n", ["tasks/bad.py:1 imports experiments"]),
    ("from lsf.learners.ngnet import NGnet\n", ["tasks/bad.py:1 imports lsf"]),
    ("def f():\n    from lsf_cli import main\n", ["tasks/bad.py:2 imports lsf_cli"]),
    ("from robot.sim import Simulator\nfrom tasks.base import Task\nimport numpy\n", []),
    ("from . import base\n", []),
])
def test_the_walk_finds_an_upward_edge(tmp_path: Path, source: str, expected: list[str]) -> None:
    for layer in LAYERS:
        (tmp_path / layer).mkdir()
    (tmp_path / "tasks" / "bad.py").write_text(source)
    assert edges_against_the_order(tmp_path) == expected
