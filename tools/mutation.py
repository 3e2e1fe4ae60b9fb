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
reason in ``docs/mutation-report.md`` and removed from the denominator there.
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
    out = _mutmut(dest, "results", "--all", "true", capture=True).stdout
    res = {}
    for line in out.splitlines():
        name, _, status = line.strip().partition(": ")
        if name.startswith("forcectl."):
            res[name] = status.strip()
    return res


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
    dest = WORK / group
    res = json.loads((dest / "results.json").read_text())
    for name, status in res.items():
        if status in ("survived", "no tests"):
            print(_mutmut(dest, "show", name, capture=True).stdout.rstrip())
            print()


def score() -> None:
    print("| group | mutants | killed | survived | no tests | killed/all |")
    print("|---|---|---|---|---|---|")
    for group in GROUPS:
        f = WORK / group / "results.json"
        if f.is_file():
            print(summary_line(group, json.loads(f.read_text())))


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
