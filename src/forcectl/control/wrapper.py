"""A controller that wraps another one and reads the wrapped controller's state through.

The extensions beyond the paper (:mod:`forcectl.control.adaptive`,
:mod:`forcectl.control.force_estimation`) run the paper's controller unchanged inside them. The
loop, the results and the analysis read the wrapped controller's quantities (``q_hat``, ``z``,
``qdot_o``, ``delta_F``, ``state``, ``switch``, ``lyapunov``, ...) as if they were the wrapper's;
this base class is that pass-through, written once.
"""
from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["ControllerWrapper"]


class ControllerWrapper:
    """Base of a controller that owns ``inner`` and forwards every attribute it lacks to it.

    Parameters
    ----------
    inner
        The wrapped controller (the paper's, or another wrapper).

    Notes
    -----
    Subclasses list in ``_own`` the attributes they set themselves: those are never looked up on
    ``inner`` (before ``__init__`` has set them, e.g. while copying, they raise AttributeError
    instead of recursing or silently reading the inner controller's attribute of the same name).
    """

    _own: tuple[str, ...] = ()

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.T = inner.T

    def __getattr__(self, item: str) -> Any:
        # only called for attributes not found on the wrapper itself
        if item == "inner" or item in type(self)._own or item.startswith("__"):
            raise AttributeError(item)
        return getattr(self.inner, item)

    def signals(self) -> dict[str, np.ndarray]:
        """The wrapped controller's signals (subclasses add or replace their own)."""
        return dict(self.inner.signals())

    def velocity_estimate(self) -> np.ndarray:
        """The wrapped controller's velocity estimate (q̇_o for the paper's controller)."""
        return self.inner.velocity_estimate()
