"""A run's results (forcectl.results.result): Result, its columns, its CSV round trip, save, and every
metric of compute_metrics recomputed here from its definition on hand-written series.
"""
from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from forcectl.errors import OutputError
from forcectl.results import figures
from forcectl.results import result as R
from forcectl.results.result import Result, compute_metrics


# ----------------------------------- compute_metrics from the definitions, the CSV round trip, save
# ------------------------------------------------------------------------------ results.compute_metrics
def _metrics_result(N=8, n=2, m=1, T=0.5, meta=None, V=None):
    """A hand-made run: every signal a known function of the sample index k."""
    from forcectl.results.result import Result

    k = np.arange(N, dtype=float)
    t = 1.0 + T * k
    col = lambda f: np.stack([f(k, j) for j in range(n)], axis=1)  # noqa: E731
    sig = {
        "q": col(lambda k, j: 0.1 * k + j), "qd": col(lambda k, j: 0.1 * k + j - 0.01 * (j + 1) * (k % 3 - 1)),
        "qhat": col(lambda k, j: 0.1 * k + j + 0.002 * (k - 3)), "qdot": col(lambda k, j: 0.05 * k * (j + 1)),
        "qdot_o": col(lambda k, j: 0.05 * k * (j + 1) + 0.001 * (-1) ** k),
        "x": np.stack([k, 2 * k, -k], axis=1) * 0.01, "xd": np.stack([k + 1, 2 * k, -k - 2], axis=1) * 0.01,
        "lambda": (40.0 + k)[:, None] * np.ones((1, m)), "lambda_d": np.full((N, m), 42.0),
        "phi": (1e-5 * (k - 2))[:, None] * np.ones((1, m)),
        "tau": col(lambda k, j: (-1) ** k * (3.0 + k + j)),
        "V": np.array([1.0, 0.5, 0.6, 0.3, 0.31, 0.2, 0.25, 0.1][:N]) if V is None else V,
    }
    return Result(t=t, signals=sig, meta=dict(meta or {}))


def _rms_ref(a):
    a = np.asarray(a, float).ravel()
    return math.sqrt(sum(v * v for v in a) / len(a))


def test_compute_metrics_after_the_transient_from_the_definitions():
    from forcectl.results.result import compute_metrics

    r = _metrics_result(meta={"metrics_from": 2.0, "plot_window": [1.5, 4.5], "status": "ok"})
    out = compute_metrics(r)
    sel = r.t >= 2.0  # samples k = 2..7
    qt, z, xt = (r["q"] - r["qd"])[sel], (r["q"] - r["qhat"])[sel], (r["x"] - r["xd"])[sel]
    assert out["t_from"] == 2.0 and out["samples"] == 6 and out["status"] == "ok" and "note" not in out
    assert out["rms_q_tilde"] == pytest.approx(_rms_ref(qt), rel=1e-13)
    assert out["max_q_tilde"] == pytest.approx(np.abs(qt).max(), rel=1e-15)
    assert out["rms_q_tilde_per_joint"] == pytest.approx([_rms_ref(qt[:, 0]), _rms_ref(qt[:, 1])], rel=1e-13)
    assert out["rms_z"] == pytest.approx(_rms_ref(z), rel=1e-13) and out["max_z"] == pytest.approx(0.008, rel=1e-12)
    assert out["rms_z_per_joint"] == pytest.approx([_rms_ref(z[:, 0]), _rms_ref(z[:, 1])], rel=1e-13)
    nx = [math.sqrt(sum(v * v for v in row)) for row in xt]
    assert out["rms_cartesian_error"] == pytest.approx(_rms_ref(nx), rel=1e-13)
    assert out["max_cartesian_error"] == pytest.approx(max(nx), rel=1e-15)
    assert out["rms_cartesian_error_xyz"] == pytest.approx([0.01, 0.0, 0.02], rel=1e-13, abs=1e-16)
    assert out["rms_velocity_error"] == pytest.approx(0.001, rel=1e-12)
    dl = (40.0 + np.arange(8))[sel] - 42.0  # 0 .. 5
    assert out["rms_delta_lambda"] == pytest.approx(_rms_ref(dl), rel=1e-13) and out["max_delta_lambda"] == 5.0
    assert out["max_abs_phi"] == pytest.approx(5e-5, rel=1e-12)  # from t = 1.5 (k = 1) on: |1e-5 (k − 2)|, k = 7
    tau = r["tau"][sel]
    assert out["peak_torque"] == 11.0  # k = 7, joint 2: 3 + 7 + 1
    assert out["torque_variation_per_s"] == pytest.approx(np.abs(np.diff(tau, axis=0)).sum() / 2.5, rel=1e-13)
    V = r["V"][sel]  # 0.6, 0.3, 0.31, 0.2, 0.25, 0.1: increases 0.01 (> 1 % of 0.3) and 0.05
    assert out["V_increase_fraction"] == pytest.approx(2 / 5, rel=1e-15)
    assert out["V_max_increase"] == pytest.approx(0.05, rel=1e-12)
    assert out["V_max_relative_increase"] == pytest.approx(0.05 / 0.2, rel=1e-12)
    assert out["V_final"] == 0.1 and out["V_decay"] == pytest.approx(0.6, rel=1e-15)
    assert out["V_transient_increase_fraction"] == 0.0  # 1.0 → 0.5 only
    assert out["V_increase_tolerance"] == "dV > 0.01*max(V,1e-12) + 1e-15"
    # a looser tolerance does not count the 0.01 rise (3.3 % of 0.3)
    assert compute_metrics(r, v_tolerance=0.05)["V_increase_fraction"] == pytest.approx(1 / 5, rel=1e-15)
    # the window edge within 1e-12 counts, and an explicit t_from wins over the metadata
    assert compute_metrics(r, t_from=2.0 + 1e-13)["samples"] == 6
    assert compute_metrics(r, t_from=1.0)["samples"] == 8


def test_compute_metrics_edge_cases():
    from forcectl.results.result import Result, compute_metrics

    r = _metrics_result(meta={"metrics_from": 10.0, "status": "diverged"})
    out = compute_metrics(r)
    assert out["note"] == "the run ended before t = 10 s; metrics cover the whole run"
    assert out["t_from"] == 1.0 and out["samples"] == 8 and out["status"] == "diverged"
    assert out["max_abs_phi"] == pytest.approx(5e-5, rel=1e-12)  # no plot window: from the first sample
    assert out["V_transient_increase_fraction"] == pytest.approx(3 / 7, rel=1e-15)  # all 8 are before t_from
    empty = Result(t=np.zeros(0), signals={}, meta={})
    assert compute_metrics(empty) == {"t_from": 0.0, "samples": 0, "note": "no samples"}
    one = _metrics_result(N=1, V=np.array([2.0]))
    o1 = compute_metrics(one)
    assert "torque_variation_per_s" not in o1 and "V_increase_fraction" not in o1 and o1["peak_torque"] == 4.0
    nanv = _metrics_result(V=np.full(8, np.nan))
    nanv.signals["qdot_o"][3, 0] = np.nan
    o2 = compute_metrics(nanv)
    assert "V_final" not in o2 and "rms_velocity_error" not in o2
    zero = _metrics_result(V=np.array([0.0, 0.5, 0.6, 0.3, 0.31, 0.2, 0.25, 0.1]))
    assert "V_decay" not in compute_metrics(zero)
    free = _metrics_result(m=0)
    free.signals["lambda"] = np.zeros((8, 0))
    free.signals["lambda_d"] = np.zeros((8, 0))
    assert "rms_delta_lambda" not in compute_metrics(free) and "max_abs_phi" not in compute_metrics(free)


def test_result_csv_round_trip_save_and_its_errors(tmp_path):
    import json

    from forcectl.errors import OutputError
    from forcectl.results.result import Result, compute_metrics

    r = _metrics_result(meta={"metrics_from": 2.0, "status": "ok"})
    r.events = [{"t": 1.5, "kind": "switch", "detail": "to force control"}]
    p = tmp_path / "ts.csv"
    r.to_csv(p)
    header = p.read_text().splitlines()[0].split(",")
    assert header[0] == "t" and "q1" in header and "q2" in header and not p.read_text().startswith("#")
    back = Result.from_csv(p, meta={"name": "back"})
    assert back.meta == {"name": "back"} and np.array_equal(back.t, r.t)
    for k in ("q", "qd", "qhat", "x", "xd", "lambda", "lambda_d", "tau", "V"):
        assert np.array_equal(back[k].reshape(r[k].shape), r[k]), k  # %.17g: every value exactly
    assert Result.from_csv(p).meta == {"status": "unknown"}  # a bare time series: no status to claim
    head = tmp_path / "head.csv"
    head.write_text(",".join(header) + "\n")  # stopped before its first sample
    h = Result.from_csv(head)
    assert len(h.t) == 0 and h["q"].shape == (0, 2)
    single = _metrics_result(N=1, V=np.array([2.0]))
    single.to_csv(tmp_path / "one.csv")  # one row: still a table of one row
    s1 = Result.from_csv(tmp_path / "one.csv")
    assert s1.t.tolist() == [1.0] and np.array_equal(s1["q"], single["q"])
    r.meta["numpy"] = {"array": np.array([1.5, 2.0]), "int": np.int64(3), "bool": np.bool_(True), "nan": np.nan,
                       "tuple": (1, np.float64(np.inf)), 7: "key"}
    out = r.save(tmp_path / "a" / "b", scenario_yaml="name: x\n", figures=False)
    assert out == tmp_path / "a" / "b" and sorted(f.name for f in out.iterdir()) == [
        "metrics.json", "scenario.yaml", "timeseries.csv"]
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["meta"]["numpy"] == {"array": [1.5, 2.0], "int": 3, "bool": True, "nan": None, "tuple": [1, None],
                                    "7": "key"}
    del r.meta["numpy"], doc["meta"]["numpy"]
    assert doc["meta"] == {"metrics_from": 2.0, "status": "ok"} and doc["events"] == r.events
    assert (out / "metrics.json").read_text().startswith('{\n  "meta": {')  # indented by 2
    assert doc["metrics"]["samples"] == compute_metrics(r)["samples"] == 6
    assert (out / "scenario.yaml").read_text() == "name: x\n"
    assert np.array_equal(Result.from_csv(out / "timeseries.csv").t, r.t)
    (tmp_path / "file").write_text("")
    with pytest.raises(OutputError, match=rf"^cannot create the output folder {tmp_path / 'file' / 'sub'}: "
                                          r"Not a directory$") as ei:
        r.save(tmp_path / "file" / "sub", figures=False)
    assert ei.value.path == tmp_path / "file" / "sub"


def test_compute_metrics_windows_and_counts_at_their_edges():
    from forcectl.results.result import compute_metrics

    V = np.array([2.0, 0.5, 0.6, 0.3, 0.304, 0.2, 0.25, 0.1])
    r = _metrics_result(meta={"metrics_from": 2.0, "plot_window": [4.5, 5.0]}, V=V)
    r.signals["phi"][6, 0] = -9e-5  # at t = 4.0, before the force window
    out = compute_metrics(r)
    assert out["max_abs_phi"] == pytest.approx(5e-5, rel=1e-12)  # only t = 4.5 is in the window
    # 0.304 − 0.3 is above 1 % of 0.3 (the previous V), below 1 % of 0.6: counted
    assert out["V_increase_fraction"] == pytest.approx(2 / 5, rel=1e-15)
    assert out["V_decay"] == pytest.approx(0.6 / 2.0, rel=1e-15)
    late = _metrics_result(meta={"plot_window": [9.0, 9.5]})  # a window after the run: no φ there
    assert math.isnan(compute_metrics(late)["max_abs_phi"])
    assert compute_metrics(late)["t_from"] == 1.0  # no metrics_from: from the first sample
    one_before = compute_metrics(_metrics_result(meta={"metrics_from": 1.5}))
    assert "V_transient_increase_fraction" not in one_before  # one sample before t_from: no difference
    two = compute_metrics(_metrics_result(N=2, T=0.5, V=np.array([1.0, 1.5])))
    assert two["torque_variation_per_s"] == pytest.approx((abs(-4.0 - 3.0) + abs(-5.0 - 4.0)) / 0.5, rel=1e-14)
    assert two["V_increase_fraction"] == 1.0 and two["V_max_increase"] == 0.5


def test_save_keeps_a_time_series_streamed_to_the_same_file(tmp_path):
    from forcectl.results.result import Result

    r = _metrics_result()
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "timeseries.csv").write_text("streamed\n")
    r.timeseries_path = str(folder / "timeseries.csv")
    r.save(folder, figures=False)
    assert (folder / "timeseries.csv").read_text() == "streamed\n"  # already there: not written again
    r.timeseries_path = str(tmp_path / "elsewhere.csv")
    r.save(folder, figures=False)
    assert np.array_equal(Result.from_csv(folder / "timeseries.csv").t, r.t)



# -------------------- Result, its columns and CSV, compute_metrics value by value and at its bounds
T = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]


def rms(values) -> float:
    values = [float(v) for v in values]
    return math.sqrt(sum(v * v for v in values) / len(values))


def flat(a) -> list[float]:
    return [float(v) for v in np.asarray(a, dtype=float).ravel()]


def make(m: int = 1, n: int = 2, t=None, meta=None, **over) -> Result:
    """A six-sample run with every signal written out (values chosen to differ per signal/joint)."""
    t = np.array(T if t is None else t, dtype=float)
    N = len(t)
    k = np.arange(N, dtype=float)[:, None]
    sig = {
        "q": 0.3 + 0.01 * k * np.arange(1, n + 1) + 0.002 * k ** 2,
        "qd": 0.3 + 0.012 * k * np.arange(1, n + 1),
        "qhat": 0.3 + 0.01 * k * np.arange(1, n + 1) + 0.001 * (k - 2.0) * np.array([1.0, -3.0][:n] + [0.5] * (n - 2)),
        "qdot": 0.1 * k - 0.05 * np.arange(n),
        "qdot_o": 0.1 * k - 0.05 * np.arange(n) + 0.003 * (k - 1.0) ** 2,
        "x": np.column_stack([0.5 + 0.01 * k[:, 0], 0.02 * k[:, 0] ** 2, 0.4 - 0.005 * k[:, 0]]),
        "xd": np.column_stack([0.5 + 0.011 * k[:, 0], 0.019 * k[:, 0] ** 2, 0.4 - 0.004 * k[:, 0]]),
        "lambda": 10.0 + np.array([[math.sin(i + j) for j in range(m)] for i in range(N)]).reshape(N, m),
        "lambda_d": np.full((N, m), 10.0) + 0.5 * np.arange(m),
        "lambda_meas": 10.0 + 0.1 * np.ones((N, m)),
        "phi": 1e-4 * np.array([[math.cos(i * (j + 1)) for j in range(m)] for i in range(N)]).reshape(N, m),
        "tau": np.column_stack([np.cos(0.7 * k[:, 0] * (j + 1)) * (j + 2) for j in range(n)]),
        "q_meas": 0.3 + 0.01 * k * np.arange(1, n + 1),
        "F": np.column_stack([0.1 * k[:, 0], -0.2 * k[:, 0], 10.0 + k[:, 0]]),
        "F_d": np.column_stack([0.0 * k[:, 0], 0.0 * k[:, 0], 10.0 + 0.0 * k[:, 0]]),
        "F_t": 0.01 * k[:, 0],
        "V": np.array([5.0, 2.0, 1.0, 1.0101, 1.0101 * 1.0099, 0.5][:N]),
        "norm_x": 0.1 + 0.01 * k[:, 0],
    }
    sig.update(over)
    return Result(t=t, signals=sig, meta=dict(meta or {}))


def test_rms_absmax_of_empty_are_nan_and_of_values_exact():
    assert math.isnan(R._rms(np.zeros(0)))
    assert math.isnan(R._absmax(np.zeros(0)))
    assert R._rms(np.array([3.0, -4.0])) == pytest.approx(math.sqrt(12.5), rel=1e-15)
    assert R._absmax(np.array([[1.0, -7.5], [2.0, 3.0]])) == 7.5
    assert type(R._rms(np.array([1.0]))) is float and type(R._absmax(np.array([1.0]))) is float


def test_jsonable_converts_every_kind():
    doc = {1: np.float64(2.5), "a": (np.int64(3), np.bool_(True), np.nan), "b": np.array([[1.0, np.inf]]),
           "c": [float("-inf"), "s", None, 4], "d": np.float32(0.5)}
    out = R._jsonable(doc)
    assert out == {"1": 2.5, "a": [3, True, None], "b": [[1.0, None]], "c": [None, "s", None, 4], "d": 0.5}
    assert type(out["a"][0]) is int and type(out["a"][1]) is bool and type(out["1"]) is float
    assert type(out["b"]) is list and type(out["b"][0]) is list
    json.dumps(out, allow_nan=False)  # strict JSON


def test_names_expand_each_kind_of_spec():
    assert R._names("x", ["x", "y", "z"], 3) == ["x", "y", "z"]
    assert R._names("q", "q", 0) == []
    assert R._names("V", "V", 1) == ["V"]
    assert R._names("lambda", "lambda", 1) == ["lambda"]
    assert R._names("lambda", "lambda", 2) == ["lambda1", "lambda2"]
    assert R._names("q", "q", 1) == ["q1"]
    assert R._names("tau", "tau", 3) == ["tau1", "tau2", "tau3"]


def test_result_properties_and_status():
    r = make()
    assert flat(r.q_tilde) == flat(r["q"] - r["qd"])
    assert np.array_equal(r.z, r.signals["q"] - r.signals["qhat"])
    assert np.array_equal(r.x_tilde, r.signals["x"] - r.signals["xd"])
    assert np.array_equal(r.delta_lambda, r.signals["lambda"] - r.signals["lambda_d"])
    assert r.q_tilde[3, 1] == pytest.approx((0.3 + 0.06 + 0.018) - (0.3 + 0.072), abs=1e-15)
    assert r.status == "ok"
    assert make(meta={"status": "diverged"}).status == "diverged"
    assert r["tau"] is r.signals["tau"]


def test_columns_names_order_and_values():
    r = make(m=2, n=2)
    cols = r.columns()
    assert list(cols) == ["t", "q1", "q2", "qd1", "qd2", "qhat1", "qhat2", "qdot1", "qdot2", "qdot_o1", "qdot_o2",
                          "x", "y", "z", "xd", "yd", "zd", "lambda1", "lambda2", "lambda_d1", "lambda_d2",
                          "phi1", "phi2", "tau1", "tau2", "lambda_meas1", "lambda_meas2", "Fx", "Fy", "Fz",
                          "F_t", "Fdx", "Fdy", "Fdz", "q_meas1", "q_meas2", "V", "norm_x"]
    assert flat(cols["q2"]) == flat(r["q"][:, 1]) and flat(cols["zd"]) == flat(r["xd"][:, 2])
    assert flat(cols["lambda2"]) == flat(r["lambda"][:, 1]) and flat(cols["V"]) == flat(r["V"])
    one = make(m=1, n=1).columns()
    assert ["lambda", "lambda_d", "phi", "lambda_meas"] == [c for c in one if c.startswith(("lambda", "phi"))]
    assert "q1" in one and "q" not in one
    none = make(m=0, n=2).columns()
    assert not any(c.startswith(("lambda", "phi")) for c in none)
    empty = make(t=[], V=np.zeros(0), F_t=np.zeros(0), norm_x=np.zeros(0)).columns()  # zero rows
    assert list(empty)[:3] == ["t", "q1", "q2"] and all(len(v) == 0 for v in empty.values())


def test_csv_round_trip_header_format_and_shapes(tmp_path):
    r = make(m=2, n=2)
    r.signals["q"][2, 0] = 0.1 + 0.2  # 0.30000000000000004: needs 17 digits
    p = tmp_path / "ts.csv"
    r.to_csv(p)
    lines = p.read_text().splitlines()
    assert lines[0] == ",".join(r.columns())
    assert len(lines) == 1 + len(T)
    assert lines[3].split(",")[1] == "0.30000000000000004"
    assert lines[1].split(",")[0] == "0" and lines[2].split(",")[0] == "0.10000000000000001"
    back = Result.from_csv(p)
    assert back.meta == {"status": "unknown"} and np.array_equal(back.t, r.t)  # a bare time series: no status to claim
    for s in r.signals:
        assert back[s].shape == r[s].shape, s
        assert np.array_equal(back[s], r[s]), s
    one = make(m=1, n=1)
    one.to_csv(p)
    b1 = Result.from_csv(p, meta={"status": "x"})
    assert b1.meta == {"status": "x"}
    for s in one.signals:
        assert b1[s].shape == one[s].shape, s
        assert np.array_equal(b1[s], one[s]), s


def test_from_csv_of_header_only_and_of_an_older_file(tmp_path):
    r = make(t=[], V=np.zeros(0), F_t=np.zeros(0), norm_x=np.zeros(0))
    p = tmp_path / "empty.csv"
    r.to_csv(p)
    back = Result.from_csv(p)
    assert back.t.shape == (0,) and back["q"].shape == (0, 2) and back["x"].shape == (0, 3)
    assert back["V"].shape == (0,) and back["lambda"].shape == (0, 1)
    old = tmp_path / "old.csv"
    old.write_text("t,q1,x,z,Fz,lambda\n0,1.5,0.25,0.75,9,3\n1,2.5,0.5,1,8,4\n")
    b = Result.from_csv(old)
    assert flat(b.t) == [0.0, 1.0] and flat(b["q"]) == [1.5, 2.5] and b["q"].shape == (2, 1)
    assert b["x"].shape == (2, 3) and flat(b["x"][:, [0, 2]]) == [0.25, 0.75, 0.5, 1.0]
    assert np.isnan(b["x"][:, 1]).all()
    assert flat(b["F"][:, 2]) == [9.0, 8.0] and np.isnan(b["F"][:, :2]).all()
    assert b["lambda"].shape == (2, 1) and flat(b["lambda"]) == [3.0, 4.0]
    assert set(b.signals) == {"q", "x", "F", "lambda"}  # no xd, no F_d: none of their columns


def test_save_writes_metrics_json_scenario_and_figures(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(figures, "save_all", lambda src, folder: calls.append((src, folder)))
    r = make(meta={"status": "ok", "name": "s"})
    r.events.append({"t": 0.2, "kind": "switch", "detail": np.float64(np.nan)})
    folder = tmp_path / "a" / "b"
    assert r.save(folder, scenario_yaml="x: 1\n") == folder
    assert (folder / "scenario.yaml").read_text() == "x: 1\n"
    assert Result.from_csv(folder / "timeseries.csv").columns().keys() == r.columns().keys()
    text = (folder / "metrics.json").read_text()
    doc = json.loads(text)
    assert list(doc) == ["meta", "metrics", "events"]
    assert doc["meta"] == {"status": "ok", "name": "s"}
    assert doc["events"] == [{"t": 0.2, "kind": "switch", "detail": None}]
    assert doc["metrics"] == json.loads(json.dumps(R._jsonable(compute_metrics(r))))
    assert text == json.dumps(doc, indent=2)
    assert calls == [(r, folder)]
    # metrics already there are kept; no scenario, no figures
    calls.clear()
    r2 = make()
    r2.metrics = {"given": 1.5}
    f2 = tmp_path / "c"
    r2.save(f2, figures=False)
    assert json.loads((f2 / "metrics.json").read_text())["metrics"] == {"given": 1.5}
    assert not (f2 / "scenario.yaml").exists() and calls == []


def test_save_figures_only_with_two_samples_and_from_the_preview(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(figures, "save_all", lambda src, folder: calls.append(len(src.t)))
    make(t=[0.0], V=np.array([1.0])).save(tmp_path / "one")
    assert calls == []
    make(t=[0.0, 0.1], V=np.array([1.0, 0.5])).save(tmp_path / "two")
    assert calls == [2]
    r = make()
    r.preview = make(t=[0.0])
    r.save(tmp_path / "p")
    assert calls == [2]  # the one-sample preview: no figures
    r.preview = make(t=[0.0, 0.5], V=np.array([1.0, 0.5]))
    r.save(tmp_path / "p")
    assert calls == [2, 2]


def test_save_keeps_a_streamed_timeseries_and_rewrites_another(tmp_path):
    folder = tmp_path / "s"
    folder.mkdir()
    (folder / "timeseries.csv").write_text("streamed\n")
    r = make()
    r.timeseries_path = str(folder / "timeseries.csv")
    r.save(folder, figures=False)
    assert (folder / "timeseries.csv").read_text() == "streamed\n"
    r.timeseries_path = str(tmp_path / "elsewhere.csv")
    r.save(folder, figures=False)
    assert (folder / "timeseries.csv").read_text().startswith("t,q1,q2,")


def test_save_into_a_path_under_a_file_is_an_output_error(tmp_path):
    (tmp_path / "file").write_text("")
    folder = tmp_path / "file" / "sub"
    with pytest.raises(OutputError, match=f"^cannot create the output folder {re.escape(str(folder))}: "
                                          r"Not a directory$") as ei:
        make().save(folder)
    assert ei.value.path == folder


def test_plot_dispatches_each_kind(monkeypatch):
    for kind in ("fig2", "fig3", "forces", "lyapunov"):
        monkeypatch.setattr(figures, kind, lambda r, kind=kind: (kind, r))
    r = make()
    assert r.plot() == ("fig3", r)
    for kind in ("fig2", "fig3", "forces", "lyapunov"):
        assert r.plot(kind) == (kind, r)
    with pytest.raises(KeyError):
        r.plot("fig4")


def _expected(r: Result, idx: list[int], v_tol: float = 1e-2) -> dict:
    """The metrics written from their definitions over the samples ``idx``."""
    s = r.signals
    n = s["q"].shape[1]
    qt = [[s["q"][i, j] - s["qd"][i, j] for j in range(n)] for i in idx]
    z = [[s["q"][i, j] - s["qhat"][i, j] for j in range(n)] for i in idx]
    xe = [math.sqrt(sum((s["x"][i, a] - s["xd"][i, a]) ** 2 for a in range(3))) for i in idx]
    e = {"rms_q_tilde": rms(sum(qt, [])), "max_q_tilde": max(abs(v) for v in sum(qt, [])),
         "rms_q_tilde_per_joint": [rms([row[j] for row in qt]) for j in range(n)],
         "rms_z": rms(sum(z, [])), "max_z": max(abs(v) for v in sum(z, [])),
         "rms_z_per_joint": [rms([row[j] for row in z]) for j in range(n)],
         "rms_cartesian_error": rms(xe), "max_cartesian_error": max(xe),
         "rms_cartesian_error_xyz": [rms([s["x"][i, a] - s["xd"][i, a] for i in idx]) for a in range(3)]}
    tau = [[s["tau"][i, j] for j in range(n)] for i in idx]
    e["peak_torque"] = max(abs(v) for v in sum(tau, []))
    return e


def test_compute_metrics_every_value_from_its_definition():
    r = make(meta={"metrics_from": 0.2 + 5e-13, "plot_window": (0.1 + 5e-13, 0.5), "status": "ok"})
    # phi before the force phase is a distance (excluded); a NaN row of φ is skipped
    r.signals["phi"][0, 0] = 0.9
    r.signals["phi"][3, 0] = np.nan
    r.signals["phi"][1, 0] = -3e-4
    r.signals["qdot_o"][0, 1] = np.nan  # before t_from: the velocity error is still reported
    m = compute_metrics(r)
    idx = [2, 3, 4, 5]  # t = 0.2 is inside: t ≥ t_from − 1e-12
    e = _expected(r, idx)
    for key, val in e.items():
        assert m[key] == pytest.approx(val, rel=1e-12, abs=1e-15), key
    assert m["t_from"] == 0.2 + 5e-13 and m["samples"] == 4 and m["status"] == "ok"
    s = r.signals
    assert m["rms_velocity_error"] == pytest.approx(
        rms([s["qdot"][i, j] - s["qdot_o"][i, j] for i in idx for j in range(2)]), rel=1e-12)
    assert m["rms_delta_lambda"] == pytest.approx(rms([s["lambda"][i, 0] - 10.0 for i in idx]), rel=1e-12)
    assert m["max_delta_lambda"] == pytest.approx(max(abs(s["lambda"][i, 0] - 10.0) for i in idx), rel=1e-12)
    assert m["max_abs_phi"] == 3e-4  # rows t ≥ 0.1 with a finite φ: 1, 2, 4, 5
    tv = sum(abs(s["tau"][i + 1, j] - s["tau"][i, j]) for i in idx[:-1] for j in range(2)) / (0.5 - 0.2)
    assert m["torque_variation_per_s"] == pytest.approx(tv, rel=1e-12)
    # V after t_from: 1.0, 1.0101, 1.0101·1.0099, 0.5 — increases of 1.01 % and 0.99 % (relative)
    V = [1.0, 1.0101, 1.0101 * 1.0099, 0.5]
    dV = [V[i + 1] - V[i] for i in range(3)]
    assert m["V_increase_tolerance"] == "dV > 0.01*max(V,1e-12) + 1e-15"
    assert m["V_increase_fraction"] == pytest.approx(1 / 3, rel=1e-15)
    assert m["V_max_increase"] == pytest.approx(max(dV), rel=1e-12)
    assert m["V_max_relative_increase"] == pytest.approx(0.0101, rel=1e-9)
    assert m["V_final"] == 0.5
    assert m["V_decay"] == pytest.approx(max(V) / 5.0, rel=1e-12)
    assert m["V_transient_increase_fraction"] == 0.0  # 5 → 2: falls
    assert set(m) == {*e, "t_from", "samples", "status", "rms_velocity_error", "rms_delta_lambda",
                      "max_delta_lambda", "max_abs_phi", "torque_variation_per_s", "V_increase_tolerance",
                      "V_increase_fraction", "V_max_increase", "V_max_relative_increase", "V_final", "V_decay",
                      "V_transient_increase_fraction"}


def test_compute_metrics_sample_selection_and_defaults():
    r = make()
    m = compute_metrics(r)  # no metrics_from: from the first sample
    assert m["t_from"] == 0.0 and m["samples"] == 6
    assert m["rms_q_tilde"] == pytest.approx(_expected(r, list(range(6)))["rms_q_tilde"], rel=1e-12)
    assert "V_transient_increase_fraction" not in m  # nothing before t_from
    m = compute_metrics(r, t_from=0.3 - 2e-12)
    assert m["samples"] == 3 and m["t_from"] == 0.3 - 2e-12  # t = 0.2 is 1e-1 below; 0.3 ≥ t_from
    assert compute_metrics(r, t_from=0.3)["samples"] == 3
    assert compute_metrics(r, t_from=0.3 + 2e-12)["samples"] == 2  # beyond the 1e-12 tolerance
    # transient: two samples (5, 2) before t_from = 0.2 - 2e-12: a fraction over one difference
    m = compute_metrics(r, t_from=0.2 - 2e-12)
    assert m["samples"] == 4 and m["V_transient_increase_fraction"] == 0.0
    m = compute_metrics(make(V=np.array([1.0, 1.02, 1.0, 1.0, 1.0, 1.0])), t_from=0.3 + 2e-12)
    assert m["V_transient_increase_fraction"] == pytest.approx(1 / 3, rel=1e-15)  # 1 → 1.02: 2 % > 1 %
    m = compute_metrics(make(V=np.array([1.0, 1.005, 1.0, 1.0, 1.0, 1.0])), t_from=0.3 + 2e-12)
    assert m["V_transient_increase_fraction"] == 0.0  # 0.5 % < 1 %
    m = compute_metrics(make(V=np.array([1.0, 1.005, 1.0, 1.0, 1.0, 1.0])), t_from=0.3 + 2e-12, v_tolerance=1e-3)
    assert m["V_transient_increase_fraction"] == pytest.approx(1 / 3, rel=1e-15)
    # the transient's floor: V ≈ 0 increases by 2e-14 > 1e-2·1e-12 + 1e-15 (1.1e-14), by 1e-14 not
    m = compute_metrics(make(V=np.array([0.0, 2e-14, 4e-14, 5e-14, 1.0, 1.0])), t_from=0.4 - 2e-12)
    assert m["V_transient_increase_fraction"] == pytest.approx(2 / 3, rel=1e-15)


def test_compute_metrics_v_tolerance_and_floor():
    # after the transient: V = 0, 1.2e-14, 2.2e-14 (+1.2e-14 > 1.1e-14; +1.0e-14 < 1.1e-14), then 1, 1.0099
    V = np.array([0.0, 1.2e-14, 2.2e-14, 1.0, 1.0099, 1.0099 * 1.0101])
    m = compute_metrics(make(V=V))
    assert m["V_increase_fraction"] == pytest.approx(3 / 5, rel=1e-15)  # +1.2e-14, 2.2e-14 → 1, +1.01 %
    assert m["V_max_relative_increase"] == pytest.approx(1.2e-14 / 1e-300, rel=1e-9)
    assert "V_decay" not in m  # V(0) = 0
    m = compute_metrics(make(V=V), v_tolerance=0.02)
    assert m["V_increase_tolerance"] == "dV > 0.02*max(V,1e-12) + 1e-15"
    assert m["V_increase_fraction"] == pytest.approx(1 / 5, rel=1e-15)  # 1.2e-14 < 0.02e-12 + 1e-15
    # at exactly the tolerance: not an increase (dV > tol, strict) — V = 1 → 1.5 with tolerance 0.5
    m = compute_metrics(make(V=np.array([2.0, 1.0, 1.5, 1.0, 1.0, 1.0])), t_from=0.1, v_tolerance=0.5)
    assert m["V_increase_fraction"] == 0.0
    assert m["V_max_increase"] == 0.5 and m["V_max_relative_increase"] == 0.5
    m = compute_metrics(make(V=np.array([2.0, 1.0, 1.5, 1.0, 1.0, 1.0])), t_from=0.1, v_tolerance=0.49)
    assert m["V_increase_fraction"] == pytest.approx(1 / 4, rel=1e-15)
    assert m["V_decay"] == pytest.approx(1.5 / 2.0, rel=1e-15)
    assert R.V_TOLERANCE == 1e-2


def test_compute_metrics_skips_what_is_not_there():
    # a NaN V after t_from: no V metrics; a NaN velocity estimate after t_from: no velocity error
    r = make(V=np.array([1.0, 1.0, 1.0, np.nan, 1.0, 1.0]))
    r.signals["qdot_o"][4, 0] = np.nan
    m = compute_metrics(r)
    assert not any(k.startswith("V_") for k in m) and "rms_velocity_error" not in m
    # NaN V(0), before t_from: no V_decay, the rest of V is there
    m = compute_metrics(make(V=np.array([np.nan, 1.0, 1.0, 1.0, 1.0, 1.0])), t_from=0.1)
    assert "V_decay" not in m and m["V_final"] == 1.0 and m["V_increase_fraction"] == 0.0
    assert "V_transient_increase_fraction" not in m
    # free motion (m = 0): no force metrics
    m = compute_metrics(make(m=0))
    assert not ({"rms_delta_lambda", "max_delta_lambda", "max_abs_phi"} & set(m))
    # one sample after t_from: no V and no torque variation
    m = compute_metrics(make(), t_from=0.5)
    assert m["samples"] == 1 and "torque_variation_per_s" not in m and "V_final" not in m
    assert m["peak_torque"] == pytest.approx(max(abs(v) for v in make()["tau"][5]), rel=1e-15)
    # two samples: both
    m = compute_metrics(make(), t_from=0.4)
    assert m["V_final"] == 0.5 and "torque_variation_per_s" in m
    # two samples at the same instant: no torque variation (no time elapsed)
    m = compute_metrics(make(t=[0.0, 0.1, 0.2, 0.3, 0.5, 0.5]), t_from=0.45)
    assert m["samples"] == 2 and "torque_variation_per_s" not in m


def test_compute_metrics_of_a_run_that_ended_early_or_had_no_sample():
    r = make(meta={"metrics_from": 2.0})
    m = compute_metrics(r)
    assert m["note"] == "the run ended before t = 2 s; metrics cover the whole run"
    assert m["t_from"] == 0.0 and m["samples"] == 6 and type(m["samples"]) is int
    assert m["rms_q_tilde"] == pytest.approx(_expected(r, list(range(6)))["rms_q_tilde"], rel=1e-12)
    m = compute_metrics(make(t=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6]), t_from=1.25)
    assert m["note"] == "the run ended before t = 1.25 s; metrics cover the whole run" and m["t_from"] == 0.1
    empty = make(t=[], V=np.zeros(0), F_t=np.zeros(0), norm_x=np.zeros(0))
    assert compute_metrics(empty) == {"t_from": 0.0, "samples": 0, "note": "no samples"}
    assert compute_metrics(empty, t_from=3.0) == {"t_from": 3.0, "samples": 0, "note": "no samples"}
    e2 = make(t=[], V=np.zeros(0), F_t=np.zeros(0), norm_x=np.zeros(0), meta={"metrics_from": 1.5})
    assert compute_metrics(e2) == {"t_from": 1.5, "samples": 0, "note": "no samples"}
    assert "note" not in compute_metrics(make())


def test_compute_metrics_phi_from_the_plot_window_default_the_first_sample():
    r = make()
    r.signals["phi"][:, 0] = [-7e-4, 1e-4, np.nan, 2e-4, -3e-4, 0.0]
    assert compute_metrics(r, t_from=0.4)["max_abs_phi"] == 7e-4  # from t[0], not from t_from
    r.meta["plot_window"] = (0.1 - 5e-13, 0.5)
    assert compute_metrics(r)["max_abs_phi"] == 3e-4
    r.meta["plot_window"] = (0.1 + 2e-12, 0.5)
    assert compute_metrics(r)["max_abs_phi"] == 3e-4
    r.meta["plot_window"] = (0.4 + 2e-12, 0.5)
    assert compute_metrics(r)["max_abs_phi"] == 0.0
    r2 = make(m=2)
    r2.signals["phi"][:, 1] = 5e-3
    r2.signals["phi"][0, 1] = np.nan  # a NaN in the second column only: the row stays, max is NaN
    assert math.isnan(compute_metrics(r2)["max_abs_phi"])
    r2.signals["phi"][0, 1] = 5e-3
    assert compute_metrics(r2)["max_abs_phi"] == 5e-3


def test_columns_skip_a_missing_signal_and_keep_the_rest():
    r = make()
    del r.signals["qhat"], r.signals["F_t"]
    cols = r.columns()
    assert "qhat1" not in cols and "F_t" not in cols
    assert list(cols)[-4:] == ["q_meas1", "q_meas2", "V", "norm_x"] and "qdot1" in cols and "Fdz" in cols


def test_to_pandas_is_the_columns():
    r = make(m=2)
    df = r.to_pandas()
    assert list(df.columns) == list(r.columns())
    assert df.shape == (len(T), len(r.columns()))
    assert flat(df["lambda2"]) == flat(r["lambda"][:, 1])


def test_from_csv_of_a_single_row(tmp_path):
    r = make(t=[0.25], V=np.array([3.0]))
    p = tmp_path / "one.csv"
    r.to_csv(p)
    back = Result.from_csv(p)
    assert flat(back.t) == [0.25] and back["q"].shape == (1, 2) and back["V"].shape == (1,)
    assert np.array_equal(back["x"], r["x"]) and flat(back["V"]) == [3.0]


def test_rms_of_empty_warns_nothing():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert math.isnan(R._rms(np.zeros(0))) and math.isnan(R._absmax(np.zeros(0)))


def test_compute_metrics_ties_at_the_selection_bounds():
    # t_from − 1e-12 equal to a sample instant (0.3 + 1e-12 − 1e-12 == 0.3 in floating point)
    tf = 0.3 + 1e-12
    assert tf - 1e-12 == 0.3
    r = make(V=np.array([1.0, 1.0, 2.0, 2.0, 2.0, 2.0]))
    m = compute_metrics(r, t_from=tf)
    assert m["samples"] == 3  # t = 0.3 is in (t ≥ t_from − 1e-12) ...
    assert m["V_transient_increase_fraction"] == 0.5  # ... and not in the transient (t < t_from − 1e-12)
    # t_from exactly a sample instant: the transient ends before it
    m = compute_metrics(make(V=np.array([1.0, 1.0, 2.0, 2.0, 2.0, 2.0])), t_from=0.2)
    assert m["V_transient_increase_fraction"] == 0.0 and m["samples"] == 4
    # φ from plot_window[0] − 1e-12 on, inclusive
    r = make()
    r.signals["phi"][:, 0] = [-7e-4, 9e-4, 1e-4, 2e-4, -3e-4, 0.0]
    r.meta["plot_window"] = (0.1 + 1e-12, 0.5)
    assert compute_metrics(r)["max_abs_phi"] == 9e-4


def test_compute_metrics_increase_exactly_at_the_tolerance_is_not_one():
    tol = 0.5 * 1e-12 + 1e-15  # V = 0 → tol exactly: dV = tol is not counted (dV > tol)
    V = np.array([0.0, tol, tol, tol, tol, tol])
    m = compute_metrics(make(V=V), v_tolerance=0.5)
    assert m["V_increase_fraction"] == 0.0
    m = compute_metrics(make(V=V), t_from=0.3, v_tolerance=0.5)
    assert m["V_transient_increase_fraction"] == 0.0
    # the transient tolerance of each step follows its own V (1 → 2: +100 %; 2 → 2.015: +0.75 %)
    m = compute_metrics(make(V=np.array([1.0, 2.0, 2.015, 2.0, 2.0, 2.0])), t_from=0.3)
    assert m["V_transient_increase_fraction"] == 0.5


def test_compute_metrics_v_decay_needs_a_finite_positive_first_v():
    m = compute_metrics(make(V=np.array([np.inf, 1.0, 1.0, 1.0, 1.0, 1.0])), t_from=0.1)
    assert "V_decay" not in m
    m = compute_metrics(make(V=np.array([0.5, 1.0, 0.25, 0.25, 0.25, 0.25])), t_from=0.1)
    assert m["V_decay"] == 2.0
    # one sample before t_from: no transient fraction (no difference to count)
    assert "V_transient_increase_fraction" not in m


def test_compute_metrics_default_start_is_the_first_sample_even_before_zero():
    r = make(t=[-0.2, -0.1, 0.0, 0.1, 0.2, 0.3])
    r.signals["phi"][:, 0] = [8e-4, 1e-4, 1e-4, 2e-4, -3e-4, 0.0]
    m = compute_metrics(r)
    assert m["t_from"] == -0.2 and m["samples"] == 6
    assert m["max_abs_phi"] == 8e-4  # from t[0] = −0.2, not from 0


def test_compute_metrics_of_a_run_that_ended_early_covers_every_sample():
    r = make(t=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    m = compute_metrics(r)  # no metrics_from: from t[0]
    assert m["t_from"] == 0.1 and m["samples"] == 6 and "note" not in m
    m = compute_metrics(r, t_from=9.0)
    e = _expected(r, list(range(6)))
    for key, val in e.items():
        assert m[key] == pytest.approx(val, rel=1e-12, abs=1e-15), key
    assert m["V_final"] == 0.5 and m["samples"] == 6
