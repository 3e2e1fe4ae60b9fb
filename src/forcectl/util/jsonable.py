"""Plain JSON values from NumPy scalars and arrays (non-finite floats become ``null``)."""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

__all__ = ["jsonable"]


def jsonable(o: Any, array: Callable[[np.ndarray], Any] | None = None) -> Any:
    """``o`` with dict keys as strings, arrays as lists, NumPy scalars as Python ones and NaN/inf as ``None``.

    ``array``, if given, encodes every float array instead (e.g. the report's base64 float32 blocks).
    """
    if isinstance(o, dict):
        return {str(k): jsonable(v, array) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v, array) for v in o]
    if isinstance(o, np.ndarray):
        if array is not None and o.dtype.kind == "f":
            return array(o)
        return jsonable(o.tolist(), array)
    if isinstance(o, (np.floating, float)):
        f = float(o)
        return f if np.isfinite(f) else None
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    return o
