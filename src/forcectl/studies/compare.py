"""Side by side: the paper's controller and the baselines on the same scenario.

``forcectl compare SCENARIO [--controllers a,b,...] [--out DIR] [--set k=v] [--plant TYPE]`` runs each controller
on the same scenario — same plant, same sensors and seed, same reference, same timing — writes
each run's folder (``DIR/<controller>/``: ``timeseries.csv``, ``metrics.json``, ``scenario.yaml``, and
with ``run_figures`` the run's own figures), a table ``DIR/compare.csv`` with one row per controller,
and four overlaid figures (``compare_force_error.png``, ``compare_tracking_error.png``,
``compare_velocity_error.png``, ``compare_torque.png``). The overlays show every controller; each
run's own four figures cost about a CPU second of Matplotlib, more than most runs of the test bed
cost to simulate, so they are drawn only when asked (``forcectl compare --run-figures``; ``forcectl
report DIR`` shows every run's signals without them). A run that diverges is a row with ``diverged = true`` (its metrics cover
what was computed up to the divergence), not a crash.

How each controller's parameters are derived from the scenario (:func:`controller_spec`):

1. the scenario's own ``controller`` section when it is of that type;
2. otherwise the type's defaults (tuned on the A465 reference), with every parameter that the
   type shares with the scenario's controller copied from it. For the paper's controller this
   means the hybrid-law baselines (``full_state``, ``backward_difference``,
   ``dirty_derivative``) run with the scenario's Λ, K_R, k_f, ξ and β — the comparison is on
   equal terms, only the velocity (and position) estimate differs;
3. then ``compare.overrides.<type>`` of the scenario on top (e.g.
   ``--set compare.overrides.dirty_derivative.cutoff_hz=30``).

The controllers run by default are ``compare.controllers`` of the scenario (default: the paper's
``hybrid_observer`` and all baselines). ``ENTRY+nominal_model`` (e.g. ``hybrid_observer+nominal_model``,
``hybrid_observer_adaptive+nominal_model``) runs ENTRY with the controller on ``robot.model`` instead of
``robot.controller_model`` and without ``coulomb_compensation`` and ``contact_friction``: with an identified controller model
(``forcectl identify``) the same controller before and after identification, side by side.

Metrics (after the transient, t ≥ t_i + ``metrics.transient``; see
:func:`forcectl.results.result.compute_metrics`): RMS and max |Δλ| (true force), RMS and max
‖x − x_d‖, RMS of q̇ − q̇_o over all joints (the controller's velocity estimate against the
plant's true velocity), torque chatter = total variation of τ per second
Σ_k Σ_i |τ_i,k+1 − τ_i,k| / (t_end − t_from), peak |τ|, time spent saturated (0 when the scenario
has no actuator model) and whether the run diverged.
"""
from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from forcectl.errors import DivergenceError, ForcectlError, Interrupted
from forcectl.results.result import Result, compute_metrics
from forcectl.scenario import (ALL_COMPARE_ENTRIES, COMPARE_ENTRIES, CONTROLLER_SPECS, ESTIMATED_FORCE, NOMINAL_MODEL,
                               Scenario,
                       load_scenario)

__all__ = ["COMPARE_METRICS", "ComparisonResult", "UnknownControllerError", "compare", "comparison_figures",
           "comparison_figure_makers", "controller_spec"]

from forcectl.results.result import COMPARE_METRICS  # noqa: E402  (the columns of compare.csv, re-exported)


class UnknownControllerError(ForcectlError, ValueError):
    """A controller name that is not one of :data:`forcectl.scenario.COMPARE_ENTRIES`."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.known = list(COMPARE_ENTRIES)
        super().__init__(f"unknown controller {name!r}; known controllers: {', '.join(self.known)}")


def controller_spec(scenario: Scenario, name: str) -> Any:
    """The spec controller ``name`` runs with on ``scenario`` (rules in the module docstring).

    Raises
    ------
    UnknownControllerError
        When ``name`` is not a known controller type.
    """
    if name not in ALL_COMPARE_ENTRIES:
        raise UnknownControllerError(name)
    name, nominal = name.removesuffix(NOMINAL_MODEL), name.endswith(NOMINAL_MODEL)
    name, estimated = name.removesuffix(ESTIMATED_FORCE), name.endswith(ESTIMATED_FORCE)
    cls = CONTROLLER_SPECS[name]
    base = scenario.controller
    if base.type == name:
        data = base.model_dump(mode="json")
    else:
        shared = (set(cls.model_fields) & set(type(base).model_fields)) - {"type"}
        data = {k: getattr(base, k) for k in cls.model_fields if k in shared}
    data.update(scenario.compare.overrides.get(name, {}))
    data["type"] = name
    if estimated:  # the extension: the same controller without its force sensor
        data["force_source"] = "estimated"
    if nominal:  # the model before identification: no friction compensation
        for key, off in (("coulomb_compensation", False), ("contact_friction", 0.0)):
            if key in cls.model_fields:
                data[key] = off
    return cls.model_validate(data)


def _scenario_for(scenario: Scenario, name: str) -> Scenario:
    d = scenario.to_dict()
    d["controller"] = controller_spec(scenario, name).model_dump(mode="json")
    if name.endswith(NOMINAL_MODEL):  # the controller on robot.model, the plant's nominal model
        d["robot"] = {k: v for k, v in d["robot"].items() if k != "controller_model"}
    return Scenario.from_dict(d, f"{scenario.name} with controller {name}")


def _saturated_time(result: Result) -> float:
    """Time (s) after the transient during which at least one actuator saturated; 0 without actuators."""
    m = result.metrics
    for key in ("saturated_time_after_transient", "saturated_time"):  # sensors.ActuatorModel.report
        if key in m and m[key] is not None:
            return float(m[key])
    sat = result.signals.get("saturated")
    if sat is None or not len(result.t):
        return 0.0
    sel = result.t >= float(m.get("t_from", result.t[0])) - 1e-12
    flags = np.asarray(sat, dtype=float).reshape(len(result.t), -1)[sel]
    return float(np.count_nonzero(np.any(flags > 0.5, axis=1)) * float(result.meta.get("T", 0.0)))


@dataclass
class ComparisonResult:
    """The outcome of :func:`compare`.

    Attributes
    ----------
    scenario
        Name of the scenario.
    rows
        One mapping per controller: ``controller`` and the keys of :data:`COMPARE_METRICS`.
    results
        Controller name → its :class:`~forcectl.results.result.Result` (partial when it diverged).
    specs
        Controller name → the resolved controller section it ran with.
    out
        Output folder, if one was written.
    wall_time
        Controller name → wall-clock seconds of its run.
    """

    scenario: str
    rows: list[dict[str, Any]]
    results: dict[str, Result]
    specs: dict[str, dict[str, Any]] = field(default_factory=dict)
    out: Path | None = None
    wall_time: dict[str, float] = field(default_factory=dict)

    @property
    def controllers(self) -> list[str]:
        return [r["controller"] for r in self.rows]

    def row(self, controller: str) -> dict[str, Any]:
        """The row of one controller."""
        for r in self.rows:
            if r["controller"] == controller:
                return r
        raise KeyError(f"no row for controller {controller!r}; rows: {self.controllers}")

    @property
    def columns(self) -> list[str]:
        return ["controller"] + [k for k, _ in COMPARE_METRICS]

    def to_csv(self, path: str | Path) -> Path:
        """Write ``compare.csv``: header ``controller, <metrics>``, one row per controller."""
        from forcectl.util.atomic import atomic_path

        path = Path(path)
        with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(self.columns)
            for r in self.rows:
                w.writerow([_csv_cell(r.get(c)) for c in self.columns])
        return path

    def to_pandas(self):
        """The table as a ``pandas.DataFrame`` indexed by controller (pandas imported lazily)."""
        import pandas as pd

        return pd.DataFrame(self.rows, columns=self.columns).set_index("controller")

    def table(self) -> str:
        """The table as text: one line per metric, one column per controller."""
        names = self.controllers
        w0 = max(len(lbl) for _, lbl in COMPARE_METRICS) + 2
        w = max(13, *(len(n) + 2 for n in names))
        t_from = next((res.metrics.get("t_from") for res in self.results.values()
                       if res.metrics and "note" not in res.metrics), None)
        lines = [f"scenario {self.scenario}: comparison"]
        if t_from is not None:
            lines.append(f"(after the transient: t >= {t_from:g} s)")
        lines.append("metric".ljust(w0) + "".join(n.rjust(w) for n in names))
        lines.append("-" * (w0 + w * len(names)))
        for key, label in COMPARE_METRICS:
            lines.append(label.ljust(w0) + "".join(_text_cell(r.get(key)).rjust(w) for r in self.rows))
        return "\n".join(lines)


def _csv_cell(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _text_cell(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.3e}"
    return str(v)


def _row(name: str, result: Result, diverged: DivergenceError | None) -> dict[str, Any]:
    m = result.metrics
    row: dict[str, Any] = {"controller": name}
    for key, _ in COMPARE_METRICS:
        if key in ("saturated_time", "diverged", "diverged_at", "status"):
            continue
        v = m.get(key)
        row[key] = float(v) if isinstance(v, (int, float)) and v is not None else math.nan
    row["saturated_time"] = _saturated_time(result)
    row["diverged"] = diverged is not None
    row["diverged_at"] = float(diverged.time) if diverged is not None else math.nan
    row["status"] = result.status
    return row


def compare(
    *,
    scenario: Scenario | str | Path,
    controllers: Sequence[str] | None = None,
    out: str | Path | None = None,
    figures: bool = True,
    run_figures: bool = False,
    progress: Callable[[str, float], Callable[[float], None] | None] | None = None,
    scheduler: str | None = None,
    workers: int | None = 1,
) -> ComparisonResult:
    """Run ``controllers`` on ``scenario`` and tabulate them (see the module docstring).

    Parameters
    ----------
    scenario
        A :class:`~forcectl.scenario.Scenario`, or a built-in name / YAML path.
    controllers
        Controller types to run, in order; default ``scenario.compare.controllers``.
    out
        Folder to write: ``<controller>/`` per run, ``compare.csv`` and the overlaid figures.
    figures
        Also write the overlaid figures (when ``out`` is given).
    run_figures
        Also write each run's own figures into its folder (with ``figures``).
    progress
        Optional factory ``(controller, duration) -> callable(done)`` for a progress display (runs in
        this process); on the engine, any non-None value turns on its runs-done line instead.
    scheduler, workers
        The engine (:class:`forcectl.studies.engine.Engine`): the controllers' runs are its tasks. Default
        ``workers=1``: one after another in this process; ``workers=None``: a local Dask cluster on
        every core; ``scheduler``: an existing Dask cluster (the run folders are then written by the
        workers, so ``out`` must be on a file system they share).

    Returns
    -------
    ComparisonResult

    Raises
    ------
    UnknownControllerError
        Before anything runs, when a name is not a known controller type.
    """
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    names = list(sc.compare.controllers if controllers is None else controllers)
    if not names:
        raise ForcectlError(f"no controllers to compare; known controllers: {', '.join(COMPARE_ENTRIES)}")
    for name in names:
        if name not in ALL_COMPARE_ENTRIES:
            raise UnknownControllerError(name)
    if len(set(names)) != len(names):
        raise ForcectlError(f"controller listed twice in {names}")
    runs = {name: _scenario_for(sc, name) for name in names}  # validate every spec before running any
    folder = Path(out) if out is not None else None
    if folder is not None:
        from forcectl.util import outdir

        if not outdir.held(folder):
            outdir.prepare(folder, key=outdir.command_key("api-compare", sc.to_yaml(), *names),
                           command="forcectl.studies.compare")
    rows, results, walls = [], {}, {}
    from forcectl.studies.engine import Engine, Progress, scheduler_address

    tasks = [{"name": name, "scenario": sc_c.to_dict(), "out": None if folder is None else str(folder / name),
              "figures": figures and run_figures} for name, sc_c in runs.items()]
    done: dict[str, dict[str, Any]] = {}
    stopped: Interrupted | None = None
    if workers == 1 and scheduler_address(scheduler) is None:  # in this process, with per-run progress
        for task in tasks:
            name = task["name"]
            sc_c = runs[name]
            prog = progress(name, sc_c.timing.t_end - sc_c.timing.t_start) if progress is not None else None
            t0 = time.perf_counter()
            try:
                done[name] = _compare_task(task, sc_c, prog)
            except Interrupted as exc:  # keep the finished runs and this partial one; run no more
                stopped = exc
                if exc.result is not None:
                    done[name] = {"result": exc.result, "divergence": None, "wall_s": time.perf_counter() - t0}
                break
            finally:
                if prog is not None and hasattr(prog, "close"):
                    prog.close()
    else:
        bar = Progress(len(tasks), label=f"compare {sc.name}", enabled=progress is not None)
        n = workers if workers is not None else min(len(tasks), __import__("os").cpu_count() or 1)
        with Engine(scheduler, n) as eng:  # a signal: the running ones stop (partial, marked), no others start
            for i, res, err in eng.as_completed(_compare_task, tasks):
                if err is not None:
                    raise err
                if res["result"] is not None:
                    done[tasks[i]["name"]] = res
                if eng.interrupted is None:
                    bar.update("diverged" if res["divergence"] else "ok")
        bar.close()
        if eng.interrupted is not None:
            stopped = Interrupted(eng.interrupted)
    for name, sc_c in runs.items():
        if name not in done:  # interrupted before this run's simulation started
            continue
        r = done[name]
        result = r["result"]
        failure = DivergenceError(*r["divergence"]) if r["divergence"] else None
        walls[name] = r["wall_s"]
        if not result.metrics:
            result.metrics = compute_metrics(result, v_tolerance=sc_c.metrics.v_tolerance)
        results[name] = result
        rows.append(_row(name, result, failure))
    cmp = ComparisonResult(scenario=sc.name, rows=rows, results=results,
                           specs={n: s.controller.model_dump(mode="json") for n, s in runs.items()},
                           out=folder, wall_time=walls)
    if folder is not None and rows:
        from forcectl.util import interrupt

        with interrupt.deferred():  # a signal now: finish these files first (each written atomically)
            cmp.to_csv(folder / "compare.csv")
            if figures:  # the four at once in forked children where that is safe (results.figures.figure_jobs)
                from forcectl.results.figures import draw_files

                draw_files([(make, folder / f"{stem}.png") for stem, make in comparison_figure_makers(cmp).items()],
                           dpi=110)
        if stopped is None and interrupt.received is not None:  # it arrived while they were written
            stopped = Interrupted(interrupt.received)
    if stopped is not None:
        stopped.result = cmp
        raise stopped
    return cmp


def _compare_task(task: dict[str, Any], scenario: Scenario | None = None, progress: Any = None) -> dict[str, Any]:
    """One controller's run (an engine task: module-level, picklable in and out)."""
    from forcectl.sim.experiment import run

    sc_c = scenario if scenario is not None else Scenario.from_dict(task["scenario"], task["name"])
    t0 = time.perf_counter()
    divergence = None
    try:
        result = run(scenario=sc_c, out=task["out"], progress=progress, figures=task["figures"])
    except DivergenceError as exc:
        result = exc.result
        if result is None:  # pragma: no cover - the loop always attaches its partial result
            raise
        divergence = (exc.time, exc.quantity, exc.value, exc.hint)
    except Interrupted as exc:
        if scenario is not None:  # in this process: the caller keeps the finished runs and this one
            raise
        # on an engine worker: the partial run (written, status interrupted; None: stopped in the IK)
        result = exc.result
    return {"result": result, "divergence": divergence, "wall_s": time.perf_counter() - t0}


# ---------------------------------------------------------------------- figures
def _window(r: Result) -> np.ndarray:
    lo, hi = r.meta.get("plot_window", (r.t[0], r.t[-1])) if len(r.t) else (0.0, 0.0)
    return (r.t >= lo - 1e-9) & (r.t <= hi + 1e-9)


def comparison_figures(cmp: ComparisonResult) -> dict[str, Any]:
    """Overlaid figures of every controller: force error, tracking error, velocity error, torque.

    Returns a mapping file stem → :class:`matplotlib.figure.Figure` (never shown). Errors are
    plotted over the scenario's plot window (t ∈ [t_i, t_f]); tracking and velocity errors as
    norms on a log scale. :func:`comparison_figure_makers` gives the same figures one at a time.
    """
    return {stem: make() for stem, make in comparison_figure_makers(cmp).items()}


def comparison_figure_makers(cmp: ComparisonResult) -> dict[str, Callable[[], Any]]:
    """File stem → a function drawing that figure of :func:`comparison_figures` (each independent of
    the others: :func:`forcectl.results.figures.draw_files` draws them in parallel).

    The axes are placed by fixed margins (:func:`forcectl.results.figures._grid`), not by Matplotlib's
    constrained layout, which measures every text twice for margins that depend on the font sizes only.
    """
    from forcectl.results import figures as _figs  # (selects the Agg backend)
    from matplotlib.figure import Figure

    items = [(n, r) for n, r in cmp.results.items() if len(r.t) > 1]

    def new(title: str, ylabel: str, log: bool = False) -> tuple[Any, Any]:
        fig = Figure(figsize=(9, 4))
        ax = _figs._grid(fig, 1, 1, title=False)
        ax.set_title(f"{cmp.scenario}: {title}", fontsize=10)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(ylabel)
        if log:
            ax.set_yscale("log")
        ax.grid(True, lw=0.3)
        return fig, ax

    def force_error() -> Any:
        # the whole window (the contact transient included) and, below, the metrics window
        fig = Figure(figsize=(9, 6))
        ax_all, ax_after = _figs._grid(fig, 2, 1, title=False, hgap=0.75)
        for n, r in items:
            if not r["lambda"].shape[1]:
                continue
            sel = _window(r)
            ax_all.plot(r.t[sel], r.delta_lambda[sel, 0], lw=0.8, label=n)
            after = sel & (r.t >= float(r.metrics.get("t_from", r.t[0])) - 1e-12)
            ax_after.plot(r.t[after], r.delta_lambda[after, 0], lw=0.8, label=n)
        ax_all.set_title(f"{cmp.scenario}: force error (true normal force)", fontsize=10)
        ax_after.set_title("after the transient (the metrics window)", fontsize=9, loc="left")
        for a in (ax_all, ax_after):
            a.set_ylabel("λ − λ_d [N]")
            a.grid(True, lw=0.3)
        ax_after.set_xlabel("t [s]")
        ax_all.legend(fontsize=8, ncol=3)
        return fig

    def tracking_error() -> Any:
        fig, ax = new("Cartesian tracking error", "‖x − x_d‖ [m]", log=True)
        for n, r in items:
            sel = _window(r)
            ax.plot(r.t[sel], np.maximum(np.linalg.norm(r.x_tilde[sel], axis=1), 1e-12), lw=0.8, label=n)
        ax.legend(fontsize=8, ncol=3)
        return fig

    def velocity_error() -> Any:
        fig, ax = new("velocity estimation error", "‖q̇ − q̇_o‖ [rad/s]", log=True)
        for n, r in items:
            sel = _window(r)
            err = np.linalg.norm(r["qdot"][sel] - r["qdot_o"][sel], axis=1)
            exact = bool(np.all(err == 0.0))
            ax.plot(r.t[sel], np.maximum(err, 1e-12), lw=0.8, label=f"{n} (exact, drawn at 1e-12)" if exact else n)
        ax.legend(fontsize=8, ncol=3)
        return fig

    def torque() -> Any:
        n_j = items[0][1]["tau"].shape[1] if items else 1
        fig = Figure(figsize=(9, 2.2 * n_j + 0.6))
        axes = _figs._grid(fig, n_j, 1, squeeze=False, sharex=True, hgap=0.25)[:, 0]
        for n, r in items:
            sel = _window(r)
            for i in range(n_j):
                axes[i].plot(r.t[sel], r["tau"][sel, i], lw=0.7, label=n)
        for i, axi in enumerate(axes):
            axi.set_ylabel(f"τ{i + 1} [N·m]")
            axi.grid(True, lw=0.3)
        axes[0].legend(fontsize=8, ncol=3)
        axes[-1].set_xlabel("t [s]")
        fig.suptitle(f"{cmp.scenario}: applied joint torques", fontsize=10)
        return fig

    return {"compare_force_error": force_error, "compare_tracking_error": tracking_error,
            "compare_velocity_error": velocity_error, "compare_torque": torque}
