"""Model error: the controller's and the plant's robot models made to differ on purpose.

The paper blames its large position errors on a model "not very accurate". In forcectl model
error is nothing but a plant/controller mismatch (docs/method.md §2): :func:`forcectl.sim.experiment.build`
builds the two :class:`~forcectl.model.robot.RobotModel` instances separately and each may be passed
through :func:`apply_model_error`, which returns a modified copy:

    m_i      ← s_m,i · p_m,i · m_i            link masses
    I_c,i    ← s_I,i · p_I,i · I_c,i           rotational inertia about the centre of mass (3×3)
    c_i      ← s_c,i · p_c,i · c_i             centre of mass (the lever in the joint frame)
    J_m,j    ← s_a,j · p_a,j · J_m,j           armature (reflected motor inertia)
    D_j      ← s_D,j · p_D,j · D_j             viscous friction
    F_c,j    ← s_F,j · p_F,j · F_c,j           Coulomb friction

with deterministic scales s (one number, or one per link/joint) and optional random factors
p = 1 + r·u, u ~ U(−1, 1) drawn from a seed (r the relative half-width, 0 ≤ r < 1). Scaling the
whole 3×3 inertia by one positive factor keeps it physically consistent (positive definite,
triangle inequalities); so does scaling the lever. The draws are taken in a fixed order (all six
quantities, n values each, whatever r is), so changing one spread does not change the others.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from forcectl.errors import ModelError
from forcectl.model.robot import RobotModel

__all__ = ["QUANTITIES", "apply_model_error", "model_error_factors"]

#: the six scaled quantities, in the order of the random draws
QUANTITIES = ("mass", "inertia", "com", "armature", "damping", "coulomb")
_STRICT = {"mass", "inertia"}  # must stay > 0


def _factor(v: Any, n: int, what: str, strict: bool) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size == 1:
        a = np.full(n, float(a[0]))
    if a.size != n:
        raise ModelError(f"{what}: {a.size} factors given, the robot has {n} links/joints")
    bad = ~np.isfinite(a) | ((a <= 0) if strict else (a < 0))
    if bad.any():
        raise ModelError(f"{what}: factors must be {'> 0' if strict else '≥ 0'} (got {a.tolist()})")
    return a


def model_error_factors(spec: Any, n: int) -> dict[str, np.ndarray]:
    """The total factor s·p per quantity (n values each) of a ``ModelScaleSpec``-like ``spec``.

    Raises
    ------
    ModelError
        Naming the quantity (``mass: 2 factors given, ...``).
    """
    out = {q: _factor(getattr(spec, q), n, q, q in _STRICT) for q in QUANTITIES}
    pert = getattr(spec, "perturb", None)
    if pert is not None:
        rng = np.random.default_rng(int(pert.seed))
        for q in QUANTITIES:
            u = rng.uniform(-1.0, 1.0, size=n)
            r = float(getattr(pert, q))
            if not (0.0 <= r < 1.0):
                raise ModelError(f"perturb.{q}: relative spread {r} must be in [0, 1)")
            out[q] = out[q] * (1.0 + r * u)
    return out


def apply_model_error(robot: RobotModel, spec: Any, label: str = "") -> tuple[RobotModel, dict[str, list[float]]]:
    """A copy of ``robot`` with the scales (and random perturbations) of ``spec`` applied.

    Parameters
    ----------
    robot
        The nominal model (not modified).
    spec
        An object with attributes ``mass, inertia, com, armature, damping, coulomb`` (a number or
        one per link/joint) and ``perturb`` (None or ``seed`` plus the same six relative spreads):
        the scenario's ``model_error.plant`` or ``model_error.controller``.
    label
        Appended to the model's name (e.g. ``"plant"``).

    Returns
    -------
    (RobotModel, dict)
        The modified copy and the factors applied (quantity → n values), for the run's metadata.

    Raises
    ------
    ModelError
        For a factor of the wrong size or sign.
    """
    n = robot.n
    f = model_error_factors(spec, n)
    new = robot.copy()
    m = new.model
    for i in range(1, m.njoints):
        Y = m.inertias[i]
        k = i - 1
        m.inertias[i] = pin.Inertia(float(Y.mass) * f["mass"][k], np.asarray(Y.lever) * f["com"][k],
                                    np.asarray(Y.inertia) * f["inertia"][k])
    m.armature[:] = np.asarray(m.armature, dtype=float) * f["armature"]
    new.damping = new.damping * f["damping"]
    new.D = np.diag(new.damping)
    new.coulomb_friction = new.coulomb_friction * f["coulomb"]
    new.data = m.createData()
    if any(not np.allclose(v, 1.0) for v in f.values()) and label:
        new.name = f"{robot.name} [{label} model error]"
    return new, {q: v.tolist() for q, v in f.items()}
