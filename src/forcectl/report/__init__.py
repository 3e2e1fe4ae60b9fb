"""One self-contained HTML report per run (``forcectl report RUN_DIR``).

The file opens from disk with no network and no server: it inlines meshcat's viewer (three.js,
the viewer Pinocchio's ``MeshcatVisualizer`` uses) for the 3D view, Plotly's *basic* bundle
(scatter plots only, a quarter of the full plotly.js; shipped in ``report/vendor`` with its
licence) for the plots, the data and the page's own script. It holds

* the robot (URDF meshes resolved through the installed packages, or primitives where the URDF
  has none; a note over the view names a mesh that was not found), the surface drawn as itself,
  the desired and the traced path, the contact-force vector (red) and the desired force (green) at
  the tool, animated over the run with play, pause, speed and a time slider, the camera framing
  the task (:mod:`forcectl.report.scene`);
* the paper's Fig. 2 and Fig. 3, the Lyapunov plot and a whole-run overview (force, φ, τ), with a
  cursor at the 3D view's time (clicking a plot moves the time there) and the events marked
  (contact, switch to force control, actuator saturation, divergence or interruption);
* the metrics table, the status and the resolved scenario;
* for a comparison folder (``forcectl compare``): one robot at a time (a selector) with the traced
  paths of all controllers on the same time line (one distinct colour per controller, as in the
  plots), the controllers' signals overlaid and the compare table;
* for a study folder (``forcectl sweep``): the study's figures, counts, metrics over the runs and
  the worst runs (:mod:`forcectl.report.study`).

Display data are decimated (at most ``max_frames`` 3D frames, ~1500 points per plotted trace,
keeping every bucket's min and max); the metrics shown are those of ``metrics.json``, computed from
the full-rate run.

Python: :func:`write_report` (a run folder), :func:`write_compare_report` (a compare folder),
:func:`report` (either, detected from the folder's files).
"""
from __future__ import annotations

import base64
import html
import json
import math
import sys
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from forcectl.errors import DependencyError, ForcectlError
from forcectl.results.result import Result
from forcectl.util.jsonable import jsonable

__all__ = ["RunFolder", "load_run", "run_events", "write_report", "write_compare_report", "report",
           "REPORT_NAME"]

#: file name of the report inside the folder it describes
REPORT_NAME = "report.html"

_METRIC_ROWS = [
    ("rms_q_tilde", "RMS q̃", "rad"), ("max_q_tilde", "max |q̃|", "rad"),
    ("rms_z", "RMS z = q − q̂", "rad"), ("max_z", "max |z|", "rad"),
    ("rms_cartesian_error", "RMS ‖x − x_d‖", "m"), ("max_cartesian_error", "max ‖x − x_d‖", "m"),
    ("rms_delta_lambda", "RMS Δλ", "N"), ("max_delta_lambda", "max |Δλ|", "N"),
    ("max_abs_phi", "max |φ| (from force control on)", "m"), ("rms_velocity_error", "RMS q̇ − q̇_o", "rad/s"),
    ("peak_torque", "peak |τ|", "N·m"), ("torque_variation_per_s", "torque chatter TV(τ)/s", "N·m/s"),
    ("saturated_time", "saturated time", "s"), ("V_increase_fraction", "fraction of samples V increases", "–"),
    ("V_final", "V at the end", "–"),
]


class ReportError(ForcectlError):
    """A folder cannot be reported on (missing or unreadable files); the message names the file."""


@dataclass
class RunFolder:
    """A run folder read back: the time series, ``metrics.json`` and the resolved scenario."""

    path: Path
    result: Result
    scenario_yaml: str
    scenario: Any

    @property
    def name(self) -> str:
        return str(self.result.meta.get("scenario", self.path.name))


def load_run(folder: str | Path) -> RunFolder:
    """Read ``timeseries.csv``, ``metrics.json`` and ``scenario.yaml`` of a run folder.

    Raises
    ------
    ReportError
        Naming the missing or unreadable file.
    """
    from forcectl.scenario import Scenario

    from forcectl.errors import RunFolderError

    folder = Path(folder)
    need = ["timeseries.csv", "metrics.json", "scenario.yaml"]
    missing = [f for f in need if not (folder / f).is_file()]
    if missing:
        raise ReportError(f"{folder}: not a run folder (missing {', '.join(missing)})")
    from forcectl.errors import ScenarioError
    from forcectl.util.yamlio import read_text

    def text_of(name: str) -> str:  # a binary or non-UTF-8 file is a damaged run folder, named
        return read_text(folder / name, f"run folder's {name}", ReportError)

    try:
        result = Result.load(folder)
    except RunFolderError as exc:
        raise ReportError(str(exc)) from None
    if len(result.t) < 1:
        raise ReportError(f"{folder / 'timeseries.csv'}: no samples")
    text = text_of("scenario.yaml")
    try:
        sc = Scenario.from_yaml(text, str(folder / "scenario.yaml"))
    except ScenarioError as exc:
        raise ReportError(f"{folder / 'scenario.yaml'}: damaged: {exc}") from None
    return RunFolder(path=folder, result=result, scenario_yaml=text, scenario=sc)


def run_events(result: Result) -> list[dict[str, Any]]:
    """The run's events for display: logged ones, saturation spans, divergence or interruption.

    Saturation spans (``kind = "saturation"``, ``t`` to ``t_end``) are the samples where an applied
    torque is at the actuator limit (only when the scenario has an actuator model, i.e. the metrics
    report a saturated time).
    """
    evs = [dict(e) for e in result.events]
    meta = result.meta
    lims = (meta.get("plant_model") or {}).get("torque_limits")
    if lims is not None and "saturated_time" in result.metrics and "tau" in result.signals:
        lim = np.array([np.inf if v is None else float(v) for v in lims])
        tau = result["tau"]
        if tau.shape[1] == lim.size and np.any(np.isfinite(lim)):
            sat = np.any(np.abs(tau) >= lim[None, :] * (1 - 1e-9), axis=1)
            d = np.diff(np.concatenate([[0], sat.astype(int), [0]]))
            starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
            T = float(meta.get("T", np.median(np.diff(result.t)) if len(result.t) > 1 else 0.0))
            for a, b in zip(starts, ends):
                joints = [i + 1 for i in range(lim.size) if np.any(np.abs(tau[a:b + 1, i]) >= lim[i] * (1 - 1e-9))]
                evs.append({"t": float(result.t[a]), "t_end": float(result.t[b]) + T, "kind": "saturation",
                            "detail": f"torque at the limit on joint(s) {joints}"})
    div = meta.get("divergence")
    if div:
        evs.append({"t": float(div.get("time", result.t[-1])), "kind": "diverged",
                    "detail": f"{div.get('quantity')} = {div.get('value')}; {div.get('hint') or ''}".strip("; ")})
    elif result.status not in ("ok", "diverged"):
        evs.append({"t": float(result.t[-1]), "kind": "interrupted", "detail": f"status {result.status}"})
    evs.sort(key=lambda e: e["t"])
    return evs


# ----------------------------------------------------------------------------- page assembly
def _asset(name: str) -> str:
    res = resources.files("forcectl.report")
    for part in name.split("/"):
        res = res / part
    return res.read_text(encoding="utf-8")


#: the plotly.js bundle inlined: plotly.js-basic-dist-min (scatter, bar, pie), MIT, see vendor/plotly-basic.LICENSE
PLOTLY_BUNDLE = "vendor/plotly-basic.min.js"


def _libraries() -> tuple[str, str]:
    """meshcat's viewer bundle (from the meshcat package) and plotly.js's basic bundle (vendored)."""
    try:
        import meshcat
    except ImportError as exc:
        raise DependencyError(f"the HTML report needs meshcat (pip install 'forcectl[report]'): {exc}") from None
    viewer = Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js"
    return viewer.read_text(encoding="utf-8"), _asset(PLOTLY_BUNDLE)


def _f4(a: np.ndarray) -> dict[str, str]:
    """A float array as the page's base64 float32 block."""
    a = np.ascontiguousarray(a, dtype=np.float32)
    return {"dtype": "f4", "bdata": base64.b64encode(a.tobytes()).decode("ascii")}


def _jsonable(o: Any) -> Any:
    """Page data as JSON values: float arrays as base64 float32 blocks, the rest as :func:`~forcectl.util.jsonable.jsonable`."""
    return jsonable(o, _f4)


def _script_json(obj: Any) -> str:
    """JSON safe inside a ``<script type="application/json">`` element."""
    return json.dumps(_jsonable(obj), separators=(",", ":"), allow_nan=False).replace("</", "<\\/")


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return "–" if not math.isfinite(float(v)) else f"{float(v):.4g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return html.escape(str(v))


def _metrics_table(columns: dict[str, dict[str, Any]]) -> str:
    names = list(columns)
    head = "".join(f"<th>{html.escape(n)}</th>" for n in names)
    rows = []
    for key, label, unit in _METRIC_ROWS:
        if not any(key in c for c in columns.values()):
            continue
        cells = "".join(f"<td>{_fmt(columns[n].get(key))}</td>" for n in names)
        rows.append(f"<tr><th>{html.escape(label)}</th><td class='unit'>{unit}</td>{cells}</tr>")
    status = "".join(f"<td>{_fmt(columns[n].get('status', '?'))}</td>" for n in names)
    rows.append(f"<tr><th>status</th><td></td>{status}</tr>")
    t_from = next((c.get("t_from") for c in columns.values() if "t_from" in c), None)
    cap = f"after the transient, t ≥ {t_from:g} s" if t_from is not None else ""
    return (f"<table class='metrics'><caption>{html.escape(cap)}</caption><thead><tr><th>metric</th><th>unit</th>"
            f"{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>")


def _all_metrics(metrics: dict[str, Any]) -> str:
    rows = "".join(f"<tr><th>{html.escape(k)}</th><td>{_fmt(v)}</td></tr>" for k, v in metrics.items())
    return f"<details><summary>every metric in metrics.json</summary><table class='kv'>{rows}</table></details>"


def _events_list(events: Sequence[dict[str, Any]]) -> str:
    from forcectl.report.plots import EVENT_STYLE

    if not events:
        return "<p class='muted'>no events logged</p>"
    items = []
    for e in events:
        label, colour = EVENT_STYLE.get(e["kind"], (e["kind"], "#7f7f7f"))
        span = f"–{e['t_end']:.3f}" if "t_end" in e else ""
        items.append(f"<li><a href='#' class='ev' data-t='{float(e['t'])}' style='color:{colour}'>"
                     f"t = {float(e['t']):.3f}{span} s</a> <b>{html.escape(label)}</b> "
                     f"<span class='muted'>{html.escape(str(e.get('detail', '')))}</span></li>")
    if len(items) > 40:
        items = items[:40] + [f"<li class='muted'>… {len(items) - 40} more</li>"]
    return "<ul class='events'>" + "".join(items) + "</ul>"


def _status_badge(status: str, meta: dict[str, Any]) -> str:
    cls = "ok" if status == "ok" else "bad"
    text = html.escape(status)
    div = meta.get("divergence")
    if div:
        text += html.escape(f" at t = {float(div.get('time', 0.0)):.4f} s ({div.get('quantity')})")
    return f"<span class='badge {cls}'>{text}</span>"


def _track(run: RunFolder, label: str, colour: Sequence[float] | None = None):
    from forcectl.model.robot import load_robot_spec
    from forcectl.report.plots import _desired_force, contact_force
    from forcectl.report.scene import RobotTrack

    sc = run.scenario
    robot = load_robot_spec(sc.robot)  # as the run built it (contact frame, tool)
    r = run.result
    return RobotTrack(robot=robot, t=r.t, q=r["q"], x=r["x"], F=contact_force(r), Fd=_desired_force(r), label=label,
                      colour=colour)


def _values(results: dict[str, Result], times: Sequence[float]) -> dict[str, Any]:
    """Per display frame and run: every λ_i and λ_d,i (one list entry per constraint) and
    ‖x − x_d‖ (the readout beside the 3D view)."""
    from forcectl.report.scene import _frame_indices

    out = {}
    tt = np.asarray(times, float)
    for name, r in results.items():
        k = _frame_indices(r.t, tt)
        m = r["lambda"].shape[1]
        out[name] = {"lambda": [r["lambda"][k, j] for j in range(m)],
                     "lambda_d": [r["lambda_d"][k, j] for j in range(m)],
                     "ex": np.linalg.norm(r.x_tilde, axis=1)[k], "t_end": float(r.t[-1])}
    return out


def _page(title: str, subtitle: str, status_html: str, scene: dict[str, Any], figures: list[dict[str, Any]],
          values: dict[str, Any], sections: list[tuple[str, str]], legend: list[tuple[str, str]]) -> str:
    viewer_js, plotly_js = _libraries()
    data = {"scene": scene, "figures": figures, "values": values}
    legend_html = "".join(f"<span class='swatch' style='background:{c}'></span>{html.escape(n)} " for n, c in legend)
    selector = ""
    if len(scene["markers"]) > 1:
        opts = "".join(f"<option value='{i}'>{html.escape(mk['label'])}</option>"
                       for i, mk in enumerate(scene["markers"]))
        selector = f"<label>robot <select id='robot-select' aria-label='robot shown'>{opts}</select></label>"
    note = ""
    if scene.get("missing"):
        files = ", ".join(html.escape(str(f)) for f in scene["missing"][:6])
        more = f" and {len(scene['missing']) - 6} more" if len(scene["missing"]) > 6 else ""
        note = (f"<div class='scene-note' id='scene-note'>mesh not found: {files}{more} — the arm is also drawn "
                f"as primitives</div>")
    plots = "".join(f"<section class='plot'><h3>{html.escape(f['title'])}</h3><div id='plot-{f['id']}' "
                    f"class='plotdiv'></div></section>" for f in figures)
    secs = "".join(f"<section><h2>{html.escape(h)}</h2>{body}</section>" for h, body in sections[1:])
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<meta name="generator" content="forcectl report">
<style>{_asset('report.css')}</style></head>
<body>
<header><h1>{html.escape(title)}</h1><div class="sub">{html.escape(subtitle)} {status_html}</div></header>
<main>
<section class="top">
  <div class="viewbox">
    <div id="scene-pane"></div>{note}
    <div class="controls">{selector}
      <button id="play" type="button">▶ play</button>
      <input id="slider" type="range" min="0" max="{len(scene['t']) - 1}" value="0" step="1" aria-label="time">
      <span id="tlabel">t = 0 s</span>
      <select id="speed" aria-label="speed"><option value="0.25">0.25×</option><option value="1" selected>1×</option>
      <option value="4">4×</option><option value="10">10×</option></select>
    </div>
    <div class="legend"><span class='swatch' style='background:#d62728'></span>contact force (robot on surface)
      <span class='swatch' style='background:#2ca02c'></span>desired force / desired path
      {"<span class='swatch' style='background:#ff7f0e'></span>traced path" if not legend else "traced paths:"}
      {legend_html}</div>
  </div>
  <div class="side"><h2>now</h2><div id="readout"></div>{f"<h2>{html.escape(sections[0][0])}</h2>" + sections[0][1] if sections else ''}</div>
</section>
{plots}
{secs}
</main>
<script type="application/json" id="forcectl-data">{_script_json(data)}</script>
<script>{viewer_js}</script>
<script>{plotly_js}</script>
<script>{_asset('report.js')}</script>
</body></html>
"""


def write_report(run_dir: str | Path, out: str | Path | None = None, *, max_frames: int = 1000) -> Path:
    """Write the HTML report of one run folder (default ``RUN_DIR/report.html``); return its path.

    Parameters
    ----------
    run_dir
        A folder written by ``forcectl run``/``reproduce`` (``timeseries.csv``, ``metrics.json``,
        ``scenario.yaml``), also a partial one left by a diverged run.
    out
        Output file (default ``run_dir/report.html``).
    max_frames
        Most 3D display frames (the plots keep ~1500 points per trace, min/max preserving).
    """
    from forcectl.report.plots import run_figures
    from forcectl.report.scene import build_scene

    run = load_run(run_dir)
    r = run.result
    events = run_events(r)
    scene = build_scene([_track(run, run.name)], run.scenario.surface.model_dump(mode="json"), r["xd"],
                        max_frames=max_frames)
    figures = run_figures(r, events)
    m = r.metrics
    sc = run.scenario
    meta = r.meta
    info = [("scenario", sc.name), ("controller", meta.get("controller", sc.controller.type)),
            ("plant", meta.get("plant", sc.plant.type)), ("robot", sc.robot.model),
            ("T (sample time)", f"{meta.get('T', sc.timing.T):g} s"),
            ("run", f"{float(r.t[0]):g} – {float(r.t[-1]):g} s, {len(r.t)} samples"),
            ("3D geometry", scene.geometry_source),
            ("force arrows", f"{scene.meta['force_scale_m_per_N'] * 1000:.3g} mm per N")]
    info_html = "<table class='kv'>" + "".join(f"<tr><th>{html.escape(k)}</th><td>{_fmt(v)}</td></tr>"
                                              for k, v in info) + "</table>"
    sections = [
        ("run", info_html + "<h3>events</h3>" + _events_list(events)),
        ("metrics", _metrics_table({sc.name: m}) + _all_metrics(m)),
        ("resolved scenario", f"<pre class='yaml'>{html.escape(run.scenario_yaml)}</pre>"),
    ]
    page = _page(f"forcectl report — {sc.name}", _short(sc.description),
                 _status_badge(r.status, meta), scene.to_json(), figures, _values({sc.name: r}, scene.frames_t),
                 sections, [])
    path = Path(out) if out is not None else Path(run_dir) / REPORT_NAME
    path.write_text(page, encoding="utf-8")
    return path


def _short(text: str, limit: int = 160) -> str:
    first = (text or "").split(". ")[0].strip()
    return first if len(first) <= limit else first[:limit].rsplit(" ", 1)[0] + " …"


def _read_compare_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    import csv

    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ReportError(f"{path}: damaged (not the CSV table forcectl compare writes: {exc})") from None
    cols = list(rows[0].keys()) if rows else []
    if rows and "controller" not in cols:
        raise ReportError(f"{path}: damaged (no column 'controller'; columns: {', '.join(map(str, cols))})")
    return cols, rows


def write_compare_report(compare_dir: str | Path, out: str | Path | None = None, *, max_frames: int = 600) -> Path:
    """Write the HTML report of a ``forcectl compare`` folder (default ``DIR/report.html``).

    The folder holds ``compare.csv`` and one run folder per controller (its rows, in order).
    """
    from forcectl.results.result import COMPARE_METRICS
    from forcectl.report.plots import compare_figures, controller_colours
    from forcectl.report.scene import build_scene

    folder = Path(compare_dir)
    if not (folder / "compare.csv").is_file():
        raise ReportError(f"{folder}: not a compare folder (missing compare.csv)")
    cols, rows = _read_compare_csv(folder / "compare.csv")
    runs: dict[str, RunFolder] = {}
    for row in rows:
        name = row.get("controller") or ""  # a short row of a damaged file reads None
        if name and (folder / name).is_dir():
            runs[name] = load_run(folder / name)
    if not runs:
        raise ReportError(f"{folder}: compare.csv names no run folder that exists ({[r.get('controller') for r in rows]})")
    names = list(runs)
    colours = dict(zip(names, controller_colours(len(names))))

    def rgba(hexc: str) -> list[float]:
        return [int(hexc[i:i + 2], 16) / 255 for i in (1, 3, 5)] + [1.0]  # one robot shown at a time

    first = runs[names[0]]
    tracks = [_track(run, n, rgba(colours[n])) for n, run in runs.items()]
    scene = build_scene(tracks, first.scenario.surface.model_dump(mode="json"), first.result["xd"],
                        max_frames=max_frames)
    results = {n: run.result for n, run in runs.items()}
    events = {n: run_events(run.result) for n, run in runs.items()}
    figures = compare_figures(results, events)
    labels = dict(COMPARE_METRICS)
    head = "".join(f"<th title='{html.escape(c)}'>{html.escape(labels.get(c, c))}</th>" for c in cols)
    body = "".join("<tr>" + "".join(
        (f"<th style='color:{colours.get(r.get(c) or '', '#000')}'>{html.escape(r.get(c) or '')}</th>" if c == "controller"
         else f"<td>{_fmt(_num(r.get(c)))}</td>") for c in cols) + "</tr>" for r in rows)
    table = f"<table class='metrics'><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
    per_run = "".join(f"<details><summary>{html.escape(n)}: events and resolved scenario</summary>"
                      f"{_events_list(events[n])}<pre class='yaml'>{html.escape(run.scenario_yaml)}</pre></details>"
                      for n, run in runs.items())
    status = " ".join(f"<span class='badge {'ok' if run.result.status == 'ok' else 'bad'}' "
                      f"style='border-color:{colours[n]}'>{html.escape(n)}: {html.escape(run.result.status)}</span>"
                      for n, run in runs.items())
    sections = [
        ("controllers", "<p>one robot per controller on the same time line; the selector under the view "
                        "chooses the robot shown, the traced paths of all are drawn in their colours</p>" + status),
        ("compare table (compare.csv)", table),
        ("metrics per controller", _metrics_table({n: run.result.metrics for n, run in runs.items()})),
        ("runs", per_run),
    ]
    sc = first.scenario
    page = _page(f"forcectl compare — {sc.name.split(' with controller')[0]}", f"{len(names)} controllers, same "
                 "plant, sensors, seed and reference", "", scene.to_json(), figures,
                 _values(results, scene.frames_t), sections, [(n, colours[n]) for n in names])
    path = Path(out) if out is not None else folder / REPORT_NAME
    path.write_text(page, encoding="utf-8")
    return path


def _num(s: Any) -> Any:
    if s is None or s == "":
        return None
    if s in ("True", "true"):
        return True
    if s in ("False", "false"):
        return False
    try:
        return float(s)
    except (TypeError, ValueError):
        return s


def report(path: str | Path, out: str | Path | None = None, *, rerun=None) -> Path:
    """The report of a run folder, a compare folder (``compare.csv`` present) or a study folder
    (``runs.parquet`` present: :func:`forcectl.report.study.write_study_report`, which draws a worst
    run whose time series was not kept with ``rerun``, e.g. :func:`forcectl.studies.sweep.rerun_series`)."""
    from forcectl.report.study import is_study_folder, write_study_report

    p = Path(path)
    if not p.is_dir():
        raise ReportError(f"{p}: no such folder")
    if (p / "compare.csv").is_file():
        return write_compare_report(p, out)
    if is_study_folder(p):
        return write_study_report(p, out, rerun=rerun)
    return write_report(p, out)
