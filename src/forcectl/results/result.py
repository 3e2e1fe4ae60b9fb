"""Simulation results: named time series, metadata, metrics, files.

A :class:`Result` holds one array per signal, sampled at the controller's instants:

=============  =====  ==========================================================
name           shape  meaning
=============  =====  ==========================================================
q              (N,n)  true joint positions (rad)
qd             (N,n)  desired joint positions q_d
qhat           (N,n)  observer estimate q̂ used at the sample
qdot           (N,n)  true joint velocities (rad/s)
qdot_o         (N,n)  the controller's velocity estimate (q̇_o for the paper's law)
x, xd          (N,3)  contact point and its desired value (m)
lambda         (N,m)  true normal contact force (N, ≥ 0 when pushing)
lambda_d       (N,m)  desired normal force
lambda_meas    (N,m)  what the force sensor gave the controller
phi            (N,m)  constraint value φ(q) (m; drift on a rigid plant)
F              (N,3)  contact force the robot exerts on the surface, world axes (N)
F_d            (N,3)  desired contact force −Gᵀλ_d along the current normals, world axes (N)
F_t            (N,)   tangential (friction) force magnitude ‖(I − P_G)F‖ (N), see :mod:`forcectl.task.forces`
tau            (N,n)  applied joint torque (N·m)
q_meas         (N,n)  encoder readings given to the controller
V, norm_x      (N,)   Lyapunov function (37) and ‖x‖ (32), computed with the true q̇
=============  =====  ==========================================================
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from forcectl.util.jsonable import jsonable as _jsonable

__all__ = ["Result", "compute_metrics", "CSV_LAYOUT", "CSV_FLOAT_FORMAT", "SCALAR_SIGNALS", "PER_CONSTRAINT"]

# The column spec of ``timeseries.csv`` (the one place that defines its columns and their order):
# (signal, column prefix or explicit names). A prefix expands to prefix1..prefixk for a k-wide
# signal, except that a per-constraint signal with m = 1 keeps the bare name (``lambda``,
# ``lambda_d``; m > 1: ``lambda1..lambdam``, ``lambda_d1..lambda_dm``) and a scalar signal is one column.
CSV_LAYOUT: list[tuple[str, Any]] = [
    ("q", "q"), ("qd", "qd"), ("qhat", "qhat"), ("qdot", "qdot"), ("qdot_o", "qdot_o"),
    ("x", ["x", "y", "z"]), ("xd", ["xd", "yd", "zd"]),
    ("lambda", "lambda"), ("lambda_d", "lambda_d"), ("phi", "phi"), ("tau", "tau"),
    ("lambda_meas", "lambda_meas"), ("F", ["Fx", "Fy", "Fz"]), ("F_t", "F_t"), ("F_d", ["Fdx", "Fdy", "Fdz"]),
    ("q_meas", "q_meas"), ("V", "V"), ("norm_x", "norm_x"),
    # only with controller.force_source: estimated (an extension beyond the paper)
    ("lambda_hat", "lambda_hat"), ("lambda_hat_error", "lambda_hat_error"),
]
#: signals of one value per sample (one column, no index)
SCALAR_SIGNALS = frozenset({"V", "norm_x", "F_t"})
#: signals with one value per constraint (m = 1: the bare column name)
PER_CONSTRAINT = frozenset({"lambda", "lambda_d", "phi", "lambda_meas", "lambda_hat", "lambda_hat_error"})
_PER_CONSTRAINT = PER_CONSTRAINT
#: number format of the CSV: 17 significant digits round-trip every float64 exactly
#: (a value read back is the value computed)
CSV_FLOAT_FORMAT = "%.17g"


def _names(signal: str, spec: Any, width: int) -> list[str | None]:
    if isinstance(spec, list):
        return spec
    if width == 0:
        return []
    if signal in SCALAR_SIGNALS:
        return [spec]
    if signal in _PER_CONSTRAINT and width == 1:
        return [spec]
    return [f"{spec}{i + 1}" for i in range(width)]


@dataclass
class Result:
    """Named time series of one run, with metadata and events.

    Attributes
    ----------
    t
        Sample instants (s).
    signals
        Signal name → array of shape (N,) or (N, k); see the module docstring.
    meta
        Run metadata (scenario name, status, timing, divergence details).
    events
        Discrete events: ``{"t", "kind", "detail"}`` (mode switches, contact loss, ...).
    """

    t: np.ndarray
    signals: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    metrics: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signals[name]

    # ------------------------------------------------------------------ display
    #: metrics shown by ``repr`` and the notebook display (when present)
    SUMMARY_METRICS = ("rms_delta_lambda", "rms_cartesian_error", "rms_q_tilde", "rms_z", "peak_torque")

    def _summary(self) -> tuple[str, str, list[tuple[str, str]], list[tuple[str, Any]]]:
        name = str(self.meta.get("scenario", "?"))
        span = (f"t = {float(self.t[0]):g} … {float(self.t[-1]):g} s, {len(self.t)} samples" if len(self.t)
                else "no samples")
        sigs = [(k, "×".join(str(d) for d in v.shape)) for k, v in self.signals.items()]
        mets = [(k, self.metrics[k]) for k in self.SUMMARY_METRICS if k in self.metrics]
        return name, span, sigs, mets

    def __repr__(self) -> str:
        """A short summary (scenario, status, time span, signal names, a few metrics): never the data."""
        name, span, sigs, mets = self._summary()
        m = ", ".join(f"{k}={v:.3g}" if isinstance(v, (int, float)) else f"{k}={v}" for k, v in mets)
        return (f"<Result {name!r} status={self.status!r} {span}; signals: {', '.join(k for k, _ in sigs)}; "
                f"{len(self.events)} events" + (f"; {m}" if m else "") + ">")

    def _repr_html_(self) -> str:
        """The notebook display: the summary as a small table."""
        import html

        name, span, sigs, mets = self._summary()
        rows = [("scenario", name), ("status", self.status), ("samples", span),
                ("signals", ", ".join(f"{k} ({shape})" for k, shape in sigs)), ("events", str(len(self.events)))]
        rows += [(k, f"{v:.4g}" if isinstance(v, (int, float)) else str(v)) for k, v in mets]
        body = "".join(f"<tr><th style='text-align:left'>{html.escape(k)}</th><td style='text-align:left'>"
                       f"{html.escape(str(v))}</td></tr>" for k, v in rows)
        return f"<table><caption style='text-align:left'>forcectl Result</caption>{body}</table>"

    @classmethod
    def load(cls, folder: str | Path) -> "Result":
        """A run folder read back: ``timeseries.csv`` with ``metrics.json``'s meta, metrics and events.

        Raises
        ------
        RunFolderError
            Naming the missing or unreadable file.
        """
        from forcectl.errors import RunFolderError

        folder = Path(folder)
        missing = [f for f in ("timeseries.csv", "metrics.json") if not (folder / f).is_file()]
        if missing:
            raise RunFolderError(f"{folder}: not a run folder (missing {', '.join(missing)})")
        try:
            doc = json.loads((folder / "metrics.json").read_text())
        except (OSError, ValueError) as exc:
            raise RunFolderError(f"{folder / 'metrics.json'}: unreadable ({exc})") from None
        shapes = {"meta": dict, "events": list, "metrics": dict}
        if not isinstance(doc, dict) or any(not isinstance(doc.get(k, t()), t) for k, t in shapes.items()):
            raise RunFolderError(f"{folder / 'metrics.json'}: damaged (not the mapping forcectl writes: meta and "
                                 f"metrics mappings, events a list)")
        try:
            res = cls.from_csv(folder / "timeseries.csv", meta=dict(doc.get("meta", {})))
        except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
            raise RunFolderError(f"{folder / 'timeseries.csv'}: unreadable ({exc})") from None
        res.metrics = dict(doc.get("metrics", {}))
        res.events = list(doc.get("events", []))
        return res

    @property
    def status(self) -> str:
        return self.meta.get("status", "ok")

    @property
    def q_tilde(self) -> np.ndarray:
        """q̃ = q − q_d (5)."""
        return self.signals["q"] - self.signals["qd"]

    @property
    def z(self) -> np.ndarray:
        """Observation error z = q − q̂ (6)."""
        return self.signals["q"] - self.signals["qhat"]

    @property
    def x_tilde(self) -> np.ndarray:
        """Cartesian tracking error x − x_d."""
        return self.signals["x"] - self.signals["xd"]

    @property
    def delta_lambda(self) -> np.ndarray:
        """Δλ = λ − λ_d (8), true force."""
        return self.signals["lambda"] - self.signals["lambda_d"]

    # ------------------------------------------------------------------ export
    def columns(self) -> dict[str, np.ndarray]:
        """Flat columns in the order of ``timeseries.csv``."""
        cols: dict[str, np.ndarray] = {"t": self.t}
        for sig, spec in CSV_LAYOUT:
            a = self.signals.get(sig)
            if a is None:
                continue
            a2 = a.reshape(len(self.t), int(np.prod(a.shape[1:], dtype=int)))  # also for 0 rows
            for j, name in enumerate(_names(sig, spec, a2.shape[1])):
                if name is not None:
                    cols[name] = a2[:, j]
        return cols

    def to_pandas(self):
        """A ``pandas.DataFrame`` of :meth:`columns` (pandas is imported lazily)."""
        import pandas as pd

        return pd.DataFrame(self.columns())

    def to_csv(self, path: str | Path) -> None:
        """Write ``timeseries.csv`` (atomically: a temporary name renamed into place)."""
        from forcectl.util.atomic import atomic_path

        cols = self.columns()
        names = list(cols)
        data = np.column_stack([cols[k] for k in names])
        with atomic_path(path) as tmp:
            np.savetxt(tmp, data, delimiter=",", header=",".join(names), comments="", fmt=CSV_FLOAT_FORMAT)

    @classmethod
    def from_csv(cls, path: str | Path, meta: dict[str, Any] | None = None) -> "Result":
        """Load a ``timeseries.csv`` back (signals regrouped by their CSV prefixes).

        The file holds no metadata: without ``meta`` the status is ``"unknown"``; :meth:`load`
        reads a whole run folder, metrics and events included."""
        path = Path(path)
        with open(path) as f:
            header = f.readline().strip().split(",")
        import warnings

        with warnings.catch_warnings():  # a run stopped before its first sample: a header-only file
            warnings.simplefilter("ignore", UserWarning)
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        if not data.size:
            data = np.zeros((0, len(header)))
        col = {name: data[:, i] for i, name in enumerate(header)}
        signals: dict[str, np.ndarray] = {}
        for sig, spec in CSV_LAYOUT:
            if isinstance(spec, list):
                names = [s for s in spec if s is not None]
                if any(s in col for s in names):  # a missing column (an older file) reads as NaN
                    arr = np.full((len(data), len(spec)), np.nan)
                    for j, s in enumerate(spec):
                        if s is not None and s in col:
                            arr[:, j] = col[s]
                    signals[sig] = arr
                continue
            if spec in col and sig in SCALAR_SIGNALS:
                signals[sig] = col[spec]
                continue
            if spec in col:
                signals[sig] = col[spec][:, None]
                continue
            i, arr = 1, []
            while f"{spec}{i}" in col:
                arr.append(col[f"{spec}{i}"])
                i += 1
            if arr:
                signals[sig] = np.column_stack(arr)
        return cls(t=col["t"], signals=signals, meta={"status": "unknown"} if meta is None else meta)

    def save(self, folder: str | Path, scenario_yaml: str | None = None, figures: bool = True,
             drawer: Any = None) -> Path:
        """Write ``timeseries.csv``, ``metrics.json``, ``scenario.yaml`` and the figures.

        Every file is written under a temporary name and renamed into place (:mod:`forcectl.util.atomic`).
        ``drawer``: a :class:`forcectl.results.drawer.FigureDrawer` started before the run, which draws
        the figures (the same files; drawn here when it fails).
        """
        from forcectl.util.atomic import write_text
        from forcectl.errors import OutputError

        folder = Path(folder)
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"cannot create the output folder {folder}: {exc.strerror or exc}", path=folder) from None
        ts = folder / "timeseries.csv"
        streamed = getattr(self, "timeseries_path", None)  # already streamed there (forcectl.results.stream)
        if streamed is None or Path(streamed).resolve() != ts.resolve():
            self.to_csv(ts)
        if not self.metrics:
            self.metrics = compute_metrics(self)
        doc = {"meta": self.meta, "metrics": self.metrics, "events": self.events}
        write_text(folder / "metrics.json", json.dumps(_jsonable(doc), indent=2))
        if scenario_yaml is not None:
            write_text(folder / "scenario.yaml", scenario_yaml)
        source = getattr(self, "preview", self)  # a long streamed run: its preview (every s-th row)
        if figures and len(source.t) > 1:
            if drawer is not None and drawer.draw(source, folder):
                return folder
            from forcectl.results import figures as figs

            figs.save_all(source, folder)
        return folder

    def plot(self, kind: str = "fig3"):
        """Paper-style figure: ``"fig2"`` (q̃, z), ``"fig3"`` (x̃ and forces in world axes), ``"forces"``
        (normal force per constraint and tangential force) or ``"lyapunov"``."""
        from forcectl.results import figures as figs

        return {"fig2": figs.fig2, "fig3": figs.fig3, "forces": figs.forces, "lyapunov": figs.lyapunov}[kind](self)





def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a)))) if a.size else float("nan")


def _absmax(a: np.ndarray) -> float:
    return float(np.max(np.abs(a))) if a.size else float("nan")


#: default relative tolerance of the V-increase count (see :func:`compute_metrics`)
V_TOLERANCE = 1e-2


def compute_metrics(result: Result, t_from: float | None = None, v_tolerance: float = V_TOLERANCE) -> dict[str, Any]:
    """RMS and max errors after the transient (t ≥ ``t_from``, default ``meta['metrics_from']``).

    Joint errors (q̃, z) are reported per joint and as the RMS over all joints; Cartesian errors per
    axis and as the RMS of ‖x − x_d‖; force errors from the true λ.

    Lyapunov evidence (V of (37), logged with the true q̇): ``V_increase_fraction`` is the fraction
    of consecutive samples after the transient where V increases by more than
    ``v_tolerance``·max(V, 1e-12) + 1e-15, i.e. by more than the relative tolerance in one sample;
    ``V_transient_increase_fraction`` the same over the transient (from the first sample to
    ``t_from``), where V is far above its floor and must fall at every sample; ``V_max_increase``
    and ``V_max_relative_increase`` the largest increase after the transient; ``V_decay`` the
    largest V after the transient over V at the first sample. The default tolerance 1e-2 is set by
    the sampled-data floor: with T fixed, V settles at a floor O(T²) that follows the reference
    (on a465-paper V_floor ≈ 1.4e-8 at T = 7 ms, 3.4e-9 at 3.5 ms) and moves with it by up to
    ≈ 0.5 % per sample, while a diverging loop grows V by orders of magnitude more.
    """
    t = result.t
    if t_from is None:
        t_from = result.meta.get("metrics_from", t[0] if len(t) else 0.0)
    sel = t >= t_from - 1e-12
    out: dict[str, Any] = {"t_from": float(t_from), "samples": int(sel.sum())}
    if not sel.any():
        if not len(t):
            out["note"] = "no samples"
            return out
        sel = np.ones(len(t), dtype=bool)  # a run that stopped early: report what there is
        out["t_from"] = float(t[0])
        out["samples"] = int(len(t))
        out["note"] = f"the run ended before t = {t_from:g} s; metrics cover the whole run"
    qt, z, xt = result.q_tilde[sel], result.z[sel], result.x_tilde[sel]
    out["rms_q_tilde"] = _rms(qt)
    out["max_q_tilde"] = _absmax(qt)
    out["rms_q_tilde_per_joint"] = [_rms(qt[:, i]) for i in range(qt.shape[1])]
    out["rms_z"] = _rms(z)
    out["max_z"] = _absmax(z)
    out["rms_z_per_joint"] = [_rms(z[:, i]) for i in range(z.shape[1])]
    out["rms_cartesian_error"] = _rms(np.linalg.norm(xt, axis=1))
    out["max_cartesian_error"] = float(np.max(np.linalg.norm(xt, axis=1)))
    out["rms_cartesian_error_xyz"] = [_rms(xt[:, i]) for i in range(3)]
    qdot_err = result["qdot"][sel] - result["qdot_o"][sel]
    if np.all(np.isfinite(qdot_err)):
        out["rms_velocity_error"] = _rms(qdot_err)
    if result["lambda"].shape[1]:
        dl = result.delta_lambda[sel]
        out["rms_delta_lambda"] = _rms(dl)
        out["max_delta_lambda"] = _absmax(dl)
        # the constraint value from the start of force control on (before it, e.g. during a free-space
        # approach, φ is the distance to the surface, not a drift)
        t_force = result.meta.get("plot_window", (t[0] if len(t) else 0.0,))[0]
        phi = result["phi"][(t >= t_force - 1e-12) & np.isfinite(result["phi"][:, 0])]
        out["max_abs_phi"] = _absmax(phi)
    tau = result["tau"][sel]
    dt = np.diff(t[sel])
    out["peak_torque"] = _absmax(tau)
    if len(tau) > 1 and dt.sum() > 0:
        out["torque_variation_per_s"] = float(np.abs(np.diff(tau, axis=0)).sum() / dt.sum())
    V = result["V"][sel]
    if np.all(np.isfinite(V)) and len(V) > 1:
        dV = np.diff(V)
        tol = v_tolerance * np.maximum(V[:-1], 1e-12) + 1e-15
        inc = dV > tol
        out["V_increase_tolerance"] = f"dV > {v_tolerance:g}*max(V,1e-12) + 1e-15"
        out["V_increase_fraction"] = float(inc.mean())
        out["V_max_increase"] = float(dV.max())
        out["V_max_relative_increase"] = float(np.max(dV / np.maximum(V[:-1], 1e-300)))
        out["V_final"] = float(V[-1])
        V_all = result["V"]
        if np.isfinite(V_all[0]) and V_all[0] > 0:
            out["V_decay"] = float(V.max() / V_all[0])
        pre = V_all[(t < t_from - 1e-12) & np.isfinite(V_all)]
        if len(pre) > 1:
            dpre = np.diff(pre)
            out["V_transient_increase_fraction"] = float(
                (dpre > v_tolerance * np.maximum(pre[:-1], 1e-12) + 1e-15).mean())
    out["status"] = result.status
    return out


#: compare.csv columns after ``controller``: (key, label with unit)
COMPARE_METRICS: list[tuple[str, str]] = [
    ("rms_delta_lambda", "RMS |d_lambda| [N]"),
    ("max_delta_lambda", "max |d_lambda| [N]"),
    ("rms_cartesian_error", "RMS |x - x_d| [m]"),
    ("max_cartesian_error", "max |x - x_d| [m]"),
    ("rms_velocity_error", "RMS qdot - qdot_o [rad/s]"),
    ("torque_variation_per_s", "torque chatter TV(tau)/s [N m/s]"),
    ("peak_torque", "peak |tau| [N m]"),
    ("saturated_time", "saturated time [s]"),
    ("diverged", "diverged"),
    ("diverged_at", "diverged at t [s]"),
    ("status", "status"),
]
