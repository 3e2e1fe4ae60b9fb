"""The package layout is the architecture (README, "Architecture"): the import-linter contracts of
pyproject.toml hold, no two rooms of a package import each other in a circle, only ``forcectl.cli``
parses arguments, and forcectl 0.1's module paths still import (with a DeprecationWarning)."""
from __future__ import annotations

import ast
import importlib
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "forcectl"
LINT = [sys.executable, "-c", "import sys; from importlinter.cli import lint_imports_command; "
                              "sys.exit(lint_imports_command())"]


def _lint(cwd: Path, src: Path) -> subprocess.CompletedProcess:
    return subprocess.run([*LINT, "--no-cache"], cwd=cwd, capture_output=True, text=True, timeout=300,
                          env={"PYTHONPATH": str(src), "PATH": "/usr/bin:/bin"})


def test_the_import_contracts_hold():
    r = _lint(ROOT, ROOT / "src")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 broken" in r.stdout and "5 kept" in r.stdout, r.stdout


@pytest.mark.parametrize("module, line, contract", [
    ("control/hybrid_law.py", "import forcectl.plants.rigid", "a controller never sees a plant"),
    ("task/surfaces.py", "import forcectl.sim.loop", "the task and the robot model import no simulation"),
    ("report/plots.py", "import forcectl.sim.experiment", "the report reads results and never runs a simulation"),
    ("model/robot.py", "import forcectl.cli.main", "floors"),
])
def test_a_planted_violation_breaks_its_contract(tmp_path, module, line, contract):
    """The contracts can fail: one forbidden import planted in a copy of the package breaks them."""
    shutil.copytree(SRC, tmp_path / "src" / "forcectl", ignore=shutil.ignore_patterns("__pycache__", "*.urdf"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    f = tmp_path / "src" / "forcectl" / module
    f.write_text(f.read_text() + f"\n{line}  # planted\n")
    r = _lint(tmp_path, tmp_path / "src")
    assert r.returncode == 1, r.stdout + r.stderr
    broken = [ln for ln in r.stdout.splitlines() if ln.endswith("BROKEN")]
    assert any(ln.startswith(contract) for ln in broken), r.stdout


def _sibling_cycles(graph: grimp.ImportGraph, package: str) -> list[list[str]]:
    """Cycles among the direct children of ``package`` (each child with everything under it)."""
    children = sorted(graph.find_children(package))
    edges: dict[str, set[str]] = {c: set() for c in children}
    for a in children:
        for b in children:
            if a != b and graph.find_matching_direct_imports(import_expression=f"{a}.** -> {b}.**") + \
                    graph.find_matching_direct_imports(import_expression=f"{a} -> {b}.**") + \
                    graph.find_matching_direct_imports(import_expression=f"{a}.** -> {b}") + \
                    graph.find_matching_direct_imports(import_expression=f"{a} -> {b}"):
                edges[a].add(b)
    cycles, state = [], {c: 0 for c in children}
    stack: list[str] = []

    def visit(u: str) -> None:
        state[u] = 1
        stack.append(u)
        for v in sorted(edges[u]):
            if state[v] == 1:
                cycles.append(stack[stack.index(v):] + [v])
            elif state[v] == 0:
                visit(v)
        stack.pop()
        state[u] = 2

    for c in children:
        if state[c] == 0:
            visit(c)
    return cycles


def test_no_import_cycle_at_any_level():
    """Every package's rooms import each other without a cycle (type-only imports aside), the three
    cycles of 0.1 (cli-compare-report, figures-results, theory-gain_advice) included."""
    g = grimp.build_graph("forcectl", exclude_type_checking_imports=True)
    packages = sorted(m for m in g.modules if g.find_children(m))
    assert {"forcectl", "forcectl.theory", "forcectl.results", "forcectl.cli", "forcectl.report"} <= set(packages)
    found = {p: c for p in packages if (c := _sibling_cycles(g, p))}
    assert not found, found


def test_the_cycle_finder_finds_a_cycle():
    g = grimp.ImportGraph()
    for m in ("pkg", "pkg.a", "pkg.b", "pkg.c", "pkg.c.x"):
        g.add_module(m)
    g.add_import(importer="pkg.a", imported="pkg.b")
    g.add_import(importer="pkg.b", imported="pkg.c.x")
    g.add_import(importer="pkg.c.x", imported="pkg.a")
    assert _sibling_cycles(g, "pkg") == [["pkg.a", "pkg.b", "pkg.c", "pkg.a"]]


def test_only_the_command_line_parses_arguments():
    users = []
    for f in SRC.rglob("*.py"):
        tree = ast.parse(f.read_text())
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if any(n.split(".")[0] == "argparse" for n in names):
                users.append(f.relative_to(SRC).as_posix())
    assert users and all(u.startswith("cli/") for u in users), users


def test_moved_modules_import_from_their_old_path_with_a_warning():
    from forcectl.util.moved import MOVED

    for old, new in MOVED.items():
        sys.modules.pop(old, None)
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            mod = importlib.import_module(old)
        assert mod is importlib.import_module(new), old
        assert [str(x.message) for x in w if issubclass(x.category, DeprecationWarning)] == [
            f"{old} moved to {new}; the old path goes in the next release"], old
        assert not (SRC / (old.removeprefix("forcectl.").replace(".", "/") + ".py")).exists(), old
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("forcectl.no_such_module")


def test_the_finder_of_moved_paths_is_installed_once_and_first(monkeypatch):
    from forcectl.util import moved

    others = [f for f in sys.meta_path if not isinstance(f, moved._MovedFinder)]
    monkeypatch.setattr(sys, "meta_path", list(others))
    moved.install()
    moved.install()
    assert isinstance(sys.meta_path[0], moved._MovedFinder) and sys.meta_path[1:] == others
    sys.modules.pop("forcectl.loop", None)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        import forcectl.loop  # noqa: F401 - the warning points at the importer, not at forcectl's loader
    assert [str(x.message) for x in w if x.category is DeprecationWarning] == [
        "forcectl.loop moved to forcectl.sim.loop; the old path goes in the next release"]
    assert all(x.filename != moved.__file__ for x in w)  # (the exact line differs under a mutation trampoline)
    assert sys.modules["forcectl.loop"] is importlib.import_module("forcectl.sim.loop")


def test_the_public_api_is_where_users_find_it():
    import forcectl

    for name in ("run", "build", "load_scenario", "Scenario", "Result", "load_robot", "RobotModel", "Plane",
                 "Sphere", "Constraint", "ForcectlError", "DivergenceError"):
        assert hasattr(forcectl, name), name
    from forcectl.cli import main

    assert main(["scenario", "list"]) == 0


def test_every_module_is_in_exactly_one_mutation_group():
    """tools/mutation.py's groups cover the package: each module of src/forcectl is mutated by one group,
    and every group names files that exist and tests that exist."""
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        mutation = importlib.import_module("mutation")
    finally:
        sys.path.remove(str(ROOT / "tools"))
    modules = sorted(str(p.relative_to(SRC)) for p in SRC.rglob("*.py"))
    owner: dict[str, list[str]] = {}
    names: dict[str, set[str]] = {}  # test file → its test functions (each file parsed once)
    for group, (files, tests) in mutation.GROUPS.items():
        for f in files:
            assert (SRC / f).is_file(), (group, f)
            owner.setdefault(f, []).append(group)
        for t in tests:
            path, _, name = t.partition("::")
            assert (ROOT / path).is_file(), (group, t)
            if name:
                if path not in names:
                    tree = ast.parse((ROOT / path).read_text())
                    names[path] = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
                assert name in names[path], (group, t)
    assert [m for m in modules if m not in owner] == []
    assert {m: g for m, g in owner.items() if len(g) > 1} == {}
