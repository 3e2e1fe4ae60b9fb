"""Progress bars through tqdm: a widget in a Jupyter notebook, a line on a terminal, nothing otherwise.

:func:`bar` is what :class:`forcectl.sim.loop.Progress` (one run) and
:class:`forcectl.studies.engine.Progress` (many runs) draw with.
"""
from __future__ import annotations

import sys
from typing import Any

__all__ = ["in_notebook", "is_terminal", "bar"]


def in_notebook() -> bool:
    """Running in a Jupyter kernel (IPython's ``ZMQInteractiveShell``)."""
    ipython = sys.modules.get("IPython")
    if ipython is None:
        return False
    try:
        shell = ipython.get_ipython()
    except Exception:  # noqa: BLE001 - any IPython oddity: not a notebook
        return False
    return shell is not None and type(shell).__name__ == "ZMQInteractiveShell"


def is_terminal(stream: Any) -> bool:
    return bool(hasattr(stream, "isatty") and stream.isatty())


def bar(total: float | None, desc: str, *, unit: str = "it", stream: Any = None, delay: float = 0.0,
        **kwargs: Any):
    """A tqdm bar on ``stream`` (default stderr), or ``None`` when it would not be seen.

    In a notebook: ``tqdm.auto`` (a widget where ipywidgets is installed, else text in the cell
    output); on a terminal: a line rewritten in place; anywhere else (a log file, a pipe) ``None``.
    ``delay``: seconds before the bar appears (a short run shows none). The bar leaves no line behind.
    """
    stream = sys.stderr if stream is None else stream
    if in_notebook():
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # tqdm's note that ipywidgets is missing: text is fine
            from tqdm.auto import tqdm
        return tqdm(total=total, desc=desc, unit=unit, delay=delay, leave=False, **kwargs)
    if not is_terminal(stream):
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=stream, delay=delay, leave=False, dynamic_ncols=True,
                **kwargs)
