"""What users do to scenario files: a property-based test (Hypothesis) of the whole command line.

Valid scenarios (``a465-paper`` and ``a465-testbed``, shortened to a few samples) are mutated —
keys deleted, values replaced by another type, NaN, ±inf, huge, negative, zero or empty values,
lists made too long or too short, unknown keys inserted at every level — and each mutated file is
given to ``forcectl run`` exactly as a user would. Every outcome must be exit 0, 1 or 2 with a
message on stderr for 1 and 2, and never a traceback or an internal error. A mutation that still
validates but asks for a run of more than ``MAX_RUN_SAMPLES`` samples is checked through the same
path the CLI takes up to the simulation (load, preflight, output folder), not simulated.

The number of mutations tried is printed at the end (``-s`` shows it) and kept in
``MUTATIONS_TRIED``.
"""
from __future__ import annotations

import contextlib
import copy
import io
import math
import os
from pathlib import Path

import pytest
import yaml

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from forcectl.cli.main import main  # noqa: E402
from forcectl.errors import ForcectlError  # noqa: E402
from forcectl.scenario import Scenario, builtin_scenario_text, load_scenario  # noqa: E402

MAX_RUN_SAMPLES = 40
MUTATIONS_TRIED = {"total": 0, "exit": {}, "validated_only": 0}


def _base(name: str) -> dict:
    d = yaml.safe_load(builtin_scenario_text(name))
    d["timing"]["t_end"] = d["timing"]["t_start"] + 0.035  # 6 samples
    return d


BASES = {"a465-paper": _base("a465-paper"), "a465-testbed": _base("a465-testbed")}


def _paths(node, prefix=()):
    """Every key path of the document (mapping keys and list indices)."""
    out = []
    if isinstance(node, dict):
        for k, v in node.items():
            out.append(prefix + (k,))
            out.extend(_paths(v, prefix + (k,)))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.append(prefix + (i,))
            out.extend(_paths(v, prefix + (i,)))
    return out


def _containers(node, prefix=()):
    out = [prefix] if isinstance(node, dict) else []
    if isinstance(node, dict):
        for k, v in node.items():
            out.extend(_containers(v, prefix + (k,)))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.extend(_containers(v, prefix + (i,)))
    return out


def _get(doc, path):
    for p in path:
        doc = doc[p]
    return doc


ODD_VALUES = st.one_of(
    st.sampled_from([None, True, False, "", "text", "1e3", [], {}, [1, 2], {"a": 1}, 0, -1, -1.0, 0.0,
                     math.nan, math.inf, -math.inf, 1e308, -1e308, 1e-300, 10 ** 30, 3, [math.nan] * 3,
                     [0.0, 0.0, 0.0], [1.0] * 7, "../../escape", "/abs/path"]),
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(min_value=-10 ** 6, max_value=10 ** 6),
    st.text(max_size=6),
)


@st.composite
def mutations(draw):
    name = draw(st.sampled_from(sorted(BASES)))
    doc = copy.deepcopy(BASES[name])
    done = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["delete", "replace", "replace", "resize", "unknown"]))
        if kind == "unknown":
            where = draw(st.sampled_from(_containers(doc)))
            key = draw(st.sampled_from(["bogus", "K_r", "T_end", "typ", "seed2"]))
            _get(doc, where)[key] = draw(ODD_VALUES)
            done.append(("unknown", where + (key,)))
            continue
        paths = _paths(doc)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent, key = _get(doc, path[:-1]), path[-1]
        if kind == "delete":
            del parent[key]
        elif kind == "resize" and isinstance(parent[key], list):
            v = parent[key]
            parent[key] = v[:-1] if draw(st.booleans()) and v else v + v[:1] + [0.5]
        else:
            parent[key] = draw(ODD_VALUES)
        done.append((kind, path))
    return name, doc, done


def _long(doc) -> bool:
    try:
        sc = Scenario.from_dict(doc)
    except ForcectlError:
        return False
    return (sc.timing.t_end - sc.timing.t_start) / sc.timing.T > MAX_RUN_SAMPLES


@settings(max_examples=int(os.environ.get("FORCECTL_MUTATIONS", "120")), deadline=None, derandomize=not os.environ.get("FORCECTL_MUTATIONS_RANDOM"), print_blob=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                 HealthCheck.data_too_large])
@given(m=mutations())
def test_every_mutation_exits_0_1_or_2_with_a_message(tmp_path, m):
    name, doc, done = m
    n = MUTATIONS_TRIED["total"] = MUTATIONS_TRIED["total"] + 1
    f = tmp_path / f"m{n}.yaml"
    f.write_text(yaml.safe_dump(doc, allow_unicode=True))
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        if _long(doc):  # valid but long: the path the CLI takes up to the simulation
            from forcectl.util import outdir
            from forcectl.sim.preflight import preflight

            MUTATIONS_TRIED["validated_only"] += 1
            try:
                sc = load_scenario(str(f))
                preflight(sc, quiet=True)
                outdir.prepare(tmp_path / f"o{n}", key="mutation", explicit=False)
                outdir.release(tmp_path / f"o{n}")
                code = 0
            except ForcectlError as exc:
                print(f"error: {exc}", file=err)
                code = 2
        else:
            code = main(["run", str(f), "--out", str(tmp_path / f"o{n}"), "-q", "--no-figures"])
    msg = err.getvalue()
    MUTATIONS_TRIED["exit"][code] = MUTATIONS_TRIED["exit"].get(code, 0) + 1
    assert code in (0, 1, 2), (done, code, msg)
    assert "Traceback" not in msg and "internal error" not in msg, (done, msg)
    if code:
        assert msg.strip().startswith("error:"), (done, msg)


def test_report_mutations_tried():
    """Runs after the property (file order): prints how many mutations were tried and their outcomes."""
    if MUTATIONS_TRIED["total"]:
        print(f"\nmutations tried: {MUTATIONS_TRIED['total']}, exit statuses {MUTATIONS_TRIED['exit']}, "
              f"validated without simulating: {MUTATIONS_TRIED['validated_only']}")
        assert set(MUTATIONS_TRIED["exit"]) <= {0, 1, 2}
