"""Conservatism, measured: simulate a grid of (K_R, k_d) pairs and compare with Theorem 3.1.

Each pair is a short run of the scenario (``experiment.run`` with ``controller.K_R``,
``controller.k_d`` and ``timing.t_end`` overridden), marked

* ``diverged`` — the loop stopped on a divergence check (time and quantity kept);
* ``converged`` — it ran to the end and the state norm ‖x‖ of (32), median over the last 10 % of
  the samples, fell below ``converge_ratio``·‖x(0)‖;
* ``bounded`` — it ran to the end without converging that far;
* ``error`` — the run could not be built or raised something else (message kept).

Beside the outcome every cell carries the verdicts of :mod:`forcectl.theory` for its gains
((43), (44), the proof's quadratic form, the practical conditions, the frozen-pose linearisation,
the sample-time figure). :meth:`GainMap.figure` draws the heat map with the region where
(43)–(44) hold and the practical boundaries overlaid; :meth:`GainMap.to_csv` writes the table.

The runs go through :func:`map_executor` — the one place that decides how tasks are executed
(the Dask engine of :mod:`forcectl.studies.engine`: a local cluster by default, ``--scheduler`` for an
existing one).
"""
from __future__ import annotations

import csv
import math
import os
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from forcectl.errors import DivergenceError, ForcectlError, Interrupted, ScenarioError
from forcectl.scenario import Scenario, apply_overrides, as_scenario, load_scenario
from forcectl.theory import GainReport, check_gains, frozen_kd_for

__all__ = ["MapCell", "GainMap", "map_executor", "simulate_cell", "gain_map", "parse_grid"]


#: what starting a local cluster costs before its workers are as far as this process (s, 2 cores): the
#: scheduler and the worker processes, and in each worker the imports and the compiled kernels' loading
CLUSTER_OVERHEAD_S = 4.0


def map_executor(fn: Callable[[Any], Any], tasks: Sequence[Any], jobs: int | None = None,
                 scheduler: str | None = None) -> list[Any]:
    """Run ``fn`` on every task and return the results in task order, on the engine (Dask).

    Parameters
    ----------
    fn
        A picklable (module-level) function of one task.
    tasks
        Picklable task descriptions.
    jobs
        Local worker processes: ``None`` = the number of local cores, ``1`` = in this process.
    scheduler
        Address of an existing Dask scheduler (see :class:`forcectl.studies.engine.Engine`).

    Notes
    -----
    With local workers (no ``scheduler``) a small map is not worth a cluster: the first two tasks run
    in this process, and so do the following ones while the time left, estimated from the last task
    (the first pays the one-off imports), stays below what ``jobs`` workers would save,
    :data:`CLUSTER_OVERHEAD_S`·w/(w − 1); the rest, if any, goes to the cluster. Every task gives the
    same result wherever it runs, so the outcome does not depend on where the split falls.
    """
    from forcectl.util import interrupt

    tasks = list(tasks)
    n = (os.cpu_count() or 1) if jobs is None else int(jobs)
    n = max(1, min(n, len(tasks) or 1))
    out: list[Any] = []
    if scheduler is None:
        budget = math.inf if n == 1 else CLUSTER_OVERHEAD_S * n / (n - 1)
        with interrupt.deferred():  # a signal stops the running cell at its next sample (partial, marked)
            for i, t in enumerate(tasks):
                if interrupt.received is not None:  # SIGINT / SIGTERM: the remaining tasks are not run (None)
                    out.append(None)
                    continue
                t0 = time.perf_counter()
                out.append(fn(t))
                left = len(tasks) - i - 1
                if left and i >= 1 and (time.perf_counter() - t0) * left > budget:
                    break  # the rest is worth the cluster
        if len(out) == len(tasks):
            return out
    from forcectl.studies.engine import run_tasks

    rest = tasks[len(out):]
    return out + run_tasks(fn, rest, scheduler=scheduler, workers=None if jobs is None else min(int(jobs), len(rest)))


@dataclass
class MapCell:
    """One (K_R, k_d) pair: the simulated outcome and the theory's verdicts."""

    K_R: float
    k_d: float
    status: str
    t_end: float
    divergence_time: float = math.nan
    divergence_quantity: str = ""
    norm_x0: float = math.nan
    norm_x_final: float = math.nan
    max_z_final: float = math.nan
    max_q_tilde_final: float = math.nan
    max_delta_lambda_final: float = math.nan
    V_final: float = math.nan
    V_increase_fraction: float = math.nan
    wall_s: float = math.nan
    cond_43: bool = False
    cond_44: bool = False
    proof_bound: bool = False
    practical_domain: bool = False
    practical_reference: bool = False
    constrained_direction: bool = False
    frozen_abscissa: float = math.nan
    sample_time_ratio: float = math.nan
    sample_time_velocity_ratio: float = math.nan
    message: str = ""

    @property
    def sampled_ok(self) -> bool:
        """Both sample-time figures below 2."""
        return self.sample_time_ratio < 2.0 and self.sample_time_velocity_ratio < 2.0

    @property
    def theorem(self) -> bool:
        """(43) and (44) hold."""
        return self.cond_43 and self.cond_44


def simulate_cell(task: dict[str, Any]) -> dict[str, Any]:
    """Run one cell (module-level so it can be sent to worker processes).

    ``task`` holds ``scenario`` (a scenario mapping), ``K_R``, ``k_d``, ``t_end`` and
    ``converge_ratio``. Returns the simulated fields of :class:`MapCell` as a mapping.
    """
    from forcectl.sim.experiment import run

    K_R, k_d, t_end = float(task["K_R"]), float(task["k_d"]), float(task["t_end"])
    out: dict[str, Any] = {"K_R": K_R, "k_d": k_d, "t_end": t_end}
    t0 = time.perf_counter()
    try:
        sc = Scenario.from_dict(apply_overrides(task["scenario"], [f"controller.K_R={K_R!r}", f"controller.k_d={k_d!r}",
                                                                   f"timing.t_end={t_end!r}"]))
        try:
            res = run(scenario=sc, figures=False)
            out["status"] = "run"
        except DivergenceError as exc:
            res = exc.result
            out.update(status="diverged", divergence_time=float(exc.time), divergence_quantity=str(exc.quantity))
        except Interrupted as exc:  # SIGINT / SIGTERM: the partial run, marked
            res = exc.result
            out.update(status="interrupted", message=str(exc))
    except ForcectlError as exc:
        out.update(status="error", message=str(exc), wall_s=time.perf_counter() - t0)
        return out
    out["wall_s"] = time.perf_counter() - t0
    if res is not None and len(res.t):
        nx = res["norm_x"]
        k = max(1, len(res.t) // 10)
        tail = slice(len(res.t) - k, len(res.t))
        out["norm_x0"] = float(nx[0])
        out["norm_x_final"] = float(np.nanmedian(nx[tail]))
        out["max_z_final"] = float(np.max(np.abs(res.z[tail])))
        out["max_q_tilde_final"] = float(np.max(np.abs(res.q_tilde[tail])))
        if res["lambda"].shape[1]:
            out["max_delta_lambda_final"] = float(np.max(np.abs(res.delta_lambda[tail])))
        out["V_final"] = float(res["V"][-1])
        out["V_increase_fraction"] = float(res.metrics.get("V_increase_fraction", math.nan))
    if out["status"] == "run":
        ratio = float(task.get("converge_ratio", 0.1))
        ok = np.isfinite(out.get("norm_x_final", math.nan)) and out["norm_x_final"] < ratio * out["norm_x0"]
        out["status"] = "converged" if ok else "bounded"
    return out


def parse_grid(specs: Iterable[str]) -> dict[str, list[float]]:
    """``["K_R=10,20", "k_d=8,30"]`` → ``{"K_R": [10, 20], "k_d": [8, 30]}`` (both keys required).

    Raises
    ------
    ScenarioError
        For a malformed entry, an unknown key or a non-positive value (naming the entry).
    """
    grid: dict[str, list[float]] = {}
    for item in specs:
        if "=" not in item:
            raise ScenarioError([(f"--grid {item}", "expected NAME=v1,v2,... with NAME K_R or k_d")])
        name, raw = item.split("=", 1)
        name = name.strip()
        if name not in ("K_R", "k_d"):
            raise ScenarioError([(f"--grid {item}", f"unknown gain {name!r}; the map is over K_R and k_d")])
        try:
            vals = [float(v) for v in raw.split(",") if v.strip()]
        except ValueError:
            raise ScenarioError([(f"--grid {item}", "values must be numbers separated by commas")]) from None
        if not vals or any(not (v > 0 and math.isfinite(v)) for v in vals):
            raise ScenarioError([(f"--grid {item}", "values must be positive and finite")])
        grid[name] = sorted(set(vals))
    missing = [k for k in ("K_R", "k_d") if k not in grid]
    if missing:
        raise ScenarioError([("--grid", f"missing --grid {' and '.join(m + '=...' for m in missing)}")])
    return grid


@dataclass
class GainMap:
    """The simulated grid, the theory report of the scenario, and what they say together.

    Attributes
    ----------
    scenario
        Scenario name.
    K_R_values, k_d_values
        The grid axes.
    cells
        One :class:`MapCell` per pair, K_R-major.
    report
        :class:`~forcectl.theory.GainReport` of the scenario (its own gains).
    frozen_curve
        (K_R, smallest k_d with a stable frozen linearisation) pairs for the overlay.
    meta
        Run settings (t_end, converge_ratio, jobs, wall time).
    """

    scenario: str
    K_R_values: list[float]
    k_d_values: list[float]
    cells: list[MapCell]
    report: GainReport
    frozen_curve: list[tuple[float, float]] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    def cell(self, K_R: float, k_d: float) -> MapCell:
        for c in self.cells:
            if math.isclose(c.K_R, K_R) and math.isclose(c.k_d, k_d):
                return c
        raise KeyError((K_R, k_d))

    def summary(self) -> dict[str, Any]:
        """How conservative the sufficient conditions are on this grid."""
        conv = [c for c in self.cells if c.status == "converged"]
        div = [c for c in self.cells if c.status == "diverged"]

        def frac(sel: list[MapCell], pred: Callable[[MapCell], bool]) -> float:
            return float(sum(pred(c) for c in sel) / len(sel)) if sel else math.nan

        def agree(pred: Callable[[MapCell], bool]) -> float:
            done = [c for c in self.cells if c.status in ("converged", "diverged")]
            return frac(done, lambda c: pred(c) == (c.status == "converged"))

        return {
            "cells": len(self.cells), "converged": len(conv), "diverged": len(div),
            "bounded": sum(c.status == "bounded" for c in self.cells),
            "errors": sum(c.status == "error" for c in self.cells),
            "theorem_cells": sum(c.theorem for c in self.cells),
            "converged_certified_by_43_44": frac(conv, lambda c: c.theorem),
            "converged_with_frozen_stable": frac(conv, lambda c: c.frozen_abscissa < 0),
            "diverged_with_frozen_unstable": frac(div, lambda c: c.frozen_abscissa >= 0),
            "agreement_frozen": agree(lambda c: c.frozen_abscissa < 0 and c.sampled_ok),
            "agreement_practical_reference": agree(lambda c: c.practical_reference and c.sampled_ok),
            "agreement_practical_domain": agree(lambda c: c.practical_domain and c.sampled_ok),
            "agreement_theorem": agree(lambda c: c.theorem),
        }

    # ------------------------------------------------------------------ files
    def to_csv(self, path: str | Path) -> Path:
        """One row per cell: the gains, the outcome, the final errors and the theory's verdicts."""
        from forcectl.util.atomic import atomic_path

        p = Path(path)
        names = [f.name for f in fields(MapCell)]
        with atomic_path(p) as tmp, open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(names + ["theorem_43_44"])
            for c in self.cells:
                row = []
                for n in names:
                    v = getattr(c, n)
                    row.append(int(v) if isinstance(v, bool) else (f"{v:.10g}" if isinstance(v, float) else v))
                w.writerow(row + [int(c.theorem)])
        return p

    def save(self, folder: str | Path, dpi: int = 110) -> list[Path]:
        """Write ``gains_map.csv``, ``gains_map.png`` and ``gains_map_summary.json`` into ``folder``."""
        import json

        from forcectl.util.atomic import savefig, write_text
        from forcectl.util.jsonable import jsonable as _jsonable

        d = Path(folder)
        d.mkdir(parents=True, exist_ok=True)
        out = [self.to_csv(d / "gains_map.csv")]
        fig = self.figure()
        savefig(fig, d / "gains_map.png", dpi=dpi)
        out.append(d / "gains_map.png")
        rep = self.report
        doc = {"scenario": self.scenario, "meta": self.meta, "summary": self.summary(),
               "theory": {"lambda_h": rep.robot.lambda_h.value, "lambda_h_conservative": rep.robot.lambda_h.conservative,
                          "certified": rep.bounds.certified, "bounds_used": rep.bounds_used,
                          "lambda_h_used": rep.bounds.lambda_h_bound,
                          "lambda_H": rep.robot.lambda_H.value, "k_c": rep.robot.k_c.value,
                          "mu1": rep.region.mu1, "alpha": rep.region.alpha, "radius": rep.region.a,
                          "alpha_limit": rep.limit.alpha, "frozen_curve": self.frozen_curve}}
        write_text(d / "gains_map_summary.json", json.dumps(_jsonable(doc), indent=2))
        out.append(d / "gains_map_summary.json")
        return out

    # ------------------------------------------------------------------ figure
    def figure(self):
        """Heat map of log10(‖x‖_final/‖x(0)‖) over (k_d, K_R), diverged cells hatched, with the theory overlaid.

        Returns a :class:`matplotlib.figure.Figure` (never shown).
        """
        from forcectl.results import figures as _figs  # noqa: F401  (selects the Agg backend)
        from matplotlib.figure import Figure
        from matplotlib.patches import Patch

        K, Kd = np.array(self.K_R_values), np.array(self.k_d_values)
        ye, xe = _edges(K), _edges(Kd)
        Z = np.full((len(K), len(Kd)), np.nan)
        for c in self.cells:
            i, j = int(np.argmin(np.abs(K - c.K_R))), int(np.argmin(np.abs(Kd - c.k_d)))
            if c.status in ("converged", "bounded") and c.norm_x0 > 0:
                Z[i, j] = math.log10(max(c.norm_x_final, 1e-300) / c.norm_x0)
        fig = Figure(figsize=(8.5, 7.0), layout="constrained")
        ax = fig.subplots()
        finite = Z[np.isfinite(Z)]
        vmin, vmax = (float(finite.min()), float(max(finite.max(), finite.min() + 1e-6))) if finite.size else (-3, 0)
        mesh = ax.pcolormesh(xe, ye, np.ma.masked_invalid(Z), cmap="viridis_r", vmin=vmin, vmax=vmax, shading="flat")
        fig.colorbar(mesh, ax=ax, label="log10(||x|| final / ||x(0)||)  (converged or bounded runs)")
        for c in self.cells:
            i, j = int(np.argmin(np.abs(K - c.K_R))), int(np.argmin(np.abs(Kd - c.k_d)))
            x0, x1, y0, y1 = xe[j], xe[j + 1], ye[i], ye[i + 1]
            xc, yc = math.sqrt(x0 * x1), math.sqrt(y0 * y1)
            if c.status == "diverged":
                ax.fill([x0, x1, x1, x0], [y0, y0, y1, y1], facecolor="0.85", edgecolor="0.4", hatch="xx", lw=0.5)
                txt = f"diverged\nt={c.divergence_time - self.meta.get('t_start', 0.0):.2g}s"
            elif c.status == "error":
                ax.fill([x0, x1, x1, x0], [y0, y0, y1, y1], facecolor="white", edgecolor="red", lw=0.5)
                txt = "error"
            else:
                txt = f"{c.status}\n|x|={c.norm_x_final:.1e}\n|z|={c.max_z_final:.1e}"
            ax.text(xc, yc, txt, ha="center", va="center", fontsize=7,
                    bbox={"facecolor": "white", "alpha": 0.6, "lw": 0, "pad": 1.0})
        # overlays
        rep = self.report
        kr = np.geomspace(ye[0], ye[-1], 200)
        lam_h_c = rep.bounds.lambda_h_bound
        handles = []
        thr43 = rep.region.mu1 + 1.0
        kd44 = (kr + rep.region.alpha) / lam_h_c
        ok = (kr > thr43) & rep.bounds.certified  # an uncertified search certifies no region
        inside = ok & (kd44 < xe[-1])
        if np.any(inside):
            ax.fill_betweenx(kr[inside], kd44[inside], xe[-1], facecolor="none", edgecolor="tab:red", hatch="//", lw=0)
            ax.plot(kd44[inside], kr[inside], color="tab:red", lw=1.5)
            handles.append(Patch(facecolor="none", edgecolor="tab:red", hatch="//", label="(43)-(44) hold"))
        elif not rep.bounds.certified:
            handles.append(Patch(facecolor="none", edgecolor="tab:red", hatch="//",
                                 label="(43)-(44) not certified: the lambda_h search error exceeds lambda_h"))
        else:
            handles.append(Patch(facecolor="none", edgecolor="tab:red", hatch="//",
                                 label=f"(43)-(44) hold nowhere here: need K_R > {thr43:.3g}, "
                                       f"k_d > {(max(thr43, ye[0]) + rep.region.alpha) / lam_h_c:.3g} (a = {rep.region.a:.3g})"))
        lref = float(np.min(rep.reference.lambda_min_H))
        hn = float(np.min(rep.reference.h_normal))
        for lam, style, label in ((rep.robot.lambda_h.value, ":", f"k_d lambda_h = K_R (lambda_h = {rep.robot.lambda_h.value:.3g})"),
                                  (lref, "--", f"k_d min lambda_min(H(q_d)) = K_R ({lref:.3g})"),
                                  (hn, "-.", f"k_d min h_n(q_d) = K_R ({hn:.3g})")):
            (h,) = ax.plot(kr / lam, kr, "k" + style, lw=1.0, label=label)
            handles.append(h)
        if self.frozen_curve:
            fk = np.array(self.frozen_curve)
            fk = fk[np.isfinite(fk[:, 1])]
            if len(fk):
                (h,) = ax.plot(fk[:, 1], fk[:, 0], color="tab:orange", lw=2.0, label="frozen linearisation: stable to the right")
                handles.append(h)
        T, Lmax = float(rep.gains["T"]), float(np.max(rep.gains["Lambda"]))
        for ratio, style in ((2.0, "-"), (1.0, "--")):
            kd_lim = ratio / T - Lmax
            if xe[0] < kd_lim < xe[-1]:
                (h,) = ax.plot([kd_lim, kd_lim], [ye[0], ye[-1]], color="tab:purple", ls=style, lw=1.2,
                               label=f"T(k_d + lambda_max(Lambda)) = {ratio:g}")
                handles.append(h)
        kr_lim = _velocity_limit(rep)
        if ye[0] < kr_lim < ye[-1]:
            (h,) = ax.plot([xe[0], xe[-1]], [kr_lim, kr_lim], color="tab:brown", lw=1.2,
                           label="T lambda_max(H^-1 (K_R + D)) = 2")
            handles.append(h)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(xe[0], xe[-1])
        ax.set_ylim(ye[0], ye[-1])
        ax.set_xticks(Kd, [f"{v:g}" for v in Kd])
        ax.set_yticks(K, [f"{v:g}" for v in K])
        ax.minorticks_off()
        ax.set_xlabel("k_d")
        ax.set_ylabel("K_R (= K_R I)")
        ax.set_title(f"{self.scenario}: {self.meta.get('duration', 0):g} s runs per cell; theory on the same window, "
                     f"Theorem 3.1 region for a = {rep.region.a:.3g}", fontsize=9, loc="left")
        fig.legend(handles=handles, fontsize=7, loc="outside lower center", ncols=2, frameon=False)
        return fig


def _velocity_limit(rep: GainReport) -> float:
    """The K_R (= K_R I) at which T λ_max(H⁻¹(K_R + D)) = 2 at the reference poses (bisection)."""
    from forcectl.theory import velocity_step_ratio

    Hs, D, T = [np.asarray(H) for H in rep.reference.H], np.diag(rep.reference.D), float(rep.gains["T"])
    lo, hi = 0.0, 1.0
    while velocity_step_ratio(T, Hs, hi, D) < 2.0:
        lo, hi = hi, 2.0 * hi
        if hi > 1e9:
            return math.inf
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if velocity_step_ratio(T, Hs, mid, D) < 2.0 else (lo, mid)
    return hi


def _edges(v: np.ndarray) -> np.ndarray:
    """Cell edges on a log axis: geometric midpoints, extended by half a step at the ends."""
    v = np.asarray(v, dtype=float)
    if len(v) == 1:
        return np.array([v[0] / 1.5, v[0] * 1.5])
    mid = np.sqrt(v[:-1] * v[1:])
    return np.concatenate([[v[0] ** 2 / mid[0]], mid, [v[-1] ** 2 / mid[-1]]])


def gain_map(scenario: Scenario | str, K_R: Sequence[float], k_d: Sequence[float], *, t_end: float | None = None,
             jobs: int | None = None, radius: float | None = None, overrides: Sequence[str] | None = None,
             converge_ratio: float = 0.1, frozen_points: int = 8, report: GainReport | None = None,
             scheduler: str | None = None) -> GainMap:
    """Simulate every (K_R, k_d) pair of the grid and attach the theory's verdicts.

    Parameters
    ----------
    scenario
        Scenario or built-in name / path (controller ``hybrid_observer``).
    K_R, k_d
        Grid values (K_R = value·I).
    t_end
        End time of each run (default t_start + 3 s).
    jobs
        Local worker processes for :func:`map_executor` (default: local cores).
    scheduler
        Address of an existing Dask scheduler (default: Dask's configuration, else a local cluster).
    radius
        Region radius a for the theory overlay (default as in :func:`~forcectl.theory.check_gains`).
    overrides
        Scenario overrides applied first.
    converge_ratio
        A completed run is ``converged`` when its final ‖x‖ < converge_ratio·‖x(0)‖.
    frozen_points
        K_R values at which the frozen-linearisation boundary is computed for the overlay (0: none).
    report
        A :class:`~forcectl.theory.GainReport` of the scenario to reuse.
    """
    sc = as_scenario(scenario, overrides)
    t_stop = float(t_end) if t_end is not None else sc.timing.t_start + 3.0
    if t_stop <= sc.timing.t_start:
        raise ScenarioError([("--t-end", f"t_end ({t_stop}) must be after timing.t_start ({sc.timing.t_start})")])
    # the theory is evaluated on the same window as the runs (reference poses over [t_start, t_end])
    rep = report if report is not None else check_gains(sc, radius=radius, overrides=[f"timing.t_end={t_stop!r}"])
    base = sc.to_dict()
    K_vals, kd_vals = [float(v) for v in K_R], [float(v) for v in k_d]
    tasks = [{"scenario": base, "K_R": kr, "k_d": kd, "t_end": t_stop, "converge_ratio": converge_ratio}
             for kr in K_vals for kd in kd_vals]
    t0 = time.perf_counter()
    results = map_executor(simulate_cell, tasks, jobs, scheduler)
    wall = time.perf_counter() - t0
    cells = []
    for task, r in zip(tasks, results):
        if r is None:  # interrupted before this cell ran
            r = {"K_R": task["K_R"], "k_d": task["k_d"], "t_end": task["t_end"], "status": "interrupted",
                 "message": "not run: interrupted"}
        th = rep.evaluate(K_R=r["K_R"], k_d=r["k_d"], thresholds=False)
        cond = {c.key: c for c in th.conditions}
        cells.append(MapCell(**r, cond_43=cond["43"].holds, cond_44=cond["44"].holds, proof_bound=cond["proof"].holds,
                             practical_domain=cond["practical_domain"].holds,
                             practical_reference=cond["practical_reference"].holds,
                             constrained_direction=cond["constrained_direction"].holds,
                             frozen_abscissa=cond["frozen"].lhs, sample_time_ratio=cond["sample_time"].lhs,
                             sample_time_velocity_ratio=cond["sample_time_velocity"].lhs))
    curve: list[tuple[float, float]] = []
    from forcectl.util import interrupt

    if frozen_points > 0 and interrupt.received is None:
        lo, hi = min(K_vals), max(K_vals)
        for kr in np.geomspace(lo / 1.5, hi * 1.5, frozen_points):
            curve.append((float(kr), float(frozen_kd_for(rep.reference, rep.gains, kr))))
    meta = {"t_start": sc.timing.t_start, "t_end": t_stop, "duration": t_stop - sc.timing.t_start,
            "converge_ratio": converge_ratio, "jobs": jobs, "wall_s": wall, "radius": rep.region.a}
    gm = GainMap(scenario=sc.name, K_R_values=K_vals, k_d_values=kd_vals, cells=cells, report=rep,
                 frozen_curve=curve, meta=meta)
    if interrupt.received is not None:  # the finished cells are kept, the others marked interrupted
        gm.meta["interrupted"] = interrupt.signal_name(interrupt.received)
        raise Interrupted(interrupt.received, gm)
    return gm
