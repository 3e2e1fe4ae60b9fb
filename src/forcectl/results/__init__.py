"""What a run leaves: the :class:`Result` response object, its metrics, its CSV time series and figures.

:mod:`forcectl.results.result` holds :class:`Result` and :func:`compute_metrics`;
:mod:`forcectl.results.stream` writes the time series while a run is computed;
:mod:`forcectl.results.figures` draws a result (Matplotlib, Agg). This package reads and writes
results; it runs nothing.
"""
from __future__ import annotations

from forcectl.results.result import (CSV_FLOAT_FORMAT, CSV_LAYOUT, PER_CONSTRAINT, SCALAR_SIGNALS, V_TOLERANCE, Result,
                                     compute_metrics)

__all__ = ["Result", "compute_metrics", "CSV_LAYOUT", "CSV_FLOAT_FORMAT", "SCALAR_SIGNALS", "PER_CONSTRAINT",
           "V_TOLERANCE"]
