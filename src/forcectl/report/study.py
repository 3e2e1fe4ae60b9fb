"""The HTML report of a study folder (``forcectl report STUDY_DIR``, ``forcectl sweep --report``).

A study folder is what ``forcectl sweep`` writes (``runs.parquet``, ``study.yaml``,
``study.json``, ``scenarios/``). Its report is one self-contained page with the study's figures
(:mod:`forcectl.report.study_figures`: the outcome over the two chosen axes, the distributions of the
force, tracking and observation errors, the worst runs' time series) embedded as PNG images, the
counts and status, a table of the metrics over the ok runs (median, 95th percentile, worst), the
worst runs with their divergence time, quantity and likely cause and the scenario file that re-runs
each alone, and the study file.
"""
from __future__ import annotations

import base64
import html
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["is_study_folder", "load_study_folder", "write_study_report", "StudyFolder"]

_SUMMARY = [("rms_delta_lambda", "RMS Δλ", "N"), ("max_delta_lambda", "max |Δλ|", "N"),
            ("rms_cartesian_error", "RMS ‖x − x_d‖", "m"), ("max_cartesian_error", "max ‖x − x_d‖", "m"),
            ("rms_z", "RMS z = q − q̂", "rad"), ("max_abs_phi", "max |φ|", "m"), ("peak_torque", "peak |τ|", "N·m")]


def is_study_folder(folder: str | Path) -> bool:
    """True for a folder written by ``forcectl sweep`` (it holds ``runs.parquet``)."""
    return (Path(folder) / "runs.parquet").is_file()


@dataclass
class _StudyView:
    """What the figures need of a study, read back from its folder's ``study.yaml``."""

    spec: Any

    @property
    def name(self) -> str:
        return self.spec.name

    def axis_columns(self) -> list[str]:
        return self.spec.axis_columns()


@dataclass
class StudyFolder:
    """A study folder read back: the table, the study file and ``study.json`` (the figures' ``res``)."""

    folder: Path
    table: Any  # pandas.DataFrame
    study: _StudyView
    study_yaml: str
    doc: dict[str, Any]


def load_study_folder(folder: str | Path) -> StudyFolder:
    """Read ``runs.parquet``, ``study.yaml`` and ``study.json`` of a study folder.

    Raises
    ------
    forcectl.report.ReportError
        Naming the file that is missing or unreadable.
    """
    import yaml
    from pydantic import ValidationError

    from forcectl.report import ReportError
    from forcectl.studies.study import StudySpec
    from forcectl.studies.study import read_table

    d = Path(folder)
    try:
        table = read_table(d)
    except Exception as exc:  # noqa: BLE001  (pyarrow raises several kinds)
        raise ReportError(f"{d / 'runs.parquet'}: cannot be read ({type(exc).__name__}: {exc})") from None
    lacking = [c for c in ("run", "key", "status", "scenario_file") if c not in table.columns]
    if lacking:
        raise ReportError(f"{d / 'runs.parquet'}: damaged (not the table forcectl sweep writes: no column "
                          f"{', '.join(lacking)})")
    p = d / "study.yaml"
    if not p.is_file():
        raise ReportError(f"{p}: missing (the study folder's copy of its study file)")
    from forcectl.util.yamlio import read_text

    text = read_text(p, "study", ReportError)
    try:
        spec = StudySpec.model_validate(yaml.safe_load(text))
    except (yaml.YAMLError, ValidationError) as exc:
        raise ReportError(f"{p}: not a valid study file ({str(exc).splitlines()[0]})") from None
    missing_axes = [c for c in spec.axis_columns() if c not in table.columns]
    if missing_axes:
        raise ReportError(f"{d / 'runs.parquet'}: its columns do not match {p} (no axis column "
                          f"{', '.join(missing_axes)})")
    doc: dict[str, Any] = {}
    if (d / "study.json").is_file():
        try:
            doc = json.loads((d / "study.json").read_text(encoding="utf-8", errors="replace"))
        except ValueError:
            doc = {}
        if not isinstance(doc, dict):
            doc = {}
    return StudyFolder(folder=d, table=table, study=_StudyView(spec), study_yaml=text, doc=doc)


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v))


def _figures(sf: StudyFolder, worst: int, rerun=None) -> list[tuple[str, str]]:
    from forcectl.report import study_figures as F

    df = sf.table
    out = [("outcome over " + " × ".join(F.figure_axes(sf.study)), _png(F.success_map(sf))),
           ("error distributions of the ok runs", _png(F.error_distributions(sf)))]
    if worst > 0 and df["status"].isin(["ok", "diverged"]).any():
        out.append((f"the {worst} worst runs", _png(F.worst_runs(sf, worst, rerun))))
    return out


def _summary_table(df) -> str:
    import numpy as np

    ok = df[df["status"] == "ok"]
    rows = []
    for col, label, unit in _SUMMARY:
        if col not in df.columns:
            continue
        v = ok[col].to_numpy(dtype=float)
        v = v[np.isfinite(v)]
        if not len(v):
            continue
        rows.append(f"<tr><th>{html.escape(label)}</th><td>{_fmt(float(np.median(v)))}</td>"
                    f"<td>{_fmt(float(np.quantile(v, 0.95)))}</td><td>{_fmt(float(v.max()))}</td>"
                    f"<td class='unit'>{unit}</td></tr>")
    return ("<table class='metrics'><caption>over the ok runs</caption><thead><tr><th></th><th>median</th>"
            f"<th>95 %</th><th>worst</th><th></th></tr></thead><tbody>{''.join(rows)}</tbody></table>")


def _worst_table(sf: StudyFolder, worst: int) -> str:
    from forcectl.report.study_figures import worst_run_keys

    df = sf.table.set_index("key", drop=False)
    cells = []
    for run, key, status in worst_run_keys(sf, max(worst, 1)):
        r = df.loc[key]
        r = r.iloc[0] if getattr(r, "ndim", 1) == 2 else r
        what = (f"at t = {_fmt(float(r['divergence_time']))} s: {_fmt(r['divergence_quantity'])} = "
                f"{_fmt(float(r['divergence_value']))}; {_fmt(r['divergence_hint'])}") if status == "diverged" else ""
        cells.append(f"<tr><th>{run}</th><td>{html.escape(status)}</td><td>{_fmt(r.get('rms_delta_lambda'))}</td>"
                     f"<td>{_fmt(r.get('rms_cartesian_error'))}</td><td style='text-align:left'>{what}</td>"
                     f"<td style='text-align:left'><code>forcectl run {html.escape(str(r['scenario_file']))}</code>"
                     f"</td></tr>")
    return ("<table class='metrics'><thead><tr><th>run</th><th>status</th><th>RMS Δλ [N]</th><th>RMS ‖x − x_d‖ [m]</th>"
            f"<th>divergence</th><th>re-run alone</th></tr></thead><tbody>{''.join(cells)}</tbody></table>")


def write_study_report(folder: str | Path, out: str | Path | None = None, *, worst: int | None = None,
                       rerun=None) -> Path:
    """Write the HTML report of a study folder (default ``STUDY_DIR/report.html``); return its path.

    Parameters
    ----------
    folder
        A folder written by ``forcectl sweep`` (also an interrupted one: pending runs are counted).
    out
        Output file (default ``folder/report.html``).
    worst
        How many worst runs to draw and list (default: the study's ``figures.worst``). Their time
        series come from ``timeseries/``, else from ``rerun(scenario_file)`` (the command line passes
        :func:`forcectl.studies.sweep.rerun_series`, which runs the saved scenario again).
    rerun
        See ``worst``; ``None``: a worst run without kept time series is listed, not drawn.
    """
    from forcectl.report import REPORT_NAME
    from forcectl.report import _asset

    sf = load_study_folder(folder)
    df, doc = sf.table, sf.doc
    k = sf.study.spec.figures.worst if worst is None else int(worst)
    counts = {s: int((df["status"] == s).sum()) for s in ("ok", "diverged", "failed", "pending")}
    status = doc.get("status", "complete" if not counts["pending"] else "interrupted")
    badge = "ok" if status == "complete" and not counts["failed"] else "bad"
    info = [("study", sf.study.name), ("runs", len(df)), ("ok", counts["ok"]), ("diverged", counts["diverged"]),
            ("failed", counts["failed"]), ("pending", counts["pending"]), ("status", status),
            ("last session", f"{doc.get('computed_this_session', '–')} computed, {doc.get('kept_from_before', '–')} "
                             f"kept, {_fmt(doc.get('wall_s'))} s wall on {doc.get('engine', '–')}")]
    kv = "<table class='kv'>" + "".join(f"<tr><th>{html.escape(a)}</th><td>{_fmt(b)}</td></tr>" for a, b in info)
    kv += "</table>"
    figs = "".join(f"<section><h2>{html.escape(title)}</h2><img alt='{html.escape(title)}' style='max-width:100%' "
                   f"src='data:image/png;base64,{data}'></section>" for title, data in _figures(sf, k, rerun))
    fails = df[df["status"] == "failed"]
    fail_html = "".join(f"<li>run {int(r.run)}: {html.escape(str(r.error))}</li>" for r in fails.head(20).itertuples())
    spec = sf.study.spec
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>forcectl study — {html.escape(spec.name)}</title>
<meta name="generator" content="forcectl report">
<style>{_asset('report.css')}</style></head>
<body>
<header><h1>forcectl study — {html.escape(spec.name)}</h1><div class="sub">{html.escape(spec.description.split('. ')[0])}
<span class='badge {badge}'>{html.escape(status)}: {counts['ok']}/{len(df)} ok</span></div></header>
<main>
<section><h2>study</h2>{kv}</section>
{figs}
<section><h2>metrics</h2>{_summary_table(df)}</section>
<section><h2>worst runs</h2>{_worst_table(sf, k)}{f"<h3>failed runs</h3><ul class='events'>{fail_html}</ul>" if fail_html else ''}</section>
<section><h2>study file</h2><pre class='yaml'>{html.escape(sf.study_yaml)}</pre></section>
</main></body></html>
"""
    path = Path(out) if out is not None else Path(folder) / REPORT_NAME
    path.write_text(page, encoding="utf-8")
    return path
