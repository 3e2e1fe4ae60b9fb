"""Atomic output files: every file is written under a temporary name and renamed into place.

A reader (or an interrupted writer) therefore sees either the previous file or the complete new
one, never half of one. A failure to write is an :class:`~forcectl.errors.OutputError` naming the
file (exit status 3 on the command line), never a traceback.
"""
from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from forcectl.errors import OutputError

__all__ = ["atomic_path", "write_text", "savefig", "temp_name", "TEMP_MARK"]

#: every temporary name contains this (a stale one, e.g. after a SIGKILL, is removed with its folder)
TEMP_MARK = ".tmp-"


def temp_name(path: Path) -> Path:
    """``dir/.name.tmp-<pid>.ext``: hidden, unique per process, same folder (so rename is atomic),
    same extension (so e.g. Matplotlib still infers the format)."""
    return path.with_name(f".{path.stem}{TEMP_MARK}{os.getpid()}{path.suffix}")


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path to write; on success rename it to ``path``, on any failure remove it."""
    path = Path(path)
    tmp = temp_name(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:
        _remove(tmp)
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}", path=path) from None
    except BaseException:
        _remove(tmp)
        raise


def _remove(p: Path) -> None:
    try:
        p.unlink()
    except OSError:
        pass


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def savefig(fig: Any, path: str | Path, **kwargs: Any) -> Path:
    """``fig.savefig(path, **kwargs)`` atomically."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, **kwargs)
    return Path(path)
