"""The report's interactive plots (Plotly figures as plain dicts).

The paper's Fig. 2 (q̃ᵢ, zᵢ) and Fig. 3 (x̃ and the contact forces, measured against desired) over
the plot window [t_i, t_f], the Lyapunov function (37) and ‖x‖ (32) over the whole run, the contact
force and the torques over the whole run, and, for a comparison, the controllers overlaid. The page
draws a vertical *cursor* line over each panel at the 3D view's time (an overlay element it moves
without redrawing the figure); the run's events are drawn as dotted vertical lines (shaded spans
for saturation).

The traces are decimated for display only, by :func:`decimate_minmax`: each bucket of samples
keeps its first, smallest and largest sample, so spikes and the envelope of a noisy signal survive
(the metrics are computed from the full-rate data, never from these).
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from forcectl.results.result import Result

__all__ = ["contact_force", "decimate_minmax", "run_figures", "compare_figures", "EVENT_STYLE", "CONTROLLER_COLOURS",
           "controller_colours", "panel_letter"]

#: event kind → (label, colour)
EVENT_STYLE: dict[str, tuple[str, str]] = {
    "contact_made": ("contact", "#1f77b4"),
    "contact_lost": ("contact lost", "#9467bd"),
    "force_control": ("force control", "#2ca02c"),
    "saturation": ("saturated", "#ff7f0e"),
    "diverged": ("diverged", "#d62728"),
    "interrupted": ("interrupted", "#d62728"),
}
_PALETTE = ["#000000", "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2"]
#: one colour per controller in a comparison, in the plots and in the 3D view (none is the force red,
#: the desired green or the traced-path orange)
CONTROLLER_COLOURS = ["#37474f", "#1f77b4", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f"]
#: one colour per constraint i for λ_i and φ_i (m ≤ 4 distinct by hue, more by :func:`controller_colours`)
CONSTRAINT_COLOURS = ["#000000", "#1f77b4", "#9467bd", "#8c564b"]
#: hues (degrees) kept free for the force (red), the desired force/path (green) and the traced path (orange)
_RESERVED_HUES = (0.0, 30.0, 120.0)


def controller_colours(k: int) -> list[str]:
    """``k`` distinct colours: :data:`CONTROLLER_COLOURS`, then hues spread by the golden angle
    (skipping those near the reserved red, orange and green) at alternating lightness."""
    import colorsys

    out = list(CONTROLLER_COLOURS[:k])
    i = 0
    while len(out) < k:
        i += 1
        h = (i * 137.50776) % 360.0
        if any(min(abs(h - r), 360 - abs(h - r)) < 15.0 for r in _RESERVED_HUES):
            continue
        light = (0.35, 0.5, 0.62)[i % 3]
        r, g, b = colorsys.hls_to_rgb(h / 360.0, light, 0.75)
        c = "#%02x%02x%02x" % (round(255 * r), round(255 * g), round(255 * b))
        if c not in out:
            out.append(c)
    return out


def panel_letter(i: int) -> str:
    """The panel label of the i-th panel (0-based): a … z, then aa, ab, … (any number of panels)."""
    letters = "abcdefghijklmnopqrstuvwxyz"
    s = ""
    i += 1
    while i > 0:
        i, r = divmod(i - 1, 26)
        s = letters[r] + s
    return s


def decimate_minmax(t: np.ndarray, y: np.ndarray, max_points: int = 1500) -> tuple[np.ndarray, np.ndarray]:
    """At most ~``max_points`` samples of (t, y) that keep each bucket's first, min and max sample.

    NaNs are kept where the whole bucket is NaN (a gap stays a gap).
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    N = len(t)
    if N <= max_points:
        return t, y
    nb = max(1, max_points // 3)
    edges = np.linspace(0, N, nb + 1).astype(int)
    idx: list[int] = []
    for a, b in zip(edges[:-1], edges[1:]):
        if b <= a:
            continue
        seg = y[a:b]
        idx.append(a)
        if np.all(np.isnan(seg)):
            continue
        idx.append(a + int(np.nanargmin(seg)))
        idx.append(a + int(np.nanargmax(seg)))
    idx.append(N - 1)
    k = np.unique(np.asarray(idx))
    return t[k], y[k]


def _f32(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float32)


def _line(t, y, name: str, colour: str, dash: str | None = None, xaxis: str = "x", yaxis: str = "y",
          legend: bool = True, group: str | None = None, max_points: int = 1500,
          opacity: float | None = None) -> dict[str, Any]:
    td, yd = decimate_minmax(t, y, max_points)
    tr: dict[str, Any] = {"type": "scatter", "mode": "lines", "x": _f32(td), "y": _f32(yd), "name": name,
                          "line": {"color": colour, "width": 1.2}, "xaxis": xaxis, "yaxis": yaxis,
                          "showlegend": legend, "hovertemplate": "t=%{x:.3f} s<br>%{y:.4g}<extra>" + name + "</extra>"}
    if dash:
        tr["line"]["dash"] = dash
    if opacity is not None:
        tr["opacity"] = opacity
    if group:
        tr["legendgroup"] = group
    return tr


def _grid(rows: int, cols: int, titles: Sequence[str], ylabels: Sequence[str], height: int,
          log: Sequence[bool] = (), xrange: tuple[float, float] | None = None) -> dict[str, Any]:
    """A layout of rows × cols panels, each column sharing its x axis; panel i is row-major.

    ``xrange`` fixes the time axis (otherwise the cursor shape would widen Plotly's autorange)."""
    layout: dict[str, Any] = {"height": height, "margin": {"l": 60, "r": 15, "t": 40, "b": 40},
                              "hovermode": "x unified", "legend": {"orientation": "h", "y": -0.08},
                              "annotations": [], "shapes": [], "template": {"layout": {"font": {"size": 11}}}}
    gap_x, gap_y = 0.08, 0.09
    w = (1.0 - gap_x * (cols - 1)) / cols
    h = (1.0 - gap_y * (rows - 1)) / rows
    for i in range(rows * cols):
        r, c = divmod(i, cols)
        ax = "" if i == 0 else str(i + 1)
        x0 = c * (w + gap_x)
        y1 = 1.0 - r * (h + gap_y)
        xa: dict[str, Any] = {"domain": [x0, x0 + w], "anchor": f"y{ax}", "showgrid": True}
        if r < rows - 1:
            xa["showticklabels"] = False
        else:
            xa["title"] = {"text": "t [s]"}
        if r > 0:  # share x within the column (with the panel of the first row)
            xa["matches"] = "x" if c == 0 else f"x{c + 1}"
        elif xrange is not None:
            xa["range"] = [float(xrange[0]), float(xrange[1])]
        ya: dict[str, Any] = {"domain": [y1 - h, y1], "anchor": f"x{ax}", "title": {"text": ylabels[i]},
                              "exponentformat": "e", "showgrid": True}
        if i < len(log) and log[i]:
            ya["type"] = "log"
        layout[f"xaxis{ax}"] = xa
        layout[f"yaxis{ax}"] = ya
        layout["annotations"].append({"text": titles[i], "xref": "paper", "yref": "paper", "x": x0, "y": y1 + 0.01,
                                      "xanchor": "left", "yanchor": "bottom", "showarrow": False,
                                      "font": {"size": 11}})
    layout["_panels"] = rows * cols
    return layout


def _events(layout: dict[str, Any], events: Sequence[dict[str, Any]], lo: float, hi: float) -> None:
    """Event lines (and saturation spans) in every panel of ``layout`` within [lo, hi]."""
    n = layout.pop("_panels")
    for i in range(n):
        ax = "" if i == 0 else str(i + 1)
        for ev in events:
            label, colour = EVENT_STYLE.get(ev["kind"], (ev["kind"], "#7f7f7f"))
            t0 = float(ev["t"])
            t1 = float(ev.get("t_end", t0))
            if t1 < lo or t0 > hi:
                continue
            if t1 > t0:
                layout["shapes"].append({"type": "rect", "xref": f"x{ax}", "yref": f"y{ax} domain", "x0": t0,
                                         "x1": t1, "y0": 0, "y1": 1, "fillcolor": colour, "opacity": 0.15,
                                         "line": {"width": 0}, "layer": "below"})
            else:
                layout["shapes"].append({"type": "line", "xref": f"x{ax}", "yref": f"y{ax} domain", "x0": t0,
                                         "x1": t0, "y0": 0, "y1": 1,
                                         "line": {"color": colour, "width": 1, "dash": "dot"}})
                if i == 0:
                    layout["annotations"].append({"text": label, "xref": f"x{ax}", "yref": f"y{ax} domain",
                                                  "x": t0, "y": 1.0, "showarrow": False, "xanchor": "left",
                                                  "yanchor": "top", "font": {"size": 10, "color": colour}})


def _window(r: Result) -> tuple[np.ndarray, float, float]:
    lo, hi = r.meta.get("plot_window", (float(r.t[0]), float(r.t[-1])))
    lo, hi = float(lo), min(float(hi), float(r.t[-1]))
    sel = (r.t >= lo - 1e-9) & (r.t <= hi + 1e-9)
    if not sel.any():  # a run that stopped before the window: show what there is
        sel = np.ones(len(r.t), dtype=bool)
        lo, hi = float(r.t[0]), float(r.t[-1])
    return sel, lo, hi


def _desired_force(r: Result) -> np.ndarray:
    """The desired contact force: the logged ``F_d`` (−Gᵀλ_d along the current normals); for a run
    folder written before it was logged, λ_d along ``meta['push_direction']``."""
    if "F_d" in r.signals and np.any(np.isfinite(r["F_d"])):
        return np.asarray(r["F_d"], float)
    normal = np.asarray(r.meta.get("push_direction", [1.0, 0.0, 0.0]), float)
    lam_d = r["lambda_d"]
    return lam_d[:, :1] * normal[None, :] if lam_d.shape[1] else np.zeros((len(r.t), 3))


def contact_force(r: Result) -> np.ndarray:
    """The contact force F the robot exerts on the surface (world frame), shape (N, 3).

    Run folders written before ``timeseries.csv`` had an ``Fx`` column (its ``x`` is the contact
    point) read back with F_x = NaN; it follows from the normal force, λ = F·n_push (the push
    direction n_push = −∇ψ of ``meta['push_direction']``): F_x = (λ − n_y F_y − n_z F_z)/n_x. Where
    n_x = 0, F_x is tangential and was not logged: it is drawn as 0.
    """
    F = np.array(r["F"], dtype=float)
    if F.shape[1] == 3 and np.all(np.isnan(F[:, 0])):
        n = np.asarray(r.meta.get("push_direction", [1.0, 0.0, 0.0]), float)
        lam = r["lambda"][:, 0] if r["lambda"].shape[1] else np.zeros(len(F))
        if abs(n[0]) > 1e-9:
            F[:, 0] = (lam - n[1] * F[:, 1] - n[2] * F[:, 2]) / n[0]
        else:
            F[:, 0] = 0.0
    return F


def run_figures(r: Result, events: Sequence[dict[str, Any]], max_points: int = 1500) -> list[dict[str, Any]]:
    """The figures of one run: ``[{"id", "title", "figure": {"data", "layout"}}]``."""
    out = []
    sel, lo, hi = _window(r)
    t = r.t[sel]
    n = r["q"].shape[1]
    # Fig. 2: q~_i left, z_i right
    qt, z = r.q_tilde[sel], r.z[sel]
    titles, ylabels, data = [], [], []
    for i in range(n):
        titles += [f"{panel_letter(i)}) tracking error q̃{i + 1}", f"{panel_letter(n + i)}) observation error z{i + 1}"]
        ylabels += [f"q̃{i + 1} [rad]", f"z{i + 1} [rad]"]
        a_l, a_r = ("" if 2 * i == 0 else str(2 * i + 1)), str(2 * i + 2)
        data.append(_line(t, qt[:, i], f"q̃{i + 1}", "#000000", xaxis=f"x{a_l}", yaxis=f"y{a_l}", legend=False,
                          max_points=max_points))
        data.append(_line(t, z[:, i], f"z{i + 1}", "#000000", xaxis=f"x{a_r}", yaxis=f"y{a_r}", legend=False,
                          max_points=max_points))
    lay = _grid(n, 2, titles, ylabels, height=190 * n + 80, xrange=(lo, hi))
    _events(lay, events, lo, hi)
    out.append({"id": "fig2", "title": "Fig. 2 — tracking and observation errors in joint coordinates",
                "figure": {"data": data, "layout": lay}})
    # Fig. 3: x~ left, forces right (measured solid, desired dashed)
    xt, F, Fd = r.x_tilde[sel], contact_force(r)[sel], _desired_force(r)[sel]
    titles, ylabels, data = [], [], []
    for i, lab in enumerate("xyz"):
        titles += [f"{'abc'[i]}) tracking error {lab}̃", f"{'def'[i]}) force F{lab}"]
        ylabels += [f"{lab}̃ [m]", f"F{lab} [N]"]
        a_l, a_r = ("" if i == 0 else str(2 * i + 1)), str(2 * i + 2)
        data.append(_line(t, xt[:, i], f"{lab}̃", "#000000", xaxis=f"x{a_l}", yaxis=f"y{a_l}", legend=False,
                          max_points=max_points))
        data.append(_line(t, F[:, i], "measured" if i == 0 else f"F{lab}", "#000000", xaxis=f"x{a_r}",
                          yaxis=f"y{a_r}", legend=i == 0, group="measured", max_points=max_points))
        data.append(_line(t, Fd[:, i], "desired" if i == 0 else f"F{lab} desired", "#2ca02c", dash="dash",
                          xaxis=f"x{a_r}", yaxis=f"y{a_r}", legend=i == 0, group="desired", max_points=max_points))
    lay = _grid(3, 2, titles, ylabels, height=650, xrange=(lo, hi))
    _events(lay, events, lo, hi)
    out.append({"id": "fig3", "title": "Fig. 3 — Cartesian tracking errors and contact forces",
                "figure": {"data": data, "layout": lay}})
    # Lyapunov (37) and ||x|| (32), whole run, log scale
    ta = r.t
    lo_a, hi_a = float(ta[0]), float(ta[-1])
    V = np.where(r["V"] > 0, r["V"], np.nan)
    nx = np.where(r["norm_x"] > 0, r["norm_x"], np.nan)
    data = [_line(ta, V, "V(x)", "#000000", legend=False, max_points=max_points),
            _line(ta, nx, "‖x‖", "#000000", xaxis="x2", yaxis="y2", legend=False, max_points=max_points)]
    lay = _grid(2, 1, ["Lyapunov function V(x) (37), true q̇", "state norm ‖x‖ (32), x = (s, r, ΔF)"],
                ["V(x)", "‖x‖"], height=460, log=[True, True], xrange=(lo_a, hi_a))
    _events(lay, events, lo_a, hi_a)
    out.append({"id": "lyapunov", "title": "Lyapunov function and state norm", "figure": {"data": data, "layout": lay}})
    # the whole run: normal force, constraint value, torques
    data = []
    m = r["lambda"].shape[1]
    cc = CONSTRAINT_COLOURS if m <= len(CONSTRAINT_COLOURS) else controller_colours(m)
    for j in range(m):
        sfx = "" if m == 1 else str(j + 1)
        colour = cc[j]
        data.append(_line(ta, r["lambda_meas"][:, j], f"λ{sfx} measured (sensor)", colour, dash="dot", legend=True,
                          max_points=max_points, opacity=0.45))
        data.append(_line(ta, r["lambda"][:, j], f"λ{sfx} true", colour, max_points=max_points))
        # the desired force green for one constraint (as in Fig. 3); each constraint's own colour, dashed, for more
        data.append(_line(ta, r["lambda_d"][:, j], f"λ{sfx} desired", "#2ca02c" if m == 1 else colour, dash="dash",
                          max_points=max_points))
        data.append(_line(ta, r["phi"][:, j], f"φ{sfx}", "#1f77b4" if m == 1 else colour, xaxis="x2", yaxis="y2",
                          max_points=max_points))
    for i in range(n):
        data.append(_line(ta, r["tau"][:, i], f"τ{i + 1}", _PALETTE[(i + 1) % len(_PALETTE)], xaxis="x3", yaxis="y3",
                          max_points=max_points))
    lay = _grid(3, 1, ["normal contact force λ (≥ 0: the robot pushes)", "constraint value φ(q) = ψ(x(q))",
                       "applied joint torques τ"], ["λ [N]", "φ [m]", "τ [N·m]"], height=620, xrange=(lo_a, hi_a))
    _events(lay, events, lo_a, hi_a)
    out.append({"id": "overview", "title": "The whole run: contact force, distance to the surface, torques",
                "figure": {"data": data, "layout": lay}})
    return out


def compare_figures(results: dict[str, Result], events: dict[str, list[dict[str, Any]]],
                    max_points: int = 1200) -> list[dict[str, Any]]:
    """The controllers overlaid: |Δλ|, ‖x − x_d‖, ‖q̇ − q̇_o‖ and the torques, over the plot window."""
    names = list(results)
    colours = controller_colours(len(names))
    first = results[names[0]]
    _, lo, hi = _window(first)
    n = first["q"].shape[1]
    panels = [("|Δλ| [N]", "force error |λ − λ_d| (true force)", True),
              ("‖x − x_d‖ [m]", "Cartesian tracking error ‖x − x_d‖", True),
              ("‖q̇ − q̇_o‖ [rad/s]", "velocity-estimation error ‖q̇ − q̇_o‖", True)]
    panels += [(f"τ{i + 1} [N·m]", f"applied torque τ{i + 1}", False) for i in range(n)]
    data = []
    for c, name in enumerate(names):
        r = results[name]
        sel = (r.t >= lo - 1e-9) & (r.t <= hi + 1e-9)
        t = r.t[sel]
        colour = colours[c]
        series = [np.abs(r.delta_lambda[sel]).max(axis=1) if r["lambda"].shape[1] else np.zeros(len(t)),
                  np.linalg.norm(r.x_tilde[sel], axis=1),
                  np.linalg.norm(r["qdot"][sel] - r["qdot_o"][sel], axis=1)]
        series += [r["tau"][sel][:, i] for i in range(n)]
        for p, y in enumerate(series):
            ax = "" if p == 0 else str(p + 1)
            if panels[p][2]:
                y = np.where(y > 0, y, np.nan)
            data.append(_line(t, y, name, colour, xaxis=f"x{ax}", yaxis=f"y{ax}", legend=p == 0, group=name,
                              max_points=max_points))
    lay = _grid(len(panels), 1, [p[1] for p in panels], [p[0] for p in panels], height=230 * len(panels),
                log=[p[2] for p in panels], xrange=(lo, hi))
    merged: list[dict[str, Any]] = []
    for evs in events.values():  # the events common to the runs (the switch), once
        for ev in evs:
            if ev["kind"] in ("force_control", "contact_made") and not any(
                    e["kind"] == ev["kind"] and abs(e["t"] - ev["t"]) < 1e-9 for e in merged):
                merged.append(ev)
            elif ev["kind"] == "diverged":
                merged.append(ev)
    _events(lay, merged, lo, hi)
    return [{"id": "compare", "title": "The controllers overlaid", "figure": {"data": data, "layout": lay}}]
