"""The HTML report of a study folder (issue 10 part 4 in the report of issue 12): the study's figures
embedded, the counts of the table, the worst runs with the file that re-runs each alone."""
from __future__ import annotations

import base64
import html
import json
import re

import numpy as np
import pytest

from forcectl.report import ReportError, report
from forcectl.studies.study import load_study
from forcectl.report.study_figures import worst_run_keys
from forcectl.studies.sweep import run_study


def _tiny(tmp_path):
    p = tmp_path / "tiny.yaml"
    # an initial observation error of 0.8 rad is past the divergence bound |z| ≤ 0.5: diverged at t = 15 s
    p.write_text("""
name: tiny
description: Four short runs. Two of them unstable.
base: a465-paper
set: ["timing.t_end=15.2"]
samples: 2
seed: 3
axes:
  initial.observation_error: {values: [0.0, 0.8]}
  model_error.plant.damping: {uniform: [0.5, 1.5]}
figures: {worst: 2}
""")
    return load_study(p)


def test_study_report_embeds_the_figures_and_lists_the_worst_runs(tmp_path):
    st = _tiny(tmp_path)
    res = run_study(st, out=tmp_path / "s", workers=1, progress=False)
    df = res.table
    n_ok, n_div = int((df.status == "ok").sum()), int((df.status == "diverged").sum())
    assert n_ok + n_div == 4 and n_div >= 1 and n_ok >= 1
    path = report(tmp_path / "s")
    assert path == tmp_path / "s" / "report.html"
    page = path.read_text()
    images = re.findall(r"src='data:image/png;base64,([A-Za-z0-9+/=]+)'", page)
    assert len(images) == 3  # outcome over the two axes, error distributions, worst runs
    for b in images:
        assert base64.b64decode(b)[:8] == b"\x89PNG\r\n\x1a\n"
    assert "outcome over initial.observation_error × model_error.plant.damping" in page
    assert f"{n_ok}/4 ok" in page
    assert "http://" not in page and "https://" not in page  # opens from disk
    # the worst runs in the order of worst_run_keys, diverged first, each with its scenario file
    worst = worst_run_keys(res, 2)
    rows = re.findall(r"<tr><th>(\d+)</th><td>(\w+)</td>", page.split("<h2>worst runs</h2>")[1])
    assert [(int(r), s) for r, s in rows] == [(r, s) for r, _, s in worst]
    assert worst[0][2] == "diverged"
    first = df.set_index("run").loc[worst[0][0]]
    assert f"forcectl run {first['scenario_file']}" in page
    assert f"{first['divergence_quantity']}" in page
    # the metrics table: the median of the ok runs' RMS Δλ
    med = float(np.median(df[df.status == "ok"]["rms_delta_lambda"]))
    assert f"<th>RMS Δλ</th><td>{med:.4g}</td>" in page


def test_study_report_of_a_damaged_folder_names_the_file(tmp_path):
    d = tmp_path / "s"
    d.mkdir()
    (d / "runs.parquet").write_text("not parquet")
    with pytest.raises(ReportError, match=r"runs\.parquet: cannot be read"):
        report(d)


# ----------------------------------------------------------------------------- a hand-made study folder
_STUDY_YAML = """name: hand
description: Seven hand-made runs. Never simulated.
base: a465-paper
axes:
  controller.k_d: {values: [40.0, 60.0]}
  initial.observation_error: {values: [0.0, 0.4, 0.8]}
figures: {worst: 2}
"""


def _hand_table():
    """Seven runs over a 2 × 3 grid (one cell twice): ok, diverged (at two times), failed, pending."""
    import pandas as pd

    nan = float("nan")
    rows = [  # run, k_d, z0, status, rms Δλ, rms ‖x̃‖, rms z, max Δλ, t_div, quantity, value, hint, error
        (0, 40.0, 0.0, "ok", 0.5, 1e-3, 1e-4, 2.0, nan, None, nan, None, None),
        (1, 60.0, 0.0, "ok", 2.5, 3e-3, 2e-4, 7.0, nan, None, nan, None, None),
        (2, 40.0, 0.4, "diverged", nan, nan, nan, nan, 15.25, "|z|", 0.75, "observer gain <low>", None),
        (3, 60.0, 0.4, "ok", 1.5, 2e-3, nan, 4.0, nan, None, nan, None, None),
        (4, 40.0, 0.8, "diverged", nan, nan, nan, nan, 15.05, "|q|", 9.5, "", None),
        (5, 60.0, 0.8, "failed", nan, nan, nan, nan, nan, None, nan, None, "ScenarioError: bad <k>"),
        (6, 60.0, 0.8, "pending", nan, nan, nan, nan, nan, None, nan, None, None),
    ]
    cols = ["run", "controller.k_d", "initial.observation_error", "status", "rms_delta_lambda", "rms_cartesian_error",
            "rms_z", "max_delta_lambda", "divergence_time", "divergence_quantity", "divergence_value",
            "divergence_hint", "error"]
    df = pd.DataFrame(rows, columns=cols)
    df["key"] = [f"k{i}" for i in range(7)]
    df["scenario_file"] = [f"scenarios/k{i}.yaml" for i in range(7)]
    return df


def _hand_study(folder, df=None, doc=None):
    folder.mkdir(parents=True, exist_ok=True)
    (df if df is not None else _hand_table()).to_parquet(folder / "runs.parquet")
    (folder / "study.yaml").write_text(_STUDY_YAML)
    if doc is not False:
        (folder / "study.json").write_text(json.dumps(doc or {"status": "complete", "computed_this_session": 5,
                                                                "kept_from_before": 2, "wall_s": 12.3456,
                                                                "engine": "local"}))
    return folder


@pytest.fixture
def quick_png(monkeypatch):
    """The figures stand in the page as base64 of their title (drawing three PNGs takes seconds): which
    figure went under which heading is still seen."""
    from forcectl.report import study

    def title_of(fig):
        text = fig.axes[0].get_title(loc="left") or (fig._suptitle.get_text() if fig._suptitle else "")
        return base64.b64encode(text.encode()).decode("ascii")

    monkeypatch.setattr(study, "_png", title_of)


def _images(page):
    return [(h, base64.b64decode(b).decode()) for h, b in
            re.findall(r"<section><h2>([^<]*)</h2><img alt='[^']*' style='max-width:100%' "
                       r"src='data:image/png;base64,([A-Za-z0-9+/=]*)'></section>", page)]


def test_worst_run_keys_diverged_by_time_then_the_largest_force_error():
    """A property over shuffled tables: the diverged runs first (earliest divergence first), then the ok runs
    by decreasing RMS |Δλ|; never a failed or pending run, never a key twice, at most k."""
    from forcectl.report.study import load_study_folder

    import pandas as pd

    rng = np.random.default_rng(0)
    for trial in range(5):
        df = _hand_table().sample(frac=1.0, random_state=trial).reset_index(drop=True)
        if trial == 1:
            df = pd.concat([df, df[df["run"] == 1]], ignore_index=True)  # a key twice (a resumed study)
        res = type("R", (), {"table": df})()
        assert worst_run_keys(res, 10) == [(4, "k4", "diverged"), (2, "k2", "diverged"), (1, "k1", "ok"),
                                           (3, "k3", "ok"), (0, "k0", "ok")]
        k = int(rng.integers(1, 5))
        assert worst_run_keys(res, k) == worst_run_keys(res, 10)[:k]
    assert load_study_folder is not None


def test_study_tables_are_the_values_of_runs_parquet(tmp_path, quick_png):
    """Counts and status, the metrics over the ok runs (median, 95 % and worst of the finite values, computed
    here with NumPy from the table), the worst runs with their divergence and the command that re-runs each,
    the failed runs with their error, the study file verbatim."""
    folder = _hand_study(tmp_path / "s")
    page = report(folder).read_text()
    df = _hand_table()
    ok = df[df.status == "ok"]
    info = dict(re.findall(r"<tr><th>([^<]*)</th><td>([^<]*)</td></tr>",
                           page.split("<table class='kv'>")[1].split("</table>")[0]))
    assert info == {"study": "hand", "runs": "7", "ok": "3", "diverged": "2", "failed": "1", "pending": "1",
                    "status": "complete", "last session": "5 computed, 2 kept, 12.35 s wall on local"}
    assert "<span class='badge bad'>complete: 3/7 ok</span>" in page  # a failed run: not all well
    assert "<title>forcectl study — hand</title>" in page and "<div class=\"sub\">Seven hand-made runs\n" in page
    metrics = page.split("<h2>metrics</h2>")[1].split("</table>")[0]
    rows = re.findall(r"<tr><th>([^<]*)</th><td>([^<]*)</td><td>([^<]*)</td><td>([^<]*)</td>"
                      r"<td class='unit'>([^<]*)</td></tr>", metrics)
    expect = []
    for col, label, unit in (("rms_delta_lambda", "RMS Δλ", "N"), ("max_delta_lambda", "max |Δλ|", "N"),
                             ("rms_cartesian_error", "RMS ‖x − x_d‖", "m"), ("rms_z", "RMS z = q − q̂", "rad")):
        v = ok[col].to_numpy(float)
        v = v[np.isfinite(v)]
        expect.append((label, f"{np.median(v):.4g}", f"{np.quantile(v, 0.95):.4g}", f"{v.max():.4g}", unit))
    assert rows == expect  # no max ‖x − x_d‖, max |φ|, peak |τ| columns: no rows
    assert rows[0][1:4] == ("1.5", "2.4", "2.5") and rows[3][1:4] == ("0.00015", "0.000195", "0.0002")
    assert "<caption>over the ok runs</caption>" in metrics
    worst = page.split("<h2>worst runs</h2>")[1].split("</table>")[0]
    cells = re.findall(r"<tr><th>(\d+)</th><td>(\w+)</td><td>([^<]*)</td><td>([^<]*)</td>"
                       r"<td style='text-align:left'>([^<]*)</td><td style='text-align:left'><code>([^<]*)</code>", worst)
    assert cells == [("4", "diverged", "–", "–", "at t = 15.05 s: |q| = 9.5; ", "forcectl run scenarios/k4.yaml"),
                     ("2", "diverged", "–", "–", "at t = 15.25 s: |z| = 0.75; observer gain &lt;low&gt;",
                      "forcectl run scenarios/k2.yaml")]
    assert "<h3>failed runs</h3><ul class='events'><li>run 5: ScenarioError: bad &lt;k&gt;</li></ul>" in page
    assert f"<pre class='yaml'>{html.escape(_STUDY_YAML)}</pre>" in page
    # the figures: the outcome map, the distributions, the worst runs (named, their series not kept)
    titles = re.findall(r"<section><h2>([^<]*)</h2><img alt='([^']*)'", page)
    assert titles == [("outcome over controller.k_d × initial.observation_error",) * 2,
                      ("error distributions of the ok runs",) * 2, ("the 2 worst runs",) * 2]
    assert _images(page) == [("outcome over controller.k_d × initial.observation_error", "hand: 3/7 runs ok, 2 diverged"),
                             ("error distributions of the ok runs", "hand: errors of the 3 ok runs (after the transient)"),
                             ("the 2 worst runs", "hand: the 2 worst runs (diverged first, then largest RMS d_lambda)")]


def test_study_status_from_the_folder_and_worst_given(tmp_path, quick_png):
    """Without study.json the status is "interrupted" when runs are pending, "complete" otherwise; ``worst``
    overrides the study's count (0: no worst-run figure, the table still lists one)."""
    df = _hand_table()
    page = report(_hand_study(tmp_path / "a", doc=False)).read_text()
    assert "<tr><th>status</th><td>interrupted</td></tr>" in page
    assert "<tr><th>last session</th><td>– computed, – kept, – s wall on –</td></tr>" in page
    done = df[df.status.isin(["ok"])].copy()
    from forcectl.report.study import write_study_report

    page = write_study_report(_hand_study(tmp_path / "b", df=done, doc=False), out=tmp_path / "b.html",
                              worst=0).read_text()
    assert "<span class='badge ok'>complete: 3/3 ok</span>" in page and len(_images(page)) == 2
    assert len(re.findall(r"<tr><th>\d+</th>", page.split("<h2>worst runs</h2>")[1])) == 1
    assert "failed runs" not in page and not (tmp_path / "b" / "report.html").exists()
    (tmp_path / "b" / "study.json").write_text("[1, 2]")  # not an object: ignored
    page = write_study_report(tmp_path / "b", worst=1).read_text()
    assert "<tr><th>status</th><td>complete</td></tr>" in page and _images(page)[2][0] == "the 1 worst runs"
    # no ok or diverged run: no worst-run figure even when asked
    page = write_study_report(_hand_study(tmp_path / "c", df=df[df.status == "failed"]), worst=3).read_text()
    assert [h for h, _ in _images(page)] == ["outcome over controller.k_d × initial.observation_error",
                                            "error distributions of the ok runs"]
    (tmp_path / "b" / "study.json").write_text("{broken")
    assert "<tr><th>status</th><td>complete</td></tr>" in write_study_report(tmp_path / "b").read_text()


def test_study_folder_errors_name_the_file(tmp_path):
    from forcectl.report.study import is_study_folder, load_study_folder

    d = _hand_study(tmp_path / "s", df=_hand_table().drop(columns=["scenario_file", "key"]))
    assert is_study_folder(d) and not is_study_folder(tmp_path)
    with pytest.raises(ReportError) as info:
        load_study_folder(d)
    assert str(info.value) == (f"{d / 'runs.parquet'}: damaged (not the table forcectl sweep writes: no column "
                               "key, scenario_file)")
    d = _hand_study(tmp_path / "t", df=_hand_table().drop(columns=["controller.k_d"]))
    with pytest.raises(ReportError) as info:
        load_study_folder(d)
    assert str(info.value) == (f"{d / 'runs.parquet'}: its columns do not match {d / 'study.yaml'} (no axis column "
                               "controller.k_d)")
    (d / "study.yaml").unlink()
    with pytest.raises(ReportError) as info:
        load_study_folder(d)
    assert str(info.value) == f"{d / 'study.yaml'}: missing (the study folder's copy of its study file)"
    (d / "study.yaml").write_text("name: x\nno_such_key: 1\n")
    with pytest.raises(ReportError, match=r"study\.yaml: not a valid study file \("):
        load_study_folder(d)
    (d / "study.yaml").write_text("name: [unclosed\n")
    with pytest.raises(ReportError, match=r"study\.yaml: not a valid study file \("):
        load_study_folder(d)
    sf = load_study_folder(_hand_study(tmp_path / "u"))
    assert sf.study.name == "hand" and sf.study.axis_columns() == ["controller.k_d", "initial.observation_error"]
    assert sf.doc["engine"] == "local" and sf.study_yaml == _STUDY_YAML and len(sf.table) == 7


def test_success_map_counts_each_cell_and_colours_the_ok_fraction(tmp_path):
    """On the grid: per cell the fraction of ok runs (pending ones not counted) and the text "ok/runs ok, div";
    the axis ticks are the axis values; with an axis of more than 20 values, a scatter per outcome."""
    from forcectl.report.study import load_study_folder
    from forcectl.report.study_figures import error_distributions, figure_axes, success_map

    sf = load_study_folder(_hand_study(tmp_path / "s"))
    assert figure_axes(sf.study) == ["controller.k_d", "initial.observation_error"]
    assert figure_axes(sf.study, ["a", "b"]) == ["a", "b"]
    fig = success_map(sf)
    ax = fig.axes[0]
    F = np.asarray(ax.images[0].get_array(), float)
    # rows: z0 = 0, 0.4, 0.8; columns: k_d = 40, 60
    np.testing.assert_array_equal(F, [[1.0, 1.0], [0.0, 1.0], [0.0, 0.0]])
    texts = {(round(tx.get_position()[0]), round(tx.get_position()[1])): tx.get_text() for tx in ax.texts}
    assert texts == {(0, 0): "1/1 ok\n0 div", (1, 0): "1/1 ok\n0 div", (0, 1): "0/1 ok\n1 div",
                     (1, 1): "1/1 ok\n0 div", (0, 2): "0/1 ok\n1 div", (1, 2): "0/1 ok\n0 div"}
    assert [t.get_text() for t in ax.get_xticklabels()] == ["40", "60"]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["0", "0.4", "0.8"]
    assert ax.get_xlabel() == "controller.k_d" and ax.get_ylabel() == "initial.observation_error"
    assert ax.get_title(loc="left") == "hand: 3/7 runs ok, 2 diverged"
    im = ax.images[0]
    assert im.norm.vmin == 0.0 and im.norm.vmax == 1.0 and fig.axes[1].get_ylabel() == "fraction of runs ok"
    # the same axis twice, or a table that is not a grid: a scatter, one series per outcome with its count
    ax = success_map(sf, ["controller.k_d", "controller.k_d"]).axes[0]
    legend = [tx.get_text() for tx in ax.get_legend().get_texts()]
    assert legend == ["ok (3)", "diverged (2)", "failed (1)", "pending (1)"]
    ok_pts = ax.collections[0].get_offsets()
    assert sorted(map(tuple, np.asarray(ok_pts))) == [(40.0, 40.0), (60.0, 60.0), (60.0, 60.0)]
    with pytest.raises(KeyError, match=r"no axis column 'nope' in the study table \(columns: controller\.k_d, "):
        success_map(sf, ["nope", "controller.k_d"])
    # the error histograms: the ok runs' finite positive values, median and 95 % marked
    fig = error_distributions(sf)
    assert [a.get_xlabel() for a in fig.axes] == ["RMS |d_lambda| [N]", "RMS |x - x_d| [m]", "RMS z [rad]"]
    counts = [sum(p.get_height() for p in a.patches) for a in fig.axes]
    assert counts == [3, 3, 2]
    v = np.array([0.5, 2.5, 1.5])
    assert fig.axes[0].get_title() == f"median {np.median(v):.2e}, 95 % {np.quantile(v, 0.95):.2e}"
    assert [ln.get_xdata()[0] for ln in fig.axes[0].get_lines()] == [1.5, pytest.approx(2.4)]
    assert fig._suptitle.get_text() == "hand: errors of the 3 ok runs (after the transient)"


def test_worst_runs_figure_draws_the_kept_series_or_the_rerun(tmp_path, monkeypatch):
    """Δλ(t) = λ − λ_d and ‖x − x_d‖ of a worst run from timeseries/<key>.parquet, else from ``rerun`` of its
    scenario file, else named in the legend only; save_study_figures writes the three files."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from forcectl.report.study import load_study_folder
    from forcectl.report.study_figures import save_study_figures, worst_runs

    folder = _hand_study(tmp_path / "s")
    (folder / "timeseries").mkdir()
    t = np.linspace(15.0, 15.25, 60)
    cols = {"t": t, "lambda": 40 + np.sin(t), "lambda_d": np.full(60, 40.0), "lambda_meas": np.zeros(60),
            "x": np.cos(t), "y": np.zeros(60), "z": np.zeros(60), "xd": np.cos(t) + 3e-3, "yd": np.full(60, 4e-3),
            "zd": np.zeros(60)}
    pq.write_table(pa.table(cols), folder / "timeseries" / "k4.parquet")
    asked = []

    def rerun(path):
        asked.append(path)
        return {k: v[:10] for k, v in cols.items()}

    sf = load_study_folder(folder)
    fig = worst_runs(sf, 3, rerun)
    ax1, ax2 = fig.axes
    (l4, l2) = ax1.get_lines()[:2]
    assert l4.get_label() == "run 4 (diverged, 60 samples)" and l2.get_label() == "run 2 (diverged, 10 samples)"
    np.testing.assert_array_equal(l4.get_ydata(), (40 + np.sin(t)) - 40.0)
    np.testing.assert_array_equal(l4.get_xdata(), t)
    np.testing.assert_allclose(ax2.get_lines()[0].get_ydata(), 5e-3, rtol=1e-12)
    assert l4.get_marker() in ("None", None, "") and l2.get_marker() == "o"  # a short series: its points marked
    assert asked == [folder / "scenarios" / "k2.yaml", folder / "scenarios" / "k1.yaml"]
    assert ax2.get_yscale() == "log" and ax1.get_ylabel() == "d_lambda [N]" and ax2.get_ylabel() == "|x - x_d| [m]"
    assert ax2.get_xlabel() == "t [s]"
    assert ax1.get_title(loc="left") == "hand: the 3 worst runs (diverged first, then largest RMS d_lambda)"
    fig = worst_runs(sf, 2)  # no rerun: run 2 named only
    assert [tx.get_text() for tx in fig.axes[0].get_legend().get_texts()] == [
        "run 4 (diverged, 60 samples)", "run 2 (diverged): time series not kept"]
    from matplotlib.figure import Figure

    saved = []  # the files and what is in them (drawing them is the PNG test's part)
    monkeypatch.setattr(Figure, "savefig", lambda fig, path, dpi=None: saved.append(
        (path.name, dpi, fig.axes[0].get_title(loc="left") or fig._suptitle.get_text())))
    out = tmp_path / "figs"
    paths = save_study_figures(sf, out, dpi=30)
    assert paths == [out / "study_success.png", out / "study_errors.png", out / "study_worst.png"]
    assert saved == [("study_success.png", 30, "hand: 3/7 runs ok, 2 diverged"),
                     ("study_errors.png", 30, "hand: errors of the 3 ok runs (after the transient)"),
                     ("study_worst.png", 30, "hand: the 2 worst runs (diverged first, then largest RMS d_lambda)")]
    saved.clear()
    assert [p.name for p in save_study_figures(sf, out, worst=1)] == ["study_success.png", "study_errors.png",
                                                                      "study_worst.png"]
    assert saved[2] == ("study_worst.png", 110, "hand: the 1 worst runs (diverged first, then largest RMS d_lambda)")
    assert [p.name for p in save_study_figures(sf, out, worst=0)] == ["study_success.png", "study_errors.png"]
    failed = load_study_folder(_hand_study(tmp_path / "f", df=_hand_table().query("status == 'failed'")))
    assert [p.name for p in save_study_figures(failed, out)] == ["study_success.png", "study_errors.png"]


def test_study_report_figures_are_png_images(tmp_path):
    from forcectl.report.study import _png, load_study_folder
    from forcectl.report.study_figures import error_distributions

    png = base64.b64decode(_png(error_distributions(load_study_folder(_hand_study(tmp_path / "s")))))
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
    assert (w, h) == (1200, 360)  # 12 × 3.6 in at 100 dpi


def test_study_summary_table_whole_with_a_metric_no_run_has(tmp_path, quick_png):
    """The metrics section is the one table, its rows one after another, written out here by hand from the
    ok runs' values (0.5, 2.5, 1.5; 1e-3, 3e-3, 2e-3; 1e-4, 2e-4): a metric that is null in every run
    (an object column of None in runs.parquet) has no row, and the rows after it are still there."""
    df = _hand_table()
    df["max_delta_lambda"] = None
    page = report(_hand_study(tmp_path / "s", df=df)).read_text()
    body = page.split("<h2>metrics</h2>")[1].split("</section>")[0]

    def row(label, med, p95, worst, unit):
        return (f"<tr><th>{label}</th><td>{med}</td><td>{p95}</td><td>{worst}</td>"
                f"<td class='unit'>{unit}</td></tr>")

    assert body == ("<table class='metrics'><caption>over the ok runs</caption><thead><tr><th></th><th>median</th>"
                    "<th>95 %</th><th>worst</th><th></th></tr></thead><tbody>"
                    + row("RMS Δλ", "1.5", "2.4", "2.5", "N")  # 95 %: 1.5 + 0.9 (2.5 − 1.5)
                    + row("RMS ‖x − x_d‖", "0.002", "0.0029", "0.003", "m")
                    + row("RMS z = q − q̂", "0.00015", "0.000195", "0.0002", "rad")  # rms z NaN in run 3
                    + "</tbody></table>")


def test_worst_table_of_a_key_listed_twice_shows_its_first_row(tmp_path, quick_png):
    """A run key twice in runs.parquet (a diverged run listed again with another value): the worst-run table
    shows one line for it, from its first row."""
    import pandas as pd

    df = _hand_table()
    again = df[df.key == "k4"].copy()
    again["divergence_value"] = 1.25
    again["divergence_hint"] = "second"
    page = report(_hand_study(tmp_path / "s", df=pd.concat([df, again], ignore_index=True))).read_text()
    worst = page.split("<h2>worst runs</h2>")[1].split("</table>")[0]
    assert "at t = 15.05 s: |q| = 9.5; </td>" in worst and "second" not in worst and "1.25" not in worst
    assert worst.count("forcectl run scenarios/k4.yaml") == 1


def test_worst_table_rows_of_diverged_and_ok_runs(tmp_path, quick_png):
    """Three worst runs of the hand table: the two diverged ones (earliest first) with their divergence and
    no errors, then the ok run of the largest RMS Δλ (run 1: 2.5 N, 3e-3 m) with its errors and an empty
    divergence cell."""
    from forcectl.report.study import write_study_report

    page = write_study_report(_hand_study(tmp_path / "s"), out=tmp_path / "s.html", worst=3).read_text()
    worst = page.split("<h2>worst runs</h2>")[1].split("</table>")[0]
    head, body = worst.split("<tbody>")
    assert head == ("<table class='metrics'><thead><tr><th>run</th><th>status</th><th>RMS Δλ [N]</th>"
                    "<th>RMS ‖x − x_d‖ [m]</th><th>divergence</th><th>re-run alone</th></tr></thead>")
    assert body.endswith("</tbody>")
    body = body[:-len("</tbody>")]

    def row(run, status, dl, dx, what, key):
        return (f"<tr><th>{run}</th><td>{status}</td><td>{dl}</td><td>{dx}</td><td style='text-align:left'>{what}"
                f"</td><td style='text-align:left'><code>forcectl run scenarios/{key}.yaml</code></td></tr>")

    assert body == (row(4, "diverged", "–", "–", "at t = 15.05 s: |q| = 9.5; ", "k4")
                    + row(2, "diverged", "–", "–", "at t = 15.25 s: |z| = 0.75; observer gain &lt;low&gt;", "k2")
                    + row(1, "ok", "2.5", "0.003", "", "k1"))


def test_study_folder_messages_whole(tmp_path):
    """Every message names the file and says what is wrong, whole: a runs.parquet that is not Parquet (the
    reader's own exception named), two axis columns missing (both listed), a binary study.yaml, the first
    line of PyYAML's message for YAML that does not parse; a study.json with a byte that is not UTF-8 is
    still read (the byte replaced by U+FFFD)."""
    import yaml

    from forcectl.report.study import load_study_folder

    d = _hand_study(tmp_path / "p")
    (d / "runs.parquet").write_bytes(b"not parquet at all")
    with pytest.raises(ReportError) as info:
        load_study_folder(d)
    assert str(info.value).startswith(f"{d / 'runs.parquet'}: cannot be read (ArrowInvalid: ")
    d = _hand_study(tmp_path / "a", df=_hand_table().drop(columns=["controller.k_d", "initial.observation_error"]))
    with pytest.raises(ReportError) as info:
        load_study_folder(d)
    assert str(info.value) == (f"{d / 'runs.parquet'}: its columns do not match {d / 'study.yaml'} (no axis column "
                               "controller.k_d, initial.observation_error)")
    d = _hand_study(tmp_path / "y")
    (d / "study.yaml").write_bytes(b"name: x\x00\n")
    with pytest.raises(ReportError) as info:
        load_study_folder(d)
    assert str(info.value) == f"{d / 'study.yaml'}: not a study file (binary content)"
    bad = "name: [unclosed\n"
    (d / "study.yaml").write_text(bad)
    with pytest.raises(yaml.YAMLError) as yerr:
        yaml.safe_load(bad)
    with pytest.raises(ReportError) as info:
        load_study_folder(d)
    assert str(info.value) == f"{d / 'study.yaml'}: not a valid study file ({str(yerr.value).splitlines()[0]})"
    d = _hand_study(tmp_path / "j")
    (d / "study.json").write_bytes(b'{"status": "complete", "engine": "loc\xe1l"}')
    assert load_study_folder(d).doc == {"status": "complete", "engine": "loc\ufffdl"}
