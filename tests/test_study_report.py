"""The HTML report of a study folder (issue 10 part 4 in the report of issue 12): the study's figures
embedded, the counts of the table, the worst runs with the file that re-runs each alone."""
from __future__ import annotations

import base64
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
