"""The time series streamed to disk while a run goes: memory flat in the run length.

:class:`TimeSeriesWriter` is the loop's sink (``simulate(..., sink=...)``). The loop keeps
:data:`forcectl.sim.loop.CHUNK_ROWS` rows in memory and hands each full chunk here; it is appended to
``timeseries.csv`` under a temporary name (renamed into place when the run ends, also when it
diverges or is interrupted, so the file is always complete) with the columns and number format
defined once in :mod:`forcectl.results.result` (``CSV_LAYOUT``, ``CSV_FLOAT_FORMAT``).

* A run of at most :data:`KEEP_ROWS` samples is also kept whole in memory (a few MB): its
  :class:`~forcectl.results.result.Result` is the ordinary one and its metrics come from
  :func:`~forcectl.results.result.compute_metrics`, exactly as before.
* A longer run keeps only every s-th row (s = ⌈N / KEEP_ROWS⌉, a *preview* of at most KEEP_ROWS
  rows, used for the figures) and computes its metrics on the chunks as they stream
  (:class:`StreamingMetrics`: the same quantities as ``compute_metrics``, equal to rounding). Its
  result is a :class:`StreamedResult`, which reads ``timeseries.csv`` back only when its arrays are
  asked for.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from forcectl.util.atomic import temp_name
from forcectl.errors import OutputError
from forcectl.results.result import CSV_FLOAT_FORMAT, V_TOLERANCE, Result, compute_metrics

__all__ = ["KEEP_ROWS", "TimeSeriesWriter", "StreamedResult", "StreamingMetrics"]

#: runs up to this many samples are kept whole in memory; longer ones keep a preview of this size
KEEP_ROWS = 20_000


class StreamedResult(Result):
    """The result of a long streamed run: metadata and metrics in memory, the arrays on disk.

    ``t``, ``signals`` (and everything built on them: ``to_pandas()``, ``plot()``, ...) read
    ``timeseries.csv`` back in full on first use. :attr:`preview` is every s-th row
    (``meta['preview_stride']``), what the figures are drawn from.
    """

    def __init__(self, path: Path, meta: dict[str, Any], events: list[dict[str, Any]], metrics: dict[str, Any],
                 preview: Result) -> None:  # noqa: D107 - not a dataclass __init__ on purpose
        self.path = Path(path)
        self.meta, self.events, self.metrics = meta, events, metrics
        self.preview = preview
        self.timeseries_path = self.path
        self._full: Result | None = None

    def _load(self) -> Result:
        if self._full is None:
            self._full = Result.from_csv(self.path, meta=self.meta)
        return self._full

    @property
    def t(self) -> np.ndarray:  # type: ignore[override]
        return self._load().t

    @property
    def signals(self) -> dict[str, np.ndarray]:  # type: ignore[override]
        return self._load().signals

    def __repr__(self) -> str:
        return f"StreamedResult({self.path}, status={self.status!r}, samples={self.meta.get('samples')})"


class TimeSeriesWriter:
    """Append the loop's chunks to ``timeseries.csv`` (temporary name until :meth:`finish`).

    Parameters
    ----------
    path
        The final ``timeseries.csv``.
    planned_rows
        Samples the run will have if it runs to the end (sets the preview stride).
    v_tolerance
        ``metrics.v_tolerance`` of the scenario (for the streamed metrics).
    direct
        Append to ``path`` itself instead of a temporary name (``forcectl deploy``: a process killed
        mid-run leaves every chunk written so far in ``timeseries.csv``).
    """

    def __init__(self, path: str | Path, planned_rows: int, v_tolerance: float = V_TOLERANCE,
                 direct: bool = False) -> None:
        self.path = Path(path)
        self.tmp = self.path if direct else temp_name(self.path)
        self.stride = max(1, math.ceil(planned_rows / KEEP_ROWS))
        self.v_tolerance = v_tolerance
        self.rows = 0
        self._fh = None
        self._kept: list[tuple[np.ndarray, dict[str, np.ndarray]]] = []
        self._metrics: StreamingMetrics | None = None

    def append(self, t: np.ndarray, signals: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        """One chunk: ``t`` (rows,) and the signals (rows, k), in the loop's own arrays (copied here)."""
        chunk = Result(t=t, signals=signals)
        cols = chunk.columns()
        data = np.column_stack(list(cols.values()))
        try:
            if self._fh is None:
                self.tmp.parent.mkdir(parents=True, exist_ok=True)
                self._fh = open(self.tmp, "w")
                self._fh.write(",".join(cols) + "\n")
            np.savetxt(self._fh, data, delimiter=",", fmt=CSV_FLOAT_FORMAT)
            self._fh.flush()
        except OSError as exc:
            raise OutputError(f"cannot write {self.path}: {exc.strerror or exc}", path=self.path) from None
        if self.stride == 1:
            self._kept.append((t.copy(), {k: v.copy() for k, v in signals.items()}))
        else:
            if self._metrics is None:
                self._metrics = StreamingMetrics(meta, self.v_tolerance)
            self._metrics.update(t, signals)
            idx = np.flatnonzero((self.rows + np.arange(len(t))) % self.stride == 0)
            self._kept.append((t[idx].copy(), {k: v[idx].copy() for k, v in signals.items()}))
        self.rows += len(t)

    def _joined(self, widths: dict[str, tuple[int, ...]]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        if not self._kept:
            return np.zeros(0), {k: np.zeros((0, *w)) for k, w in widths.items()}
        t = np.concatenate([c[0] for c in self._kept])
        sig = {k: np.concatenate([c[1][k] for c in self._kept]) for k in self._kept[0][1]}
        return t, sig

    def finish(self, meta: dict[str, Any], events: list[dict[str, Any]],
               widths: dict[str, tuple[int, ...]]) -> Result:
        """Rename the file into place and return the run's result (see the module docstring)."""
        import os

        if self._fh is not None:
            self._fh.close()
            self._fh = None
        else:  # no row at all: a header-only file
            self.append(np.zeros(0), {k: np.zeros((0, *w)) for k, w in widths.items()}, meta)
            self._fh.close()
            self._fh = None
        try:
            if self.tmp != self.path:
                os.replace(self.tmp, self.path)
        except OSError as exc:
            raise OutputError(f"cannot write {self.path}: {exc.strerror or exc}", path=self.path) from None
        t, sig = self._joined(widths)
        self._kept = []
        if self.stride == 1:
            res = Result(t=t, signals=sig, meta=meta, events=events)
            res.timeseries_path = self.path  # type: ignore[attr-defined]  (save() does not write it again)
            return res
        meta["samples"] = self.rows
        meta["preview_stride"] = self.stride
        preview = Result(t=t, signals=sig, meta=meta, events=events)
        metrics = self._metrics.result(meta.get("status", "ok")) if self._metrics is not None else {}
        return StreamedResult(self.path, meta, events, metrics, preview)

    def abort(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


class StreamingMetrics:
    """:func:`~forcectl.results.result.compute_metrics` over chunks: sums, maxima and carried last rows.

    Every quantity is the one ``compute_metrics`` reports, accumulated chunk by chunk (RMS from the
    running sum of squares, totals of variation carrying the previous row across chunk borders);
    ``tests/test_stream.py`` checks the two against each other on the same run.
    """

    def __init__(self, meta: dict[str, Any], v_tolerance: float = V_TOLERANCE) -> None:
        self.t_from = meta.get("metrics_from")
        self.t_force = meta.get("plot_window", (None,))[0]
        self.v_tol = float(v_tolerance)
        self.first_t: float | None = None
        self.n_sel = 0
        self.acc: dict[str, Any] = {}
        self.prev_tau: np.ndarray | None = None
        self.t_sel_first: float | None = None
        self.t_sel_last: float | None = None
        self.V_first: float | None = None
        self.V_prev: float | None = None
        self.V_pre_prev: float | None = None
        self.V_ok = True
        self.qdot_ok = True

    def _add(self, key: str, sumsq: Any = None, count: int = 0, absmax: Any = None) -> None:
        a = self.acc.setdefault(key, {"s": 0.0, "n": 0, "m": -np.inf})
        if sumsq is not None:
            a["s"] = a["s"] + sumsq
            a["n"] += count
        if absmax is not None:
            a["m"] = np.maximum(a["m"], absmax)

    def update(self, t: np.ndarray, s: dict[str, np.ndarray]) -> None:
        if not len(t):
            return
        if self.first_t is None:
            self.first_t = float(t[0])
            if self.t_from is None:
                self.t_from = self.first_t
            if self.t_force is None:
                self.t_force = self.first_t
            V0 = float(s["V"][0])
            self.V_first = V0
        sel = t >= self.t_from - 1e-12
        # the transient part of V (before t_from): its increase count
        V = s["V"]
        pre = V[(~sel) & np.isfinite(V)]
        if len(pre):
            seq = pre if self.V_pre_prev is None else np.concatenate([[self.V_pre_prev], pre])
            if len(seq) > 1:
                d = np.diff(seq)
                self._count("V_pre", int((d > self.v_tol * np.maximum(seq[:-1], 1e-12) + 1e-15).sum()), len(d))
            self.V_pre_prev = float(pre[-1])
        phi_rows = (t >= self.t_force - 1e-12)
        lam = s["lambda"]
        if lam.shape[1]:
            phi = s["phi"][phi_rows & np.isfinite(s["phi"][:, 0])]
            if phi.size:
                self._add("phi", absmax=np.max(np.abs(phi)))
        if not sel.any():
            return
        k = int(sel.sum())
        self.n_sel += k
        if self.t_sel_first is None:
            self.t_sel_first = float(t[sel][0])
        self.t_sel_last = float(t[sel][-1])
        qt = s["q"][sel] - s["qd"][sel]
        z = s["q"][sel] - s["qhat"][sel]
        xt = s["x"][sel] - s["xd"][sel]
        self._add("qt", np.square(qt).sum(), qt.size, np.max(np.abs(qt)))
        self._add("qt_j", np.square(qt).sum(axis=0), k)
        self._add("z", np.square(z).sum(), z.size, np.max(np.abs(z)))
        self._add("z_j", np.square(z).sum(axis=0), k)
        nx = np.linalg.norm(xt, axis=1)
        self._add("cart", np.square(nx).sum(), k, np.max(nx))
        self._add("xyz", np.square(xt).sum(axis=0), k)
        qe = s["qdot"][sel] - s["qdot_o"][sel]
        if np.all(np.isfinite(qe)):
            self._add("qdot", np.square(qe).sum(), qe.size)
        else:
            self.qdot_ok = False
        if lam.shape[1]:
            dl = lam[sel] - s["lambda_d"][sel]
            self._add("dl", np.square(dl).sum(), dl.size, np.max(np.abs(dl)))
        tau = s["tau"][sel]
        self._add("tau", absmax=np.max(np.abs(tau)))
        seq = tau if self.prev_tau is None else np.vstack([self.prev_tau[None, :], tau])
        if len(seq) > 1:
            self._add("tv", np.abs(np.diff(seq, axis=0)).sum(), 0)
        self.prev_tau = tau[-1].copy()
        Vs = V[sel]
        if not np.all(np.isfinite(Vs)):
            self.V_ok = False
        elif self.V_ok:
            seq = Vs if self.V_prev is None else np.concatenate([[self.V_prev], Vs])
            if len(seq) > 1:
                dV = np.diff(seq)
                base = seq[:-1]
                self._count("V_inc", int((dV > self.v_tol * np.maximum(base, 1e-12) + 1e-15).sum()), len(dV))
                a = self.acc.setdefault("dVmax", {"m": -np.inf, "r": -np.inf})
                a["m"] = max(a["m"], float(dV.max()))
                a["r"] = max(a["r"], float(np.max(dV / np.maximum(base, 1e-300))))
            self._add("Vmax", absmax=np.max(Vs))
            self.V_prev = float(Vs[-1])
        self.n_V = getattr(self, "n_V", 0) + len(Vs)

    def _count(self, key: str, hits: int, total: int) -> None:
        a = self.acc.setdefault(key, {"hits": 0, "total": 0})
        a["hits"] += hits
        a["total"] += total

    def result(self, status: str) -> dict[str, Any]:
        """The metrics dict, keys as :func:`~forcectl.results.result.compute_metrics`."""
        out: dict[str, Any] = {"t_from": float(self.t_from) if self.t_from is not None else 0.0,
                               "samples": int(self.n_sel)}
        a = self.acc
        if self.n_sel == 0:
            out["note"] = "no samples after the transient"
            out["status"] = status
            return out

        def rms(key: str) -> Any:
            v = a[key]
            return np.sqrt(np.asarray(v["s"]) / v["n"])

        out["rms_q_tilde"] = float(rms("qt"))
        out["max_q_tilde"] = float(a["qt"]["m"])
        out["rms_q_tilde_per_joint"] = [float(x) for x in rms("qt_j")]
        out["rms_z"] = float(rms("z"))
        out["max_z"] = float(a["z"]["m"])
        out["rms_z_per_joint"] = [float(x) for x in rms("z_j")]
        out["rms_cartesian_error"] = float(rms("cart"))
        out["max_cartesian_error"] = float(a["cart"]["m"])
        out["rms_cartesian_error_xyz"] = [float(x) for x in rms("xyz")]
        if self.qdot_ok and "qdot" in a:
            out["rms_velocity_error"] = float(rms("qdot"))
        if "dl" in a:
            out["rms_delta_lambda"] = float(rms("dl"))
            out["max_delta_lambda"] = float(a["dl"]["m"])
            out["max_abs_phi"] = float(a["phi"]["m"]) if "phi" in a else float("nan")
        out["peak_torque"] = float(a["tau"]["m"])
        span = (self.t_sel_last or 0.0) - (self.t_sel_first or 0.0)
        if self.n_sel > 1 and span > 0:
            out["torque_variation_per_s"] = float(a.get("tv", {"s": 0.0})["s"] / span)
        if self.V_ok and self.n_sel > 1 and "V_inc" in a:
            out["V_increase_tolerance"] = f"dV > {self.v_tol:g}*max(V,1e-12) + 1e-15"
            out["V_increase_fraction"] = a["V_inc"]["hits"] / a["V_inc"]["total"]
            out["V_max_increase"] = a["dVmax"]["m"]
            out["V_max_relative_increase"] = a["dVmax"]["r"]
            out["V_final"] = float(self.V_prev)
            if self.V_first is not None and np.isfinite(self.V_first) and self.V_first > 0:
                out["V_decay"] = float(a["Vmax"]["m"] / self.V_first)
            if "V_pre" in a and a["V_pre"]["total"] > 0:
                out["V_transient_increase_fraction"] = a["V_pre"]["hits"] / a["V_pre"]["total"]
        out["status"] = status
        return out


def metrics_of(result: Result, v_tolerance: float = V_TOLERANCE) -> dict[str, Any]:
    """The metrics of a finished run: the streamed ones of a :class:`StreamedResult` (its
    ``status`` refreshed), else :func:`~forcectl.results.result.compute_metrics`."""
    if isinstance(result, StreamedResult):
        m = dict(result.metrics)
        if m.get("samples", 0) == 0 and result.meta.get("samples", 0):  # stopped before the metrics window
            m = compute_metrics(result, v_tolerance=v_tolerance)  # reads the (short) file back
        m["status"] = result.status
        return m
    return compute_metrics(result, v_tolerance=v_tolerance)
