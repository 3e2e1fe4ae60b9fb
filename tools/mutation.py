"""Mutation testing of forcectl's core, one module group at a time (mutmut 3.x).

Each group is mutated in a scratch copy of the repository (``.mutation/<group>/``, git-ignored) with
its own fast test selection, so a run never touches the working tree and groups can be run one by
one on a slow machine. The base configuration is ``[tool.mutmut]`` in ``pyproject.toml``; this
script overrides ``only_mutate`` and the test selection per group.

Usage::

    python tools/mutation.py list                 # the groups, their files and tests
    python tools/mutation.py run GROUP [GROUP…]   # mutate and test (slow: minutes to an hour per group)
    python tools/mutation.py survivors GROUP      # the surviving mutants of a finished run, as diffs
    python tools/mutation.py score                # killed / total per finished group, as a table

``pip install -e '.[test,mutation]'`` installs mutmut. The score counts a mutant as killed when a
selected test failed (or timed out) on it; "no tests" (no selected test calls the mutated
function) and "survived" both count against the score. Equivalent mutants are listed with the
reason in ``tests/MUTATION.md`` and removed from the denominator there.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORK = ROOT / ".mutation"

#: group → (files to mutate, relative to src/forcectl; the tests that check them)
GROUPS: dict[str, tuple[list[str], list[str]]] = {
    "control": (["control/hybrid_law.py", "control/hybrid_observer.py", "control/full_state.py",
                 "control/backward_difference.py", "control/dirty_derivative.py"],
                ["tests/test_oracle_hybrid_law.py",
                 "tests/test_fast_paths.py::test_controller_m1_fast_branch_equals_general_branch",
                 "tests/test_fast_paths.py::test_lyapunov_by_kinetic_energy_equals_quadratic_form",
                 "tests/test_baselines.py::test_backward_difference_reproduces_the_difference_quotient_exactly_on_a_ramp",
                 "tests/test_baselines.py::test_dirty_derivative_filter",
                 "tests/test_baselines.py::test_full_state_uses_the_tachometer_only",
                 "tests/test_baselines.py::test_hybrid_law_reproduces_the_paper_controllers_torque",
                 "tests/test_baselines.py::test_switch_free_motion_to_contact",
                 "tests/test_mutation_kills.py"]),
    "surfaces": (["surfaces.py"], ["tests/test_surfaces.py", "tests/test_oracle_hybrid_law.py",
                                   "tests/test_mutation_kills.py"]),
    "robot": (["robot.py"], ["tests/test_robot.py", "tests/test_surfaces.py", "tests/test_oracle_hybrid_law.py"]),
    "reference": (["reference.py"], ["tests/test_reference.py", "tests/test_properties.py"]),
    "rigid": (["plants/rigid.py", "plants/base.py"], ["tests/test_properties.py", "tests/test_fast_paths.py"]),
    "loop": (["loop.py"], ["tests/test_properties.py", "tests/test_fast_paths.py", "tests/test_closed_loop.py"]),
    "theory": (["theory.py"], ["tests/test_theory.py", "tests/test_theorem_bounds.py"]),
    "sensors": (["sensors.py"], ["tests/test_sensors.py", "tests/test_properties.py"]),
    "metrics": (["results.py"], ["tests/test_properties.py", "tests/test_closed_loop.py"]),
}


def _copy_tree(dest: Path) -> None:
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in ("src", "tests"):
        shutil.copytree(ROOT / name, dest / name, ignore=ignore)
    shutil.copy2(ROOT / "pyproject.toml", dest / "pyproject.toml")


def _configure(dest: Path, files: list[str], tests: list[str]) -> None:
    """Replace the [tool.mutmut] table of the copy's pyproject with this group's selection."""
    py = (dest / "pyproject.toml").read_text()
    py = re.sub(r"\n\[tool\.mutmut\][^\[]*", "\n", py)
    tests = [t for t in tests if (ROOT / t.split("::")[0]).is_file()]
    py += ("\n[tool.mutmut]\nsource_paths = [\"src\"]\n"
           f"only_mutate = {json.dumps(['*forcectl/' + f for f in files])}\n"
           f"pytest_add_cli_args_test_selection = {json.dumps(tests)}\n")
    (dest / "pyproject.toml").write_text(py)


def _mutmut(dest: Path, *args: str, capture: bool = False) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("mutmut")
    return subprocess.run([str(exe), *args], cwd=dest, text=True,
                          capture_output=capture, env={**os.environ, "PYTHONWARNINGS": "ignore"})


def _results(dest: Path) -> dict[str, str]:
    """Mutant name → status, read from mutmut's ``.meta`` files (what ``mutmut results --all`` prints)."""
    from mutmut.stats import status_by_exit_code

    res = {}
    for meta in sorted((dest / "mutants").rglob("*.py.meta")):
        try:
            codes = json.loads(meta.read_text()).get("exit_code_by_key", {})
        except ValueError:  # being rewritten by a run in progress
            continue
        for name, code in codes.items():
            res[name] = status_by_exit_code[code]
    return res


_FUNCS: dict[Path, dict[str, list[str]]] = {}


def _functions(src: Path) -> dict[str, list[str]]:
    """name → source lines of every function in a mutated file (parsed once per file)."""
    import ast

    if src not in _FUNCS:
        text = src.read_text()
        lines = text.splitlines()
        _FUNCS[src] = {node.name: lines[node.lineno - 1:node.end_lineno] for node in ast.walk(ast.parse(text))
                       if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and "__mutmut_" in node.name}
    return _FUNCS[src]


def _diff(dest: Path, name: str) -> str:
    """The mutant as a unified diff against the original function (from the mutated source mutmut wrote)."""
    import difflib

    module, _, func = name.rpartition(".")
    src = dest / "mutants" / "src" / Path(*module.split(".")).with_suffix(".py")
    funcs = _functions(src)
    base = func.rsplit("__mutmut_", 1)[0]
    orig, mut = funcs.get(base + "__mutmut_orig"), funcs.get(func)
    if orig is None or mut is None:
        return f"(source of {name} not found)"
    d = difflib.unified_diff(orig[1:], mut[1:], lineterm="", n=0)
    return "\n".join(line for line in list(d)[2:] if not line.startswith("@@"))


def run(group: str, children: int) -> None:
    files, tests = GROUPS[group]
    dest = WORK / group
    _copy_tree(dest)
    _configure(dest, files, tests)
    subprocess.run(["git", "init", "-q", "."], cwd=dest, check=False)
    with open(dest / "run.log", "w") as log:
        subprocess.run([str(Path(sys.executable).with_name("mutmut")), "run", "--max-children", str(children)],
                       cwd=dest, stdout=log, stderr=subprocess.STDOUT, text=True,
                       env={**os.environ, "PYTHONWARNINGS": "ignore"})
    res = _results(dest)
    (dest / "results.json").write_text(json.dumps(res, indent=1, ensure_ascii=False))
    print(summary_line(group, res))


def counts(res: dict[str, str]) -> dict[str, int]:
    c: dict[str, int] = {}
    for s in res.values():
        c[s] = c.get(s, 0) + 1
    return c


def summary_line(group: str, res: dict[str, str]) -> str:
    c = counts(res)
    total = len(res)
    killed = c.get("killed", 0) + c.get("timeout", 0)
    return (f"| {group} | {total} | {killed} | {c.get('survived', 0)} | {c.get('no tests', 0)} | "
            f"{100.0 * killed / max(total, 1):.1f} % |")


def survivors(group: str) -> None:
    """The surviving and untested mutants of a finished run, each with its diff (Markdown)."""
    dest = WORK / group
    res = _results(dest)
    for name, status in res.items():
        if status in ("survived", "no tests"):
            print(f"- `{name}` ({status})\n\n```diff\n{_diff(dest, name)}\n```\n")


def score() -> None:
    print("| group | mutants | killed | survived | no tests | killed/all |")
    print("|---|---|---|---|---|---|")
    for group in GROUPS:
        if (WORK / group / "mutants").is_dir():
            print(summary_line(group, _results(WORK / group)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list")
    r = sub.add_parser("run")
    r.add_argument("groups", nargs="+", choices=list(GROUPS))
    r.add_argument("--children", type=int, default=os.cpu_count() or 2)
    s = sub.add_parser("survivors")
    s.add_argument("group", choices=list(GROUPS))
    sub.add_parser("score")
    a = ap.parse_args()
    if a.cmd == "list":
        for g, (files, tests) in GROUPS.items():
            print(f"{g}: {' '.join(files)}  <-  {' '.join(tests)}")
    elif a.cmd == "run":
        for g in a.groups:
            run(g, a.children)
    elif a.cmd == "survivors":
        survivors(a.group)
    else:
        score()


if __name__ == "__main__":
    main()
