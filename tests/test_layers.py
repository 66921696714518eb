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


# ----------------------------------------------------------------------------- import circles
def module_name(root: Path, path: Path) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def import_graph(root: Path) -> dict[str, set[str]]:
    """Module → the modules of the packages it imports (every import, TYPE_CHECKING and
    function-level ones included; ``from P import m`` counts m when it is a module)."""
    files = {module_name(root, p): p for layer in LAYERS for p in (root / layer).rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in files}
    for mod, path in files.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*up, *([base] if base else [])])
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base
                           for a in node.names]
            else:
                continue
            graph[mod] |= {t for t in targets if t in files and t != mod}
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected sets of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = []
            while True:
                w = stack.pop()
                scc.append(w)
                if w == v:
                    break
            if len(scc) > 1:
                out.append(sorted(scc))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def test_no_package_has_an_import_circle() -> None:
    assert circles(import_graph(ROOT)) == []


def test_the_circle_walk_finds_one(tmp_path: Path) -> None:
    for layer in LAYERS:
        (tmp_path / layer).mkdir()
    (tmp_path / "robot" / "a.py").write_text("from robot.b import x\n")
    (tmp_path / "robot" / "b.py").write_text("def f():\n    from robot import a\n")
    (tmp_path / "robot" / "c.py").write_text("from . import a\n")
    assert circles(import_graph(tmp_path)) == [["robot.a", "robot.b"]]


# ----------------------------------------------------------------------------- inside experiments/
#: What each sub-package of experiments/ may import of experiments/ (its __init__ says why).
SUBPACKAGE_MAY_IMPORT: dict[str, set[str]] = {
    "run": set(),
    "analysis": {"run.runfile"},
    "parallel": {"run", "analysis"},
    "compare": {"run", "parallel", "analysis"},
    "bench": {"run", "analysis"},
    "maze_study": {"run.runfile", "analysis"},
}


def subpackage_edges(root: Path) -> list[str]:
    """"module imports module" for every import between sub-packages of experiments/ that
    SUBPACKAGE_MAY_IMPORT does not allow (experiments.config is open to all)."""
    bad = []
    for mod, deps in sorted(import_graph(root).items()):
        parts = mod.split(".")
        if parts[0] != "experiments" or len(parts) < 3:
            continue
        mine = parts[1]
        for dep in sorted(deps):
            d = dep.split(".")
            if d[0] != "experiments" or len(d) < 2 or d[1] in ("config", mine):
                continue
            allowed = SUBPACKAGE_MAY_IMPORT.get(mine, set())
            if not any(".".join(d[1:]).startswith(a) for a in allowed):
                bad.append(f"{mod} imports {dep}")
    return bad


def test_experiments_sub_packages_import_only_what_their_rule_allows() -> None:
    assert subpackage_edges(ROOT) == []


def test_experiments_has_no_module_at_its_top_but_init_and_config() -> None:
    top = sorted(p.name for p in (ROOT / "experiments").glob("*.py"))
    assert top == ["__init__.py", "config.py"]
    assert set(SUBPACKAGE_MAY_IMPORT) == {p.parent.name for p in
                                          (ROOT / "experiments").glob("*/__init__.py")}


def test_the_sub_package_walk_finds_a_forbidden_edge(tmp_path: Path) -> None:
    for layer in LAYERS:
        (tmp_path / layer).mkdir()
    for sub in ("run", "analysis"):
        (tmp_path / "experiments" / sub).mkdir()
        (tmp_path / "experiments" / sub / "__init__.py").write_text("")
    (tmp_path / "experiments" / "run" / "runner.py").write_text("x = 1\n")
    (tmp_path / "experiments" / "analysis" / "plots.py").write_text(
        "from experiments.run.runner import x\n")
    assert subpackage_edges(tmp_path) == [
        "experiments.analysis.plots imports experiments.run.runner"]
