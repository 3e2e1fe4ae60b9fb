"""Paper-style figures. Every function returns a :class:`matplotlib.figure.Figure`; nothing here
calls ``plt.show()``. The Agg backend is used unless the caller already chose one.

* :func:`fig2` — Fig. 2 of the paper: tracking errors q̃ᵢ (left) and observation errors zᵢ (right).
* :func:`fig3` — Fig. 3: Cartesian errors x̃, ỹ, z̃ (left) and the contact force F_x, F_y, F_z in
  world axes (right), measured solid, desired dashed: the desired force is −Σᵢ λ_d,ᵢ∇ψᵢ(x(t)),
  along each constraint's *current* normal (columns ``Fdx, Fdy, Fdz``; on the paper's wall F_x is
  the normal force and F_y, F_z the tangential ones).
* :func:`forces` — per constraint i the normal force λᵢ against λ_d,ᵢ, labelled by the surface,
  and the tangential (friction) force magnitude F_t (desired 0), for any m.
* :func:`lyapunov` — V(x) of (37) and ‖x‖ of (32) on a log scale.

All plot over the window ``meta['plot_window']`` (t ∈ [t_i, t_f] for the paper's experiment).
"""
from __future__ import annotations

import os
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import matplotlib

# The backend as chosen so far, without resolving an unset one: ``matplotlib.get_backend()`` would
# import pyplot to auto-detect it (~0.1 s), which these Figure-only functions never need.
_chosen = getattr(matplotlib.rcParams, "_get_backend_or_none", matplotlib.get_backend)()
if _chosen is None or _chosen.lower() not in ("agg", "pdf", "svg", "ps", "cairo"):
    try:
        matplotlib.use("Agg")
    except Exception:  # pragma: no cover - a backend already in use
        pass
import numpy as np
from matplotlib.figure import Figure

if TYPE_CHECKING:
    from forcectl.results.result import Result

__all__ = ["fig2", "fig3", "forces", "lyapunov", "save_all", "draw_files", "figure_jobs", "constraint_labels"]


def _grid(fig: Figure, rows: int, cols: int, *, title: bool = True, left: float = 0.85, right: float = 0.2,
          bottom: float = 0.5, top: float = 0.35, wgap: float = 0.95, hgap: float = 0.55, **kw):
    """``fig.subplots(rows, cols)`` placed by fixed margins (inches): room for the tick labels, the y
    label and a ×10ⁿ offset on the left, the axes' titles above, the x label below, the suptitle on top.

    Matplotlib's constrained layout finds the same kind of margins by measuring every text's extent
    (drawing the ticks twice): about half of a figure's cost, for margins that here depend only on
    the font sizes, not on the data.
    """
    w, h = fig.get_size_inches()
    top_in = top + (0.3 if title else 0.0)
    sub_h = (h - bottom - top_in - (rows - 1) * hgap) / rows
    sub_w = (w - left - right - (cols - 1) * wgap) / cols
    fig.subplots_adjust(left=left / w, right=1.0 - right / w, bottom=bottom / h, top=1.0 - top_in / h,
                        wspace=wgap / sub_w, hspace=hgap / sub_h)
    return fig.subplots(rows, cols, **kw)


def _window(r: "Result") -> np.ndarray:
    lo, hi = r.meta.get("plot_window", (r.t[0], r.t[-1]))
    return (r.t >= lo - 1e-9) & (r.t <= hi + 1e-9)


def fig2(r: "Result") -> Figure:
    """Tracking errors q̃ = q − q_d and observation errors z = q − q̂ per joint (paper Fig. 2)."""
    sel = _window(r)
    t = r.t[sel]
    qt, z = r.q_tilde[sel], r.z[sel]
    n = qt.shape[1]
    fig = Figure(figsize=(9, 2.2 * n + 0.6))
    axes = _grid(fig, n, 2, squeeze=False, sharex=True)
    letters = "abcdefghijklmnopqrstuvwxyz"
    for i in range(n):
        axes[i, 0].plot(t, qt[:, i], "k-", lw=0.8)
        axes[i, 0].set_ylabel(f"q̃{i + 1} [rad]")
        axes[i, 0].set_title(f"{letters[i]}) tracking error q̃{i + 1}", fontsize=9, loc="left")
        axes[i, 1].plot(t, z[:, i], "k-", lw=0.8)
        axes[i, 1].set_ylabel(f"z{i + 1} [rad]")
        axes[i, 1].set_title(f"{letters[n + i]}) observation error z{i + 1}", fontsize=9, loc="left")
    for ax in axes.flat:
        ax.grid(True, lw=0.3)
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.suptitle(r.meta.get("title", "Tracking and observation errors in joint coordinates"), fontsize=10)
    return fig


def fig3(r: "Result") -> Figure:
    """Cartesian errors and contact forces, measured (solid) vs desired (dashed) (paper Fig. 3)."""
    sel = _window(r)
    t = r.t[sel]
    xt = r.x_tilde[sel]
    F = r["F"][sel]
    # desired force vector −Gᵀλ_d along the current normals, logged per sample (task/forces.py)
    Fd = r["F_d"][sel] if "F_d" in r.signals else np.full_like(F, np.nan)
    fig = Figure(figsize=(9, 7.2))
    axes = _grid(fig, 3, 2, sharex=True)
    for i, lab in enumerate("xyz"):
        axes[i, 0].plot(t, xt[:, i], "k-", lw=0.8)
        axes[i, 0].set_ylabel(f"{lab}̃ [m]")
        axes[i, 0].set_title(f"{'abc'[i]}) tracking error {lab}̃", fontsize=9, loc="left")
        axes[i, 1].plot(t, F[:, i], "k-", lw=0.8, label="measured")
        axes[i, 1].plot(t, Fd[:, i], "k--", lw=0.8, label="desired")
        axes[i, 1].set_ylabel(f"F{lab} [N]")
        axes[i, 1].set_title(f"{'def'[i]}) force F{lab}", fontsize=9, loc="left")
    axes[0, 1].legend(fontsize=8, loc="best")
    for ax in axes.flat:
        ax.grid(True, lw=0.3)
    for ax in axes[:, 0]:
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.suptitle(r.meta.get("title", "Tracking errors in Cartesian coordinates and contact forces"), fontsize=10)
    return fig


def _num(v: float) -> str:
    return f"{v:.4g}"


def _vec3(v) -> str:
    return "(" + ", ".join(_num(float(x)) for x in v) + ")"


def constraint_labels(surface: dict | None, m: int) -> list[str]:
    """One label per constraint from the surface description (``meta['surface']``)."""
    if not surface:
        return [f"constraint {i + 1}" for i in range(m)]
    kind = surface.get("type", "surface")
    if kind == "plane":
        return [f"plane, normal {_vec3(surface['normal'])} through {_vec3(surface['point'])}"]
    if kind == "planes":
        return [f"plane {i + 1}, normal {_vec3(nrm)} through {_vec3(pt)}"
                for i, (nrm, pt) in enumerate(zip(surface["normals"], surface["points"]))]
    if kind == "sphere":
        side = "outside" if surface.get("outside", True) else "inside"
        return [f"sphere ({side}), centre {_vec3(surface['center'])}, radius {_num(surface['radius'])}"]
    if kind == "cylinder":
        side = "outside" if surface.get("outside", True) else "inside"
        return [f"cylinder ({side}), axis {_vec3(surface['axis'])} through {_vec3(surface['point'])}, "
                f"radius {_num(surface['radius'])}"]
    if kind == "custom":
        base = f"user surface {surface.get('class', '')}"
        return [base] if m == 1 else [f"{base}, constraint {i + 1}" for i in range(m)]
    detail = ", ".join(f"{k} {v}" for k, v in surface.items() if k != "type")
    base = f"{kind}" + (f" ({detail})" if detail else "")
    return [base] if m == 1 else [f"{base}, constraint {i + 1}" for i in range(m)]


def forces(r: "Result") -> Figure:
    """Normal force λᵢ vs λ_d,ᵢ of every constraint (labelled by the surface) and the tangential force F_t.

    λᵢ is the plant's true normal force (the ``lambda`` columns), λ_d,ᵢ its desired value along
    the constraint's current normal; F_t = ‖(I − P_G)F‖ the friction force magnitude (desired 0).
    """
    sel = _window(r)
    t = r.t[sel]
    lam, lam_d = r["lambda"][sel], r["lambda_d"][sel]
    m = lam.shape[1]
    labels = constraint_labels(r.meta.get("surface"), m)
    rows = m + 1
    fig = Figure(figsize=(9, 2.2 * rows + 0.6))
    axes = _grid(fig, rows, 1, squeeze=False, sharex=True)[:, 0]
    letters = "abcdefghijklmnopqrstuvwxyz"
    for i in range(m):
        ax = axes[i]
        name = "λ" if m == 1 else f"λ{i + 1}"
        ax.plot(t, lam[:, i], "k-", lw=0.8, label="measured")
        ax.plot(t, lam_d[:, i], "k--", lw=0.8, label="desired")
        ax.set_ylabel(f"{name} [N]")
        ax.set_title(f"{letters[i]}) normal force {name}: {labels[i]}", fontsize=9, loc="left")
    axes[0].legend(fontsize=8, loc="best")
    Ft = r["F_t"][sel] if "F_t" in r.signals else np.full(len(t), np.nan)
    ax = axes[m]
    ax.plot(t, Ft, "k-", lw=0.8, label="measured")
    ax.plot(t, np.zeros_like(t), "k--", lw=0.8, label="desired")
    ax.set_ylabel("F_t [N]")
    ax.set_title(f"{letters[m]}) tangential (friction) force |F_t|", fontsize=9, loc="left")
    for a in axes:
        a.grid(True, lw=0.3)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(r.meta.get("title", "Normal force per constraint and tangential force"), fontsize=10)
    return fig


def lyapunov(r: "Result") -> Figure:
    """V(x) (37) and ‖x‖ (32) on a log scale."""
    fig = Figure(figsize=(8, 5))
    ax1, ax2 = _grid(fig, 2, 1, title=False, sharex=True)
    V, nx = r["V"], r["norm_x"]
    ax1.semilogy(r.t, np.where(V > 0, V, np.nan), "k-", lw=0.8)
    ax1.set_ylabel("V(x)")
    ax1.set_title("Lyapunov function (37), true q̇", fontsize=9, loc="left")
    ax2.semilogy(r.t, np.where(nx > 0, nx, np.nan), "k-", lw=0.8)
    ax2.set_ylabel("‖x‖")
    ax2.set_xlabel("t [s]")
    ax2.set_title("state norm (32), x = (s, r, ΔF)", fontsize=9, loc="left")
    for ax in (ax1, ax2):
        ax.grid(True, which="both", lw=0.3)
    return fig


def figure_jobs(jobs: int | None, count: int) -> int:
    """How many processes :func:`save_all` draws ``count`` figures with.

    ``jobs=None`` reads ``FORCECTL_FIGURE_JOBS`` and otherwise uses one process per figure, but
    only where forking is safe and useful: Linux, more than one usable core, and a program with a
    single Python thread (a forked child inherits no other thread and no lock another thread holds).
    """
    if jobs is None:
        env = os.environ.get("FORCECTL_FIGURE_JOBS", "").strip()
        if env:
            try:
                jobs = int(env)
            except ValueError:
                raise ValueError(f"FORCECTL_FIGURE_JOBS must be an integer, got {env!r}") from None
        elif (sys.platform.startswith("linux") and hasattr(os, "fork") and threading.active_count() == 1
              and len(os.sched_getaffinity(0)) > 1):
            jobs = count
        else:
            jobs = 1
    return max(1, min(int(jobs), count))


def save_all(r: "Result", folder: str | Path, dpi: int = 110, jobs: int | None = None) -> list[Path]:
    """Write fig2.png, fig3.png, forces.png (m > 0) and (when V was logged) lyapunov.png into ``folder``.

    The figures are independent, and drawing one costs about a CPU second of Matplotlib, so with
    ``jobs`` > 1 (default: :func:`figure_jobs`) they are drawn at the same time by forked child
    processes (this process draws the first); the files are the same byte for byte as when drawn
    one after the other. A figure a child did not write is drawn here afterwards.
    ``FORCECTL_FIGURE_JOBS=1`` (or ``jobs=1``) draws them one after the other in this process.
    """
    folder = Path(folder)
    makers = [("fig2.png", fig2), ("fig3.png", fig3)]
    if r["lambda"].shape[1]:
        makers.append(("forces.png", forces))
    if "V" in r.signals and np.any(np.isfinite(r["V"])):
        makers.append(("lyapunov.png", lyapunov))
    return draw_files([(lambda fn=fn: fn(r), folder / name) for name, fn in makers], dpi=dpi, jobs=jobs)


def draw_files(tasks: list[tuple[Callable[[], Figure], Path]], dpi: int = 110, jobs: int | None = None) -> list[Path]:
    """Write each ``(make, path)``: the figure ``make()`` returns, saved as ``path`` (atomically).

    With ``jobs`` > 1 (default: :func:`figure_jobs`) forked children draw shares of them at the same
    time as this process (see :func:`save_all`); a figure a child did not write is drawn here afterwards.
    """
    from forcectl.util.atomic import savefig

    def draw(make: Callable[[], Figure], path: Path) -> None:
        savefig(make(), path, dpi=dpi)  # a temporary name renamed into place: never a half-written PNG

    jobs = figure_jobs(jobs, len(tasks))
    if jobs <= 1:
        for make, path in tasks:
            draw(make, path)
        return [path for _, path in tasks]
    shares = [tasks[i::jobs] for i in range(jobs)]  # share 0 is drawn here
    children: list[tuple[int, list]] = []
    try:
        for share in shares[1:]:
            sys.stdout.flush()
            sys.stderr.flush()
            parent = os.getpid()
            pid = os.fork()
            if pid == 0:  # child: draw, then leave at once (no atexit handlers, no buffered output)
                code = 1
                try:
                    from forcectl.util.forked import enter_child

                    enter_child(parent)  # no folder lock outlives a killed parent
                    import signal  # the parent finishes the folder on SIGINT/SIGTERM; so does its child

                    signal.signal(signal.SIGINT, signal.SIG_IGN)
                    signal.signal(signal.SIGTERM, signal.SIG_IGN)
                    for make, path in share:
                        draw(make, path)
                    code = 0
                finally:
                    os._exit(code)
            children.append((pid, share))
        for make, path in shares[0]:
            draw(make, path)
    finally:
        failed = []
        for pid, share in children:
            _, status = os.waitpid(pid, 0)
            if status != 0:
                failed.extend(share)
    for make, path in failed:  # e.g. a child killed: draw its figures here
        draw(make, path)
    return [path for _, path in tasks]
