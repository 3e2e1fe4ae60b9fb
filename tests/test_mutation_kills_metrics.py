"""Kill tests for ``forcectl.results.result`` (mutation group ``metrics``, tests/MUTATION.md).

Every expected value is computed here from its definition with plain Python loops over small
hand-written series (never with the functions under test), and compared to what
:func:`compute_metrics`, :class:`Result` and its CSV/JSON writers return.
"""
from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from forcectl.results import figures
from forcectl.results import result as R
from forcectl.errors import OutputError
from forcectl.results.result import Result, compute_metrics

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


# --------------------------------------------------------------------------- small helpers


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


# --------------------------------------------------------------------------- Result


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
    assert back.meta == {} and np.array_equal(back.t, r.t)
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


# --------------------------------------------------------------------------- compute_metrics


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


# --------------------------------------------------------------------------- boundaries (run 1 survivors)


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
