"""Pictures of a study: where it works, how large the errors are, what the worst runs did.

* :func:`success_map` — the outcome (ok / diverged / failed) over two chosen axes: on a grid,
  the fraction of ok runs per cell with the counts; otherwise a scatter coloured by outcome;
* :func:`error_distributions` — histograms (log-spaced bins) of the RMS force error |Δλ|, the
  RMS Cartesian tracking error ‖x − x_d‖ and the RMS observation error |z| of the ok runs, after
  the transient (the metrics window of every run);
* :func:`worst_runs` — Δλ(t) and ‖x − x_d‖(t) of the worst runs (the diverged ones first, by
  divergence time, then the largest RMS Δλ). Their time series come from
  ``timeseries/<key>.parquet`` when the study kept them, otherwise the saved scenarios are run
  again here (runs are deterministic: the same numbers).

Every function returns a :class:`matplotlib.figure.Figure` (never shown).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

__all__ = ["success_map", "error_distributions", "worst_runs", "worst_run_keys", "save_study_figures"]

_COLORS = {"ok": "tab:green", "diverged": "tab:red", "failed": "black", "pending": "0.7"}


def _figure(**kw):
    from forcectl.results import figures as _f  # noqa: F401  (selects the Agg backend)
    from matplotlib.figure import Figure

    return Figure(layout="constrained", **kw)


def _column(df, study, name: str) -> str:
    if name in df.columns:
        return name
    if f"{name}[0]" in df.columns:
        return f"{name}[0]"
    raise KeyError(f"no axis column {name!r} in the study table (columns: {', '.join(study.axis_columns())})")


def figure_axes(study, axes: Sequence[str] | None = None) -> list[str]:
    """The two axis columns of the success map: ``axes``, the study's ``figures.axes``, or the first two."""
    if axes:
        return list(axes)
    if study.spec.figures.axes:
        return list(study.spec.figures.axes)
    cols = study.axis_columns()
    return cols[:2] if len(cols) >= 2 else cols * 2


def success_map(res: Any, axes: Sequence[str] | None = None):
    """Outcome over two axes (a heat map of the ok fraction on a grid, else a scatter)."""
    df, study = res.table, res.study
    ax_names = figure_axes(study, axes)
    cx, cy = (_column(df, study, a) for a in ax_names)
    fig = _figure(figsize=(7.0, 5.5))
    ax = fig.subplots()
    x, y = df[cx].to_numpy(dtype=float), df[cy].to_numpy(dtype=float)
    ux, uy = np.unique(x), np.unique(y)
    grid = len(ux) * len(uy) <= 400 and len(ux) <= 20 and len(uy) <= 20 and len(df) >= len(ux) * len(uy)
    if grid and cx != cy:
        F = np.full((len(uy), len(ux)), np.nan)
        for i, yv in enumerate(uy):
            for j, xv in enumerate(ux):
                sel = (x == xv) & (y == yv) & (df["status"] != "pending").to_numpy()
                if sel.any():
                    st = df["status"][sel]
                    F[i, j] = float((st == "ok").mean())
                    ax.text(j, i, f"{int((st == 'ok').sum())}/{int(sel.sum())} ok\n"
                                  f"{int((st == 'diverged').sum())} div", ha="center", va="center", fontsize=7)
        im = ax.imshow(F, origin="lower", cmap="RdYlGn", vmin=0.0, vmax=1.0, aspect="auto")
        fig.colorbar(im, ax=ax, label="fraction of runs ok")
        ax.set_xticks(range(len(ux)), [f"{v:.3g}" for v in ux])
        ax.set_yticks(range(len(uy)), [f"{v:.3g}" for v in uy])
    else:
        for status, color in _COLORS.items():
            sel = (df["status"] == status).to_numpy()
            if sel.any():
                ax.scatter(x[sel], y[sel], s=14 if status == "ok" else 30, c=color,
                           marker="o" if status == "ok" else "x", label=f"{status} ({int(sel.sum())})",
                           alpha=0.7 if status == "ok" else 1.0)
        ax.legend(fontsize=8, loc="best")
    ax.set_xlabel(cx)
    ax.set_ylabel(cy)
    n_ok = int((df["status"] == "ok").sum())
    ax.set_title(f"{study.name}: {n_ok}/{len(df)} runs ok, {int((df['status'] == 'diverged').sum())} diverged",
                 fontsize=10, loc="left")
    return fig


def error_distributions(res: Any):
    """Histograms of the ok runs' RMS |Δλ|, RMS ‖x − x_d‖ and RMS |z| (after the transient)."""
    df = res.table
    ok = df[df["status"] == "ok"]
    panels = [("rms_delta_lambda", "RMS |d_lambda| [N]"), ("rms_cartesian_error", "RMS |x - x_d| [m]"),
              ("rms_z", "RMS z [rad]")]
    panels = [(c, lbl) for c, lbl in panels if c in df.columns]
    fig = _figure(figsize=(4.0 * max(1, len(panels)), 3.6))
    axs = np.atleast_1d(fig.subplots(1, max(1, len(panels))))
    for ax, (col, label) in zip(axs, panels):
        v = ok[col].to_numpy(dtype=float)
        v = v[np.isfinite(v) & (v > 0)]
        if len(v):
            lo, hi = v.min(), v.max()
            bins = np.geomspace(lo, hi * 1.0001, 30) if hi > lo else np.array([lo * 0.9, hi * 1.1])
            ax.hist(v, bins=bins, color="tab:blue", alpha=0.8)
            ax.set_xscale("log")
            for qv, style in zip(np.quantile(v, [0.5, 0.95]), ("-", "--")):
                ax.axvline(qv, color="k", ls=style, lw=1.0)
            ax.set_title(f"median {np.median(v):.2e}, 95 % {np.quantile(v, 0.95):.2e}", fontsize=8)
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
    fig.suptitle(f"{res.study.name}: errors of the {len(ok)} ok runs (after the transient)", fontsize=10)
    return fig


def worst_run_keys(res: Any, k: int = 3) -> list[tuple[int, str, str]]:
    """(run, key, status) of the ``k`` worst runs: diverged first (earliest), then largest RMS |Δλ|."""
    df = res.table
    div = df[df["status"] == "diverged"].sort_values("divergence_time")
    rest = df[df["status"] == "ok"]
    if "rms_delta_lambda" in rest:
        rest = rest.sort_values("rms_delta_lambda", ascending=False)
    sel = list(div.itertuples()) + list(rest.itertuples())
    out, seen = [], set()
    for r in sel:
        if r.key in seen:
            continue
        seen.add(r.key)
        out.append((int(r.run), str(r.key), str(r.status)))
        if len(out) >= k:
            break
    return out


#: ``rerun(scenario_file) -> columns``: the time series of a run computed again from its saved scenario
#: (:func:`forcectl.studies.sweep.rerun_series`); the report never runs a simulation itself
Rerun = Callable[[Path], "dict[str, np.ndarray]"]


def _series(folder: Path, key: str, rerun: Rerun | None) -> dict[str, np.ndarray] | None:
    """The kept time series of run ``key``, else ``rerun`` of its saved scenario, else ``None``."""
    p = folder / "timeseries" / f"{key}.parquet"
    if p.is_file():
        import pyarrow.parquet as pq

        t = pq.read_table(p)
        return {c: t.column(c).to_numpy() for c in t.column_names}
    if rerun is None:
        return None
    return rerun(folder / "scenarios" / f"{key}.yaml")


def worst_runs(res: Any, k: int = 3, rerun: Rerun | None = None):
    """Δλ(t) and ‖x − x_d‖(t) of the ``k`` worst runs (:func:`worst_run_keys`): their kept time series,
    else computed again by ``rerun``; a run with neither is named in the legend, not drawn."""
    worst = worst_run_keys(res, k)
    fig = _figure(figsize=(9.0, 6.0))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    for run, key, status in worst:
        c = _series(Path(res.folder), key, rerun)
        if c is None:
            ax1.plot([], [], label=f"run {run} ({status}): time series not kept")
            continue
        t = c["t"]
        lam = [n for n in c if n.startswith("lambda") and not n.startswith(("lambda_d", "lambda_meas"))]
        lam_d = [n for n in c if n.startswith("lambda_d")]
        label = f"run {run} ({status}, {len(t)} samples)"
        mk = "o" if len(t) < 50 else None  # a run that diverged within a few samples: its points visible
        if lam and lam_d:
            ax1.plot(t, c[lam[0]] - c[lam_d[0]], lw=0.8, marker=mk, label=label)
        ex = np.sqrt((c["x"] - c["xd"]) ** 2 + (c["y"] - c["yd"]) ** 2 + (c["z"] - c["zd"]) ** 2)
        ax2.semilogy(t, np.maximum(ex, 1e-12), lw=0.8, marker=mk, label=label)
    ax1.set_ylabel("d_lambda [N]")
    ax2.set_ylabel("|x - x_d| [m]")
    ax2.set_xlabel("t [s]")
    if worst:
        ax1.legend(fontsize=8, loc="best")
    ax1.set_title(f"{res.study.name}: the {len(worst)} worst runs (diverged first, then largest RMS d_lambda)",
                  fontsize=10, loc="left")
    return fig


def save_study_figures(res: Any, folder: str | Path, axes: Sequence[str] | None = None, worst: int | None = None,
                       dpi: int = 110, scheduler: Any = None, rerun: Rerun | None = None) -> list[Path]:
    """Write ``study_success.png``, ``study_errors.png`` and ``study_worst.png`` into ``folder``."""
    d = Path(folder)
    out = []
    k = res.study.spec.figures.worst if worst is None else worst
    figs = [("study_success.png", lambda: success_map(res, axes)), ("study_errors.png", lambda: error_distributions(res))]
    if k > 0 and ((res.table["status"] == "ok") | (res.table["status"] == "diverged")).any():
        figs.append(("study_worst.png", lambda: worst_runs(res, k, rerun)))
    for name, make in figs:
        fig = make()
        fig.savefig(d / name, dpi=dpi)
        out.append(d / name)
    return out
