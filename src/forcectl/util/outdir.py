"""Output folders that never surprise: checked before any simulation, locked, never mixed.

:func:`prepare` is called for a run folder before anything is simulated. It

1. checks that the folder can be used: not a file, creatable, writable (a probe file is written);
2. locks it (``flock`` on the folder itself, held until the process ends or :func:`release`), so
   a second forcectl process writing the same folder fails at once with a clear error;
3. empties it when it holds the output of an earlier run, so old and new files never mix:

   * a **default** location (``runs/<name>``, chosen by forcectl) is replaced as a whole when it
     holds a forcectl run (marker file :data:`MARKER`) or only files forcectl writes;
   * an **explicit** ``--out`` is replaced when it holds the output of the *same command* (the
     marker's key), or only an attempt of the same kind of command that did not finish (refused
     after the folder was prepared, interrupted, killed: the marker still says ``running``, see
     :func:`finish`); any other content (other files, another run) needs ``overwrite=True``
     (``--overwrite``), which then removes the old files first;
   * with ``resume=True`` (``forcectl sweep``) a folder holding the same command's output is kept as it
     is (its finished runs are the resume state), and an unfinished attempt of another one is not
     reused (its finished runs are results).

Every failure is an :class:`~forcectl.errors.OutputError` (exit status 3).
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import os
import re
import shutil
from pathlib import Path
from typing import Iterable

from forcectl.util.atomic import TEMP_MARK, write_text
from forcectl.errors import OutputError

__all__ = ["MARKER", "prepare", "release", "finish", "command_key", "default_folder", "held"]

#: written into every run folder: which command wrote it (lets the same command replace it)
MARKER = ".forcectl-run.json"

#: file names forcectl writes into a run folder (a folder holding only these is forcectl's)
_OURS = re.compile(r"^(timeseries\.csv|metrics\.json|scenario\.yaml|[\w.-]+\.png|compare\.csv|gains_map[\w.-]*"
                   r"|\.forcectl-run\.json|\..*" + re.escape(TEMP_MARK) + r".*)$")

_held: dict[Path, int] = {}  # resolved folder -> fd holding its lock


def held(path: str | Path) -> bool:
    """True when this process holds the lock of ``path``."""
    return Path(path).resolve() in _held


def command_key(*parts: object) -> str:
    """A short stable key of a command (kind, scenario spec, options) for the marker."""
    h = hashlib.sha256("\x1f".join(str(p) for p in parts).encode())
    return h.hexdigest()[:16]


def default_folder(root: str | Path, name: str, overrides: Iterable[str] = ()) -> Path:
    """``root/name`` for a plain scenario, ``root/name-set-<hash>`` when ``--set`` overrides apply
    (so a variant never replaces the plain scenario's results, and two variants not each other's)."""
    ov = [str(o) for o in overrides]
    if not ov:
        return Path(root) / name
    return Path(root) / f"{name}-set-{command_key(*ov)[:8]}"


def _is_ours(folder: Path, depth: int = 0) -> bool:
    for e in folder.iterdir():
        if e.is_dir() and not e.is_symlink():
            if depth > 1 or not ((e / MARKER).is_file() or _is_ours(e, depth + 1)):
                return False
        elif not _OURS.match(e.name):
            return False
    return True


def _marker(folder: Path) -> dict:
    try:
        doc = json.loads((folder / MARKER).read_text())
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def finish(path: str | Path | None = None) -> None:
    """Record in the marker of ``path`` (every folder this process holds when None) that its command
    finished (``state: done``): from then on only the same command, or ``--overwrite``, replaces it.
    A folder whose marker still says ``running`` when its lock is free holds an attempt that was
    refused, interrupted or killed; :func:`prepare` lets the same kind of command reuse it."""
    for folder in (list(_held) if path is None else [Path(path).resolve()]):
        doc = _marker(folder)
        if doc.get("state") == "running":
            try:
                write_text(folder / MARKER, json.dumps({**doc, "state": "done"}) + "\n")
            except OSError:  # pragma: no cover - the folder went away: nothing to protect
                pass


def _clear(folder: Path) -> None:
    for e in list(folder.iterdir()):
        try:
            if e.is_dir() and not e.is_symlink():
                shutil.rmtree(e)
            else:
                e.unlink()
        except OSError as exc:
            raise OutputError(f"cannot remove the old {e} from the output folder: {exc.strerror or exc}",
                              path=e) from None


def prepare(path: str | Path, *, key: str, command: str = "run", explicit: bool = True,
            overwrite: bool = False, resume: bool = False) -> Path:
    """Check, lock and (when it holds an earlier run) empty the output folder ``path``.

    Parameters
    ----------
    path
        The folder.
    key
        :func:`command_key` of the command; an explicit folder holding a run with the same key
        (the same command run again) is replaced without ``overwrite``.
    command
        Written into the marker, for people reading it.
    explicit
        ``True`` for a folder the user named (``--out``), ``False`` for a default location.
    overwrite
        Remove whatever the folder holds.
    resume
        Keep the contents of a folder holding the same command's output (``key``) instead of
        emptying it, and never reuse another command's unfinished attempt (``forcectl sweep``).

    Returns
    -------
    Path
        The folder (created, locked, empty but for the marker).

    Raises
    ------
    OutputError
        The folder is a file, cannot be created or written, is locked by another process, or
        holds other files and ``overwrite`` is not given.
    """
    folder = Path(path)
    if folder.resolve() in _held:
        return folder
    for parent in [folder, *folder.parents]:
        if parent.exists() and not parent.is_dir():
            raise OutputError(f"output folder {folder}: {parent} is a file, not a folder", path=folder)
        if parent.exists():
            break
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create the output folder {folder}: {exc.strerror or exc}", path=folder) from None
    probe = folder / f".probe{TEMP_MARK}{os.getpid()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise OutputError(f"the output folder {folder} is not writable: {exc.strerror or exc}", path=folder) from None
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise OutputError(f"the output folder {folder} is in use by another forcectl process; wait for it or "
                          f"choose another --out", path=folder) from None
    _held[folder.resolve()] = fd
    try:
        if any(folder.iterdir()):
            old = _marker(folder)
            same = old.get("key") is not None and str(old.get("key")) == key
            # the lock was free, so a marker still saying "running" is an attempt that did not finish
            unfinished = not resume and old.get("state") == "running" and old.get("command") == command
            if not (overwrite or same or unfinished or (not explicit and _is_ours(folder))):
                what = "another forcectl run" if (folder / MARKER).is_file() else "other files"
                if old.get("command") == command and resume:
                    what += f" (an earlier {command} with other input: a changed study or other --set)"
                elif old.get("command"):
                    what += f" (written by {old['command']})"
                raise OutputError(f"the output folder {folder} holds {what}; pass --overwrite to replace its "
                                  f"contents, or choose another --out", path=folder)
            if same and resume and not overwrite:
                write_text(folder / MARKER, json.dumps({**old, "state": "running"}) + "\n")
                return folder
            _clear(folder)
        write_text(folder / MARKER, json.dumps({"command": command, "key": key, "state": "running"}) + "\n")
    except BaseException:
        release(folder)
        raise
    return folder


def forget_locks() -> None:
    """In a forked child: close the inherited descriptors of the parent's folder locks without unlocking.

    ``flock`` belongs to the open file, which parent and child share after a fork: ``LOCK_UN`` here would
    unlock the parent's folder, while closing the child's copy leaves the parent's lock as it is and frees
    the folder as soon as the parent ends (see :mod:`forcectl.util.forked`).
    """
    for fd in _held.values():
        try:
            os.close(fd)
        except OSError:
            pass
    _held.clear()


def release(path: str | Path | None = None) -> None:
    """Release the lock of ``path`` (every lock this process holds when None)."""
    keys = list(_held) if path is None else [Path(path).resolve()]
    for k in keys:
        fd = _held.pop(k, None)
        if fd is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_UN)
            finally:
                os.close(fd)
