"""What users do to study files and sweep command lines: a property-based test (Hypothesis).

A small valid study (``a465-paper`` shortened to a few samples, a grid axis and a drawn axis) is
mutated — keys deleted, values replaced by another type, NaN, ±inf, huge, negative, zero or empty
values, grids and sample counts far past the cap, unknown keys inserted — and the ``forcectl sweep``
command line around it gets bad option values (``--workers``, ``--scheduler``, ``--set``). Each
outcome must be exit 0, 2 or 3 with a message on stderr for 2 and 3: never a traceback, an internal
error or a hang (a study over the cap is refused before any run is generated). A mutation that still
validates but has more than ``MAX_STUDY_RUNS`` runs is checked through load_study only, not run.
"""
from __future__ import annotations

import contextlib
import copy
import io
import math
import os
import time

import pytest
import yaml

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from forcectl.cli.main import main  # noqa: E402
from forcectl.errors import ForcectlError  # noqa: E402
from forcectl.studies.study import load_study  # noqa: E402

MAX_STUDY_RUNS = 2
TRIED = {"total": 0, "exit": {}, "validated_only": 0}

BASE = {"name": "mut", "base": "a465-paper", "set": ["timing.t_end=15.035"], "seed": 1, "samples": 1,
        "axes": {"controller.k_d": {"values": [40.0, 60.0]}, "controller.k_f": {"uniform": [8.0, 12.0]}}}

ODD = st.one_of(
    st.sampled_from([None, True, "", "text", [], {}, [1, 2], {"a": 1}, 0, -1, -1.0, 0.0, math.nan, math.inf,
                     -math.inf, 1e308, 1e9, 1e8, 10 ** 30, [0, 1, math.inf], [1, 2, 1e9], [1, 2, 0.5],
                     [0, 1, 1e-300], "../../escape", "/abs", ".", "a/b", "\x01"]),
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(min_value=-10 ** 12, max_value=10 ** 12),
    st.text(max_size=5),
)
AXES = st.sampled_from([{"values": []}, {"linspace": [1, 2, 1e9]}, {"linspace": [1, 2, math.inf]},
                        {"logspace": [-1, 2, 3]}, {"range": [0, 1, 1e-12]}, {"range": [0, 1, -1]},
                        {"uniform": [2, 1]}, {"integers": [0, 10 ** 20]}, {"normal": [0, -1]},
                        {"values": [1], "size": 2}, {"log_uniform": [0, 1]}, {"bogus": [1]}])
OPTIONS = st.lists(st.sampled_from([
    ["--workers", "-2"], ["--workers", "0"], ["--workers", "x"], ["--workers", "1e9"], ["--scheduler", "garbage"],
    ["--scheduler", "missing.json"], ["--scheduler", ""], ["--set", "samples=1e8"], ["--set", "samples=-1"],
    ["--set", "name="], ["--set", "=1"], ["--set", "axes"], ["--set", "axes.controller.k_d.values=[]"],
    ["--set", "seed=nan"], ["--timeseries"], ["--bogus"]]), max_size=2)


def _paths(node, prefix=()):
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


def _get(doc, path):
    for p in path:
        doc = doc[p]
    return doc


@st.composite
def mutations(draw):
    doc = copy.deepcopy(BASE)
    done = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["delete", "replace", "replace", "axis", "unknown"]))
        if kind == "axis":
            doc.setdefault("axes", {})
            if not isinstance(doc["axes"], dict):
                doc["axes"] = {}
            path = draw(st.sampled_from(["controller.k_d", "controller.K_R", "plant.h", "controller", "nope.x", ""]))
            doc["axes"][path] = draw(AXES)
            done.append(("axis", path))
            continue
        if kind == "unknown":
            doc[draw(st.sampled_from(["bogus", "Samples", "axis"]))] = draw(ODD)
            done.append(("unknown",))
            continue
        paths = _paths(doc)
        path = draw(st.sampled_from(paths))
        parent, key = _get(doc, path[:-1]), path[-1]
        if kind == "delete":
            del parent[key]
        else:
            parent[key] = draw(ODD)
        done.append((kind, path))
    return doc, done, draw(OPTIONS)


def _runs(path) -> int | None:
    try:
        return len(load_study(str(path)).runs)
    except ForcectlError:
        return None


@settings(max_examples=int(os.environ.get("FORCECTL_STUDY_MUTATIONS", "40")), deadline=None,
          derandomize=not os.environ.get("FORCECTL_MUTATIONS_RANDOM"), print_blob=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                 HealthCheck.data_too_large])
@given(m=mutations())
def test_every_study_mutation_exits_0_2_or_3_with_a_message(tmp_path, m):
    doc, done, options = m
    n = TRIED["total"] = TRIED["total"] + 1
    f = tmp_path / f"s{n}.yaml"
    f.write_text(yaml.safe_dump(doc, allow_unicode=True))
    argv = ["sweep", str(f), "--out", str(tmp_path / f"o{n}"), "-q", "--no-figures",
            *[a for o in options for a in o]]
    if "--workers" not in argv and "--scheduler" not in argv:
        argv += ["--workers", "1"]
    err = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        runs = _runs(f) if not options else None
        if runs is not None and runs > MAX_STUDY_RUNS:
            TRIED["validated_only"] += 1
            code = 0
        else:
            code = main(argv)
    msg = err.getvalue()
    TRIED["exit"][code] = TRIED["exit"].get(code, 0) + 1
    assert code in (0, 2, 3), (done, options, code, msg)
    assert "Traceback" not in msg and "internal error" not in msg, (done, options, msg)
    if code:
        assert "error:" in msg, (done, options, msg)
    assert time.perf_counter() - t0 < 120, (done, options)  # refused or run: never a hang


def test_report_study_mutations_tried():
    """The counts of the property test above (``-s`` shows them)."""
    print(f"\nstudy mutations tried: {TRIED['total']}, exit statuses {TRIED['exit']}, "
          f"validated only (over {MAX_STUDY_RUNS} runs): {TRIED['validated_only']}")
    assert TRIED["total"] == 0 or sum(TRIED["exit"].values()) == TRIED["total"]
