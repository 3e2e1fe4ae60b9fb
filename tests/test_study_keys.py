"""The content keys of a study's runs (forcectl.studies.study.scenario_key) and the resume state they name.

A run's key names its part file, so resuming trusts it: two runs whose resolved scenarios differ in
any field must have different keys, and a part file is the result of the run whose key it holds.
The first is checked as a property over every field of the resolved scenario (each number and
flag changed alone, through the very function that makes a study's runs); the second on part files
written, renamed and read back.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from forcectl.scenario import load_scenario
from forcectl.studies.study import StudySpec, _make_run, scenario_key
from forcectl.studies.sweep import _read_parts, _write_part


def _leaves(node, path=()):
    """(key path, value) of every number and flag of a resolved scenario mapping (lists whole)."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, path + (k,))
    elif isinstance(node, bool) or (isinstance(node, (int, float)) and math.isfinite(node)):
        yield path, node
    elif isinstance(node, list) and node and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                 for x in node):
        yield path, node


def _changed(v):
    if isinstance(v, bool):
        return not v
    if isinstance(v, int):
        return v + 1
    if isinstance(v, float):
        return v * (1 + 1e-9) if v else 1e-9
    return [*v[:-1], _changed(v[-1])]  # a list: its last entry changed


def _get(d, path):
    for k in path:
        d = d[k]
    return d


@pytest.mark.parametrize("name", ["a465-paper", "a465-testbed"])
def test_every_field_of_the_resolved_scenario_changes_the_run_key(name):
    """Each number, flag and numeric list of the resolved scenario changed alone (a relative 1e-9 for a
    float: still a different run) gives a run whose resolved scenario holds the new value and whose key
    differs from the base run's; the run's name and description (index, study name) do not enter."""
    from forcectl.errors import StudyError

    base = load_scenario(name).to_dict()
    spec = StudySpec(name="keys", base=name, axes={"controller.k_d": {"values": [1.0]}})
    key0 = _make_run(0, {}, base, spec, "test").key
    assert _make_run(17, {}, base, StudySpec(name="other", base=name, axes=spec.axes), "x").key == key0
    tried = 0
    keys = {key0}
    for path, v in _leaves(base):
        if path[0] in ("name", "description"):
            continue
        new = _changed(v)
        try:
            run = _make_run(1, {".".join(path): new}, base, spec, "test")
        except StudyError:  # the schema refuses this value (an enum-like integer, a bound): not a run
            continue
        got = _get(run.scenario, path)
        if got == v:  # normalised back by the schema (e.g. a unit vector): the same run
            assert run.key == key0, path
            continue
        assert got == new, path  # the resolved scenario keeps the value exactly
        assert run.key != key0, path
        keys.add(run.key)
        tried += 1
    assert tried >= 30 and len(keys) == tried + 1  # and no two changed fields collide


def test_the_key_is_of_the_content_not_of_its_layout():
    """The same content in another key order, or with ints written as floats where the JSON is the
    same, gives the same key; a nested change, NaN against None, and a list's order do not."""
    sc = load_scenario("a465-paper").to_dict()
    k = scenario_key(sc)
    assert scenario_key(dict(reversed(list(sc.items())))) == k
    assert scenario_key({**sc, "name": "other", "description": "words"}) == k
    assert len(k) == 16 and int(k, 16) >= 0
    a = {"x": {"y": [1.0, 2.0]}, "z": None}
    assert scenario_key(a) != scenario_key({"x": {"y": [2.0, 1.0]}, "z": None})
    assert scenario_key(a) != scenario_key({"x": {"y": [1.0, 2.0]}, "z": float("nan")})
    assert scenario_key(a) != scenario_key({"x": {"y": [1.0, 2.0, 3.0]}, "z": None})
    assert scenario_key(a) != scenario_key({"x": {"y": [1.0, 2.0]}})


def _result(key: str, rms: float) -> dict:
    return {"key": key, "status": "ok", "divergence_time": math.nan, "divergence_quantity": None,
            "divergence_value": math.nan, "divergence_hint": None, "error": None, "wall_s": 0.5,
            "metrics": {"rms_delta_lambda": rms}, "timeseries": None}


def test_a_part_file_renamed_to_another_runs_key_is_refused(tmp_path):
    """Part files are named by key and hold their key: one copied or renamed under another run's key
    is not that run's result (it is computed again), and an unreadable one is ignored too."""
    (tmp_path / "parts").mkdir()
    ka, kb, kc = "a" * 16, "b" * 16, "c" * 16
    _write_part(tmp_path, _result(ka, 1.0), "s1")
    _write_part(tmp_path, _result(kb, 2.0), "s1")
    parts = _read_parts(tmp_path)
    assert set(parts) == {ka, kb} and parts[kb]["metrics_json"] == '{"rms_delta_lambda": 2.0}'
    (tmp_path / "parts" / f"{kb}.parquet").unlink()
    (tmp_path / "parts" / f"{ka}.parquet").rename(tmp_path / "parts" / f"{kb}.parquet")  # a's result under b's name
    (tmp_path / "parts" / f"{kc}.parquet").write_bytes(b"PAR1 not a parquet file")
    assert _read_parts(tmp_path) == {}
    _write_part(tmp_path, _result(ka, 1.0), "s2")
    assert set(_read_parts(tmp_path)) == {ka}
    # an unreadable file read first (its name sorts before the others) does not hide the rest
    (tmp_path / "parts" / f"{'0' * 16}.parquet").write_bytes(b"")
    assert set(_read_parts(tmp_path)) == {ka}


def test_the_table_of_a_study_marks_a_run_with_a_foreign_part_pending(tmp_path):
    from forcectl.studies.study import build_study
    from forcectl.studies.sweep import _table

    spec = StudySpec(name="two", base="a465-paper", set=["timing.t_end=15.1"],
                     axes={"controller.k_d": {"values": [50.0, 60.0]}})
    st = build_study(spec)
    ka, kb = (r.key for r in st.runs)
    assert ka != kb
    (tmp_path / "parts").mkdir()
    _write_part(tmp_path, _result(ka, 1.5), "s1")
    (tmp_path / "parts" / f"{ka}.parquet").rename(tmp_path / "parts" / f"{kb}.parquet")
    df = _table(st, _read_parts(tmp_path), tmp_path)
    assert list(df["status"]) == ["pending", "pending"]
    _write_part(tmp_path, _result(ka, 1.5), "s1")
    df = _table(st, _read_parts(tmp_path), tmp_path)
    assert list(df["status"]) == ["ok", "pending"] and df["rms_delta_lambda"].iloc[0] == 1.5
    assert np.isnan(df["rms_delta_lambda"].iloc[1])


def test_the_key_of_a_content_stays_the_same_across_sessions():
    """Folders written by an earlier session resume only if the same content still has the same key: the
    first 16 hex digits of the SHA-256 of the compact, key-sorted JSON (NaN as NaN) — checked against
    hashlib here, and against a key written out for a fixed mapping."""
    import hashlib
    import json

    body = {"b": [1.0, 2.5], "a": {"y": float("nan"), "x": 3}, "name": "ignored", "description": "ignored"}
    text = '{"a":{"x":3,"y":NaN},"b":[1.0,2.5]}'
    assert json.loads(text.replace("NaN", "null"))["b"] == [1.0, 2.5]
    assert scenario_key(body) == hashlib.sha256(text.encode()).hexdigest()[:16]


def test_a_part_file_holds_every_result_column_with_its_type_and_the_time_series(tmp_path):
    """The part row read back with pyarrow alone: each result column under its name and Arrow type (also
    when its value is None), the session, the metrics as JSON; a result with a time series also writes
    timeseries/<key>.parquet with its columns."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from forcectl.studies.sweep import RESULT_COLUMNS

    (tmp_path / "parts").mkdir()
    (tmp_path / "timeseries").mkdir()
    key = "d" * 16
    res = {"key": key, "status": "diverged", "divergence_time": 17.25, "divergence_quantity": "q_tilde",
           "divergence_value": 3.5, "divergence_hint": "lower k_d", "error": None, "wall_s": 0.75,
           "metrics": {"rms_z": 1e-4}, "timeseries": {"t": np.array([15.0, 15.007]), "q1": np.array([0.1, 0.2])}}
    row = _write_part(tmp_path, res, "session-1")
    table = pq.read_table(tmp_path / "parts" / f"{key}.parquet")
    want_types = {"key": pa.string(), "status": pa.string(), "divergence_time": pa.float64(),
                  "divergence_quantity": pa.string(), "divergence_value": pa.float64(), "divergence_hint": pa.string(),
                  "error": pa.string(), "wall_s": pa.float64(), "computed_in": pa.string(), "metrics_json": pa.string()}
    assert {f.name: f.type for f in table.schema} == want_types
    assert set(RESULT_COLUMNS) <= set(want_types)
    got = table.to_pylist()[0]
    assert got == {"key": key, "status": "diverged", "divergence_time": 17.25, "divergence_quantity": "q_tilde",
                   "divergence_value": 3.5, "divergence_hint": "lower k_d", "error": None, "wall_s": 0.75,
                   "computed_in": "session-1", "metrics_json": '{"rms_z": 0.0001}'}
    assert row == got
    ts = pq.read_table(tmp_path / "timeseries" / f"{key}.parquet").to_pydict()
    assert ts == {"t": [15.0, 15.007], "q1": [0.1, 0.2]}
    # a failed run: every number None, still typed
    res2 = {"key": "e" * 16, "status": "failed", "error": "ScenarioError: x", "metrics": {}}
    _write_part(tmp_path, res2, "session-2")
    t2 = pq.read_table(tmp_path / "parts" / f"{'e' * 16}.parquet")
    assert {f.name: f.type for f in t2.schema} == want_types
    assert t2.to_pylist()[0]["divergence_time"] is None and t2.to_pylist()[0]["metrics_json"] == "{}"
    assert not (tmp_path / "timeseries" / f"{'e' * 16}.parquet").exists()
