"""The workpiece of a scenario: its surface ψ, the path x_d(t) on it and the force λ_d(t) against it.

:func:`build_workpiece` turns the ``surface`` and ``reference`` sections into objects and refuses,
with a :class:`~forcectl.errors.ScenarioError` naming the key, what cannot run honestly:

- a surface that cannot be built (a custom class that does not import, whose derivatives disagree
  with finite differences of its own ψ and ∇ψ at the start of the path);
- a path that leaves the surface anywhere: ψ(x_d(t)) is evaluated at every control sample of the
  run and the worst |ψᵢ| must not exceed ``reference.path_tolerance`` (the message names the time,
  the point and the value);
- a force reference with a wrong number of values for the m constraints (a scalar broadcasts).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from forcectl.errors import ForcectlError, ModelError, ScenarioError
from forcectl.task.reference import CartesianPath, ForceProfile, PathSurfaceCheck, check_path_on_surface, make_force, make_path
from forcectl.task.surfaces import CustomSurface, Surface, make_surface

__all__ = ["Workpiece", "build_workpiece", "verify_path", "verify_path_chunks", "force_length_problem", "surface_rows"]


@dataclass
class Workpiece:
    """The surface, the path on it, the force profile, and how well the path lies on the surface."""

    surface: Surface
    path: CartesianPath
    force: ForceProfile
    check: PathSurfaceCheck | None = None


def surface_rows(surface_spec: dict[str, Any]) -> int | None:
    """m of a surface entry, when it is known without building it (None for a custom class)."""
    kind = surface_spec.get("type", "plane")
    if kind == "planes":
        return len(surface_spec.get("normals") or [])
    if kind in ("plane", "sphere", "cylinder"):
        return 1
    return None


def force_length_problem(force_spec: dict[str, Any], m: int) -> tuple[str, str] | None:
    """(key, message) when a per-constraint entry of ``reference.force`` has neither 1 nor m values."""
    keys = ("value",) if force_spec.get("type") == "constant" else ("mean", "amplitude", "period")
    for k in keys:
        v = force_spec.get(k)
        if isinstance(v, (list, tuple)) and len(v) not in (1, m):
            return k, (f"{len(v)} values given for m = {m} constraint{'s' if m != 1 else ''} "
                       f"(give one number for all, or {m})")
    return None


def build_workpiece(sc: Any, times: np.ndarray, base_dir: str | Path | None = None, *,
                    check: bool = True) -> Workpiece:
    """Surface, path and force of scenario ``sc``, the path checked at the sample instants ``times``.

    Parameters
    ----------
    sc
        The :class:`~forcectl.scenario.Scenario`.
    times
        The controller's sample instants (the path is checked at each).
    base_dir
        Folder against which a custom surface's relative ``file.py:Class`` is resolved.
    check
        Check the path now (False: the caller calls :func:`verify_path`, e.g. with the positions
        the joint reference has already sampled).

    Raises
    ------
    ScenarioError
        Naming ``surface``/``surface.class``, ``reference.path`` or ``reference.force.<key>``.
    """
    ref = sc.reference
    try:
        surface = make_surface(sc.surface.model_dump(), base_dir=base_dir)
    except ModelError as exc:
        key = "surface.class" if getattr(sc.surface, "type", "") == "custom" else "surface"
        raise ScenarioError([(key, str(exc))]) from None
    fspec = ref.force.model_dump()
    bad = force_length_problem(fspec, surface.m)
    if bad is not None:
        raise ScenarioError([(f"reference.force.{bad[0]}", bad[1])])
    try:
        force = make_force(fspec, ref.t_i, m=surface.m)
    except ModelError as exc:
        raise ScenarioError([("reference.force", str(exc))]) from None
    try:
        path = make_path(ref.path.model_dump(), ref.t_i, ref.t_f, surface=surface)
    except ModelError as exc:
        raise ScenarioError([("reference.path", str(exc))]) from None
    if isinstance(surface, CustomSurface):
        x0 = path.sample(float(times[0]))[0]
        try:
            surface.check(x0)
        except ModelError as exc:
            raise ScenarioError([("surface.class", str(exc))]) from None
        except Exception as exc:  # the user's code failed
            raise ScenarioError([("surface.class", f"{surface.target!r} failed at x = {x0.tolist()}: "
                                                   f"{type(exc).__name__}: {exc}")]) from None
    work = Workpiece(surface=surface, path=path, force=force, check=None)
    if check:
        verify_path(work, sc, times)
    return work


def verify_path(work: Workpiece, sc: Any, times: np.ndarray, positions: np.ndarray | None = None) -> PathSurfaceCheck:
    """Check the path against the surface at ``times`` (``positions``: x_d there, if already sampled).

    Stores the result in ``work.check`` and raises a :class:`~forcectl.errors.ScenarioError` naming
    ``reference.path``, the time, the point and the value when max |ψᵢ(x_d(t))| exceeds
    ``reference.path_tolerance``.
    """
    return verify_path_chunks(work, sc, [(times, positions)])


def verify_path_chunks(work: Workpiece, sc: Any,
                       chunks: Iterable[tuple[np.ndarray, np.ndarray | None]]) -> PathSurfaceCheck:
    """:func:`verify_path` over the sample times given piece by piece (``(times, positions)`` pairs, in
    time order): the same check and message as over all of them at once, in memory of one piece."""
    tol = sc.reference.path_tolerance
    check = None
    samples = 0
    try:
        for times, positions in chunks:
            part = check_path_on_surface(work.path, work.surface, times, positions)
            samples += part.samples
            if check is None or not part.max_abs_phi <= check.max_abs_phi:  # the first worst one is named
                check = part
            if not np.isfinite(part.max_abs_phi):  # the first non-finite value is named
                break
    except ForcectlError:
        raise
    except Exception as exc:  # a custom surface failing somewhere along the path
        raise ScenarioError([("reference.path", f"cannot evaluate the surface along the path: "
                                                f"{type(exc).__name__}: {exc}")]) from None
    if check is None:
        raise ScenarioError([("reference.path", "no sample times to check the path at")])
    if np.isfinite(check.max_abs_phi):
        check = replace(check, samples=samples)
    work.check = check
    if not check.max_abs_phi <= tol:
        raise ScenarioError([("reference.path", check.message(tol))])
    return check
