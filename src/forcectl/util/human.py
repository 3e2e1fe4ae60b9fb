"""Numbers said for a person (the estimates printed before long runs and studies)."""
from __future__ import annotations

__all__ = ["duration_text"]


def duration_text(s: float) -> str:
    """A duration for a person: seconds below 2 min, minutes below 2 h, else hours."""
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"
