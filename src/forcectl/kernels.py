"""A compiled (Numba) path for the two hot loops: the rigid plant's RK4 step and the m = 1 update
of the paper's controller. Same equations as the Pinocchio path beside them, to round-off.

Why: a 7 ms sample of the A465 reference costs 28 constrained-dynamics evaluations (7 RK4 steps of
1 ms, 4 stages each) and one controller update. Each Pinocchio call is 1–4 µs of compiled work, but
from Python every one of them, and every small NumPy operation around them (~170 ``dot`` calls
per sample), costs its interpreter overhead; profiling (cProfile, per-call timings in
``benchmarks/speed.py``) puts ≈ 80 % of a sample in ``RigidContactPlant._accel``/``step`` and most of
that in overhead, not arithmetic. Here a whole ``step`` (all RK4 stages) and a whole controller
update are one call each into machine code.

What is compiled, for a serial chain of revolute joints (``RX``/``RY``/``RZ``/unaligned; every
other model keeps the Pinocchio path):

* Newton–Euler (RNEA) in the world frame, with the base acceleration −g for gravity and the
  reflected motor inertia (armature) on the joint accelerations — τ = H q̈ + C(q, q̇)q̇ + g;
  H column by column from RNEA with q̇ = 0, g = 0 (so H includes the armature, as Pinocchio's);
* the contact point x(q), its Jacobian J_x (LOCAL_WORLD_ALIGNED, linear rows) and J̇_x[w]
  (the time derivative of J_x along the joint velocity w, column j:
  (ω_j × z_j) × (x − o_j) + z_j × (ẋ − ȯ_j));
* the surface ψ, ∇ψ, ∇²ψ of a plane or a sphere (the m = 1 surfaces); the constrained dynamics
  as the rigid plant's KKT system, λ = −(γ_p + j·a₀)/(j H⁻¹ jᵀ), q̈ = a₀ + H⁻¹jᵀλ with
  a₀ = H⁻¹(τ − Dq̇ − τ_c − Cq̇ − g) (one Cholesky factorisation), and RK4 exactly as
  :meth:`forcectl.plants.rigid.RigidContactPlant.step`;
* the m = 1 branch of :meth:`forcectl.control.hybrid_observer.HybridObserverController.update`
  term by term ((9), (19), (22), (26)), and its free-motion (m = 0) branch (:func:`observer_step_m0`);
* the compliant plant's whole ``step`` (:func:`compliant_rk4`, the test bed's wall): the spring–damper
  contact law with regularised Coulomb friction on a plane or a sphere, the joint Coulomb friction
  F_c tanh(q̇/v_c), H q̈ = τ − Dq̇ − τ_c + J_xᵀF_s − (Cq̇ + g) by one Cholesky solve (Pinocchio's
  path: ABA), the RK4 stages of :meth:`forcectl.plants.compliant.CompliantContactPlant.step` and ψ at the
  start of every step for its contact events;
* whole samples of the loop (:func:`loop_samples`, used by :func:`forcectl.sim.loop.simulate` in blocks
  for the standard case and the test bed): the sensors' reading, the update, the actuators'
  saturation, the Lyapunov terms, the log row, the divergence screen and the plant's hold interval
  (rigid or compliant), the same operations in the same order as the Python objects they replace
  (the same numbers, bit for bit: ``tests/test_fast_loop.py``, ``tests/test_compiled_testbed.py``).

The compliant plant's kernel agrees with the Pinocchio path to round-off per step (1e-12 of q, 1e-9
of q̇ and λ: the wall's stiffness multiplies the round-off of x); over a whole test-bed run the stick-slip
of the joint friction and the sensors' quantisation amplify any round-off to differences as large as
those between two Pinocchio runs whose initial q differ by one unit in the last place (README, Performance).

The pure-Python path (Pinocchio) stays, and is what runs when Numba is not installed or
``FORCECTL_COMPILED=0``; ``tests/test_compiled.py`` checks both give the same numbers (1e-12 per
evaluation, 1e-9 relative over a closed-loop run). Numba compiles once per machine (``cache=True``,
a few seconds) and loads from its cache afterwards.
"""
from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

__all__ = ["available", "ChainParams", "chain_params", "surface_params", "workspace", "plant_params",
           "observer_params", "plant_rk4", "plant_accel", "observer_step_m1", "observer_step_m0", "compliant_params",
           "compliant_rk4", "chain_terms", "kinetic_energies",
           "refresh_inertias", "row_j_slot", "loop_samples", "sample_state_size"]

try:  # pragma: no cover - exercised by whichever environment runs the tests
    if os.environ.get("FORCECTL_COMPILED", "1").strip().lower() in ("0", "false", "no", "off"):
        raise ImportError("disabled by FORCECTL_COMPILED")
    import numba as _nb

    njit = _nb.njit(cache=True, fastmath=False, nogil=True)
    _AVAILABLE = True
except ImportError:  # the pure-Python path only
    _nb = None
    _AVAILABLE = False

    def njit(f):  # type: ignore[no-redef]
        return f


def available() -> bool:
    """True when the compiled path can be used (Numba installed, not disabled)."""
    return _AVAILABLE


# ----------------------------------------------------------------------------- model extraction
class ChainParams:
    """The arrays the kernels need of a :class:`~forcectl.model.robot.RobotModel` (a serial revolute chain)."""

    def __init__(self, R0, p0, axis, mass, com, Ic, armature, gravity, Rf, pf, fjoint) -> None:
        self.R0, self.p0, self.axis = R0, p0, axis
        self.mass, self.com, self.Ic = mass, com, Ic
        self.armature, self.gravity = armature, gravity
        self.Rf, self.pf, self.fjoint = Rf, pf, fjoint

    def args(self) -> tuple:
        return (self.R0, self.p0, self.axis, self.mass, self.com, self.Ic, self.armature, self.gravity,
                self.Rf, self.pf, self.fjoint)

    def packed(self) -> np.ndarray:
        """All of it in one flat float array, the layout of :func:`_clay` (one argument per kernel call)."""
        return np.concatenate([self.R0.ravel(), self.p0.ravel(), self.axis.ravel(), self.mass, self.com.ravel(),
                               self.Ic.ravel(), self.armature, self.gravity, self.pf, [float(self.fjoint)]])


_AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}


def chain_params(robot: Any) -> ChainParams | None:
    """The kernels' arrays of ``robot``, or None when it is not a serial chain of revolute joints."""
    if not _AVAILABLE:
        return None
    m = robot.model
    n = m.nv
    if m.nq != n or m.njoints != n + 1:
        return None
    R0 = np.zeros((n, 3, 3))
    p0 = np.zeros((n, 3))
    axis = np.zeros((n, 3))
    mass = np.zeros(n)
    com = np.zeros((n, 3))
    Ic = np.zeros((n, 3, 3))
    for i in range(1, n + 1):
        if m.parents[i] != i - 1:
            return None
        j = m.joints[i]
        name = j.shortname()
        if name in _AXES:
            ax = np.array(_AXES[name])
        elif name == "JointModelRevoluteUnaligned":
            ax = np.array(j.extract().axis, dtype=float).reshape(3)
        else:
            return None
        R0[i - 1] = m.jointPlacements[i].rotation
        p0[i - 1] = m.jointPlacements[i].translation
        axis[i - 1] = ax / np.linalg.norm(ax)
        Y = m.inertias[i]
        mass[i - 1] = Y.mass
        com[i - 1] = Y.lever
        Ic[i - 1] = Y.inertia
    f = m.frames[robot.frame_id]
    return ChainParams(R0, p0, axis, mass, com, Ic, np.array(m.armature, dtype=float).copy(),
                       np.array(m.gravity.linear, dtype=float).copy(), np.array(f.placement.rotation, dtype=float),
                       np.array(f.placement.translation, dtype=float), int(f.parentJoint) - 1)


def surface_params(surface: Any) -> np.ndarray | None:
    """[kind, ...] of a plane (kind 0: ∇ψ, ψ(0)) or a sphere (kind 1: c, ρ, sign); None otherwise."""
    from forcectl.task.surfaces import Plane, Sphere

    if isinstance(surface, Plane):
        g = np.asarray(surface.gradient(np.zeros(3)), dtype=float).reshape(3)
        return np.array([0.0, *g, float(np.asarray(surface.value(np.zeros(3))).reshape(-1)[0]), 0.0])
    if isinstance(surface, Sphere):
        return np.array([1.0, *surface.center, surface.radius, surface.sign])
    return None


# ----------------------------------------------------------------------------- kernels
# Written allocation-free, without BLAS calls and without array views: the robot, the gains and
# every intermediate live in three flat float arrays (the packed chain ``C``, the packed
# parameters ``P`` and a preallocated workspace ``W``) indexed by offsets, 3-vectors are scalars.
# For these sizes a heap allocation, a BLAS dispatch, a view (a new array struct and its
# reference count) or one more argument to unbox at the Python boundary costs more than the
# arithmetic around it: the first version (a tuple of 28 workspace arrays allocated per call,
# 3-vector views, 31 arguments) spent ≈ 8 µs per constrained-dynamics evaluation of the 3-joint
# A465, this one ≈ 1 µs.

#: n-vector slots of the workspace (see :func:`_lay`)
_NVEC = 24


@njit
def _clay(n):
    """Offsets in the packed chain: R0 (n×3×3), p0, axis (n×3), mass (n), com (n×3), Ic (n×3×3),
    armature (n), gravity (3), p_f (3, the contact point in its joint's frame), its joint index."""
    return 0, 9 * n, 12 * n, 15 * n, 16 * n, 19 * n, 28 * n, 29 * n, 29 * n + 3, 29 * n + 6


@njit
def _lay(n):
    """Offsets in the workspace: world rotations Rw (n×3×3), joint origins o, axes z, centres of
    mass c (n×3), world inertias Iw (n×3×3), the contact point x (3), RNEA forces f, moments nn
    (n×3), H, its Cholesky factor L (n×n), J_x, J̇_x (3×n), a 40-float scratch, then the n-vectors."""
    ox = 27 * n
    of = ox + 3
    onn = of + 3 * n
    oH = onn + 3 * n
    oL = oH + n * n
    oJ = oL + n * n
    odJ = oJ + 3 * n
    osc = odJ + 3 * n
    ov = osc + 40
    return 9 * n, 12 * n, 15 * n, 18 * n, ox, of, onn, oH, oL, oJ, odJ, osc, ov


def row_j_slot(n: int) -> int:
    """Where :func:`observer_step_m1` leaves J_φ (the row j, n floats) in its workspace."""
    return int(_lay(n)[12]) + 12 * n


def refresh_inertias(C: np.ndarray, robot: Any) -> None:
    """Re-read the mass, centre of mass, rotational inertia and armature of ``robot``'s bodies into
    the packed chain ``C`` (of :meth:`ChainParams.packed`), *in place*.

    For a model whose inertial parameters were rewritten after ``C`` was packed (the adaptive
    variant writes its estimate θ̂ into the controller's model at every sample); the kinematics
    (placements, axes, contact frame) are not re-read.
    """
    m = robot.model
    n = m.nv
    _, _, _, cm, ccom, cIc, carm, _, _, _ = _clay(n)
    for i in range(n):
        Y = m.inertias[i + 1]
        C[cm + i] = Y.mass
        C[ccom + 3 * i:ccom + 3 * i + 3] = Y.lever
        C[cIc + 9 * i:cIc + 9 * i + 9] = np.asarray(Y.inertia).reshape(9)
    C[carm:carm + n] = m.armature


def workspace(n: int) -> np.ndarray:
    """A workspace for the kernels of an n-joint chain (allocated once per plant or controller)."""
    return np.zeros(33 * n + 3 + 2 * n * n + 6 * n + 40 + _NVEC * n)


@njit
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit
def _kinematics(C, n, W, iq):
    """World rotations, joint origins o, axes z, centres of mass c, world inertias Iw, contact point
    x of the joint angles W[iq:iq+n] (Rodrigues per joint, parent to child)."""
    cR0, cp0, cax, _, ccom, cIc, _, _, cpf, cfj = _clay(n)
    oo, oz, oc, oIw, ox, _, _, _, _, _, _, osc, _ = _lay(n)
    Rj, Rq = osc, osc + 9
    for i in range(n):
        b = cR0 + 9 * i
        pb = 9 * (i - 1)  # the parent's rotation in W[0:9n] (identity for i = 0)
        for r in range(3):
            for k in range(3):
                if i == 0:
                    W[Rj + 3 * r + k] = C[b + 3 * r + k]
                else:
                    W[Rj + 3 * r + k] = (W[pb + 3 * r] * C[b + k] + W[pb + 3 * r + 1] * C[b + 3 + k]
                                         + W[pb + 3 * r + 2] * C[b + 6 + k])
        p = cp0 + 3 * i
        a = cax + 3 * i
        for r in range(3):
            if i == 0:
                W[oo + r] = C[p + r]
            else:
                W[oo + 3 * i + r] = (W[oo + 3 * (i - 1) + r] + W[pb + 3 * r] * C[p] + W[pb + 3 * r + 1] * C[p + 1]
                                     + W[pb + 3 * r + 2] * C[p + 2])
            W[oz + 3 * i + r] = W[Rj + 3 * r] * C[a] + W[Rj + 3 * r + 1] * C[a + 1] + W[Rj + 3 * r + 2] * C[a + 2]
        x, y, z = C[a], C[a + 1], C[a + 2]  # Rq: rotation about the unit axis by q_i (Rodrigues)
        c, s = math.cos(W[iq + i]), math.sin(W[iq + i])
        D = 1.0 - c
        W[Rq], W[Rq + 1], W[Rq + 2] = c + x * x * D, x * y * D - z * s, x * z * D + y * s
        W[Rq + 3], W[Rq + 4], W[Rq + 5] = y * x * D + z * s, c + y * y * D, y * z * D - x * s
        W[Rq + 6], W[Rq + 7], W[Rq + 8] = z * x * D - y * s, z * y * D + x * s, c + z * z * D
        w = 9 * i
        for r in range(3):
            for k in range(3):
                W[w + 3 * r + k] = (W[Rj + 3 * r] * W[Rq + k] + W[Rj + 3 * r + 1] * W[Rq + 3 + k]
                                    + W[Rj + 3 * r + 2] * W[Rq + 6 + k])
        m = ccom + 3 * i
        for r in range(3):
            W[oc + 3 * i + r] = W[w + 3 * r] * C[m] + W[w + 3 * r + 1] * C[m + 1] + W[w + 3 * r + 2] * C[m + 2]
        I = cIc + 9 * i
        for r in range(3):  # Rq ← Rw Ic, then Iw = Rq Rwᵀ
            for k in range(3):
                W[Rq + 3 * r + k] = (W[w + 3 * r] * C[I + k] + W[w + 3 * r + 1] * C[I + 3 + k]
                                     + W[w + 3 * r + 2] * C[I + 6 + k])
        for r in range(3):
            for k in range(3):
                W[oIw + 9 * i + 3 * r + k] = (W[Rq + 3 * r] * W[w + 3 * k] + W[Rq + 3 * r + 1] * W[w + 3 * k + 1]
                                              + W[Rq + 3 * r + 2] * W[w + 3 * k + 2])
    fj = int(C[cfj])
    w = 9 * fj
    for r in range(3):
        W[ox + r] = (W[oo + 3 * fj + r] + W[w + 3 * r] * C[cpf] + W[w + 3 * r + 1] * C[cpf + 1]
                     + W[w + 3 * r + 2] * C[cpf + 2])


@njit
def _rnea(C, n, W, iv, ia, itau, grav):
    """W[itau:itau+n] = H(q)a + C(q, v)v + g(q) with v = W[iv:], a = W[ia:] (``grav`` 0: without g),
    armature included; world-frame Newton–Euler with the base acceleration −g."""
    _, _, _, cm, _, _, carm, cg, _, _ = _clay(n)
    oo, oz, oc, oIw, _, of, onn, _, _, _, _, _, _ = _lay(n)
    w0 = w1 = w2 = 0.0
    d0 = d1 = d2 = 0.0
    a0, a1, a2 = -grav * C[cg], -grav * C[cg + 1], -grav * C[cg + 2]
    for i in range(n):
        if i > 0:  # origin acceleration of body i from its parent's motion
            r0 = W[oo + 3 * i] - W[oo + 3 * i - 3]
            r1 = W[oo + 3 * i + 1] - W[oo + 3 * i - 2]
            r2 = W[oo + 3 * i + 2] - W[oo + 3 * i - 1]
            t0, t1, t2 = _cross(d0, d1, d2, r0, r1, r2)
            u0, u1, u2 = _cross(w0, w1, w2, r0, r1, r2)
            u0, u1, u2 = _cross(w0, w1, w2, u0, u1, u2)
            a0 += t0 + u0
            a1 += t1 + u1
            a2 += t2 + u2
        zi = oz + 3 * i
        vi, ai = W[iv + i], W[ia + i]
        t0, t1, t2 = W[zi] * vi, W[zi + 1] * vi, W[zi + 2] * vi
        u0, u1, u2 = _cross(w0, w1, w2, t0, t1, t2)
        d0 += W[zi] * ai + u0
        d1 += W[zi + 1] * ai + u1
        d2 += W[zi + 2] * ai + u2
        w0 += t0
        w1 += t1
        w2 += t2
        ci = oc + 3 * i
        c0, c1, c2 = W[ci], W[ci + 1], W[ci + 2]
        t0, t1, t2 = _cross(d0, d1, d2, c0, c1, c2)
        u0, u1, u2 = _cross(w0, w1, w2, c0, c1, c2)
        u0, u1, u2 = _cross(w0, w1, w2, u0, u1, u2)
        m = C[cm + i]
        W[of + 3 * i] = m * (a0 + t0 + u0)
        W[of + 3 * i + 1] = m * (a1 + t1 + u1)
        W[of + 3 * i + 2] = m * (a2 + t2 + u2)
        I = oIw + 9 * i
        t0 = W[I] * w0 + W[I + 1] * w1 + W[I + 2] * w2
        t1 = W[I + 3] * w0 + W[I + 4] * w1 + W[I + 5] * w2
        t2 = W[I + 6] * w0 + W[I + 7] * w1 + W[I + 8] * w2
        u0, u1, u2 = _cross(w0, w1, w2, t0, t1, t2)
        W[onn + 3 * i] = W[I] * d0 + W[I + 1] * d1 + W[I + 2] * d2 + u0
        W[onn + 3 * i + 1] = W[I + 3] * d0 + W[I + 4] * d1 + W[I + 5] * d2 + u1
        W[onn + 3 * i + 2] = W[I + 6] * d0 + W[I + 7] * d1 + W[I + 8] * d2 + u2
    F0 = F1 = F2 = 0.0
    N0 = N1 = N2 = 0.0
    for i in range(n - 1, -1, -1):
        if i < n - 1:
            r0 = W[oo + 3 * i + 3] - W[oo + 3 * i]
            r1 = W[oo + 3 * i + 4] - W[oo + 3 * i + 1]
            r2 = W[oo + 3 * i + 5] - W[oo + 3 * i + 2]
            t0, t1, t2 = _cross(r0, r1, r2, F0, F1, F2)
            N0 += t0
            N1 += t1
            N2 += t2
        ci, fi = oc + 3 * i, of + 3 * i
        f0, f1, f2 = W[fi], W[fi + 1], W[fi + 2]
        t0, t1, t2 = _cross(W[ci], W[ci + 1], W[ci + 2], f0, f1, f2)
        N0 += W[onn + 3 * i] + t0
        N1 += W[onn + 3 * i + 1] + t1
        N2 += W[onn + 3 * i + 2] + t2
        F0 += f0
        F1 += f1
        F2 += f2
        zi = oz + 3 * i
        W[itau + i] = W[zi] * N0 + W[zi + 1] * N1 + W[zi + 2] * N2 + C[carm + i] * W[ia + i]


@njit
def _mass_matrix(C, n, W):
    """H(q) (armature included) column by column: RNEA with v = 0, g = 0, a = e_k; symmetrised."""
    _, _, _, _, _, _, _, oH, _, _, _, _, ov = _lay(n)
    ie, iz, icol = ov, ov + n, ov + 2 * n
    for i in range(n):
        W[iz + i] = 0.0
    for k in range(n):
        for i in range(n):
            W[ie + i] = 0.0
        W[ie + k] = 1.0
        _rnea(C, n, W, iz, ie, icol, 0.0)
        for i in range(n):
            W[oH + n * i + k] = W[icol + i]
    for i in range(n):
        for k in range(i):
            s = 0.5 * (W[oH + n * i + k] + W[oH + n * k + i])
            W[oH + n * i + k] = s
            W[oH + n * k + i] = s


@njit
def _jacobians(C, n, W, iw):
    """J_x and J̇_x[w] (3×n, world-aligned, row-major) of the contact point, w = W[iw:iw+n];
    returns ẋ = J_x w. Column j of J̇_x: (ω_j × z_j) × (x − o_j) + z_j × (ẋ − ȯ_j)."""
    cfj = _clay(n)[9]
    oo, oz, _, _, ox, _, _, _, _, oJ, odJ, _, _ = _lay(n)
    fj = int(C[cfj])
    x0, x1, x2 = W[ox], W[ox + 1], W[ox + 2]
    for k in range(3 * n):
        W[oJ + k] = 0.0
        W[odJ + k] = 0.0
    v0 = v1 = v2 = 0.0
    for j in range(fj + 1):
        zj, oj = oz + 3 * j, oo + 3 * j
        c0, c1, c2 = _cross(W[zj], W[zj + 1], W[zj + 2], x0 - W[oj], x1 - W[oj + 1], x2 - W[oj + 2])
        W[oJ + j], W[oJ + n + j], W[oJ + 2 * n + j] = c0, c1, c2
    for j in range(n):
        wj = W[iw + j]
        v0 += W[oJ + j] * wj
        v1 += W[oJ + n + j] * wj
        v2 += W[oJ + 2 * n + j] * wj
    om0 = om1 = om2 = 0.0
    od0 = od1 = od2 = 0.0
    for j in range(fj + 1):
        zj, oj = oz + 3 * j, oo + 3 * j
        if j > 0:
            t0, t1, t2 = _cross(om0, om1, om2, W[oj] - W[oj - 3], W[oj + 1] - W[oj - 2], W[oj + 2] - W[oj - 1])
            od0 += t0
            od1 += t1
            od2 += t2
        wj = W[iw + j]
        om0 += W[zj] * wj
        om1 += W[zj + 1] * wj
        om2 += W[zj + 2] * wj
        t0, t1, t2 = _cross(om0, om1, om2, W[zj], W[zj + 1], W[zj + 2])
        a0, a1, a2 = _cross(t0, t1, t2, x0 - W[oj], x1 - W[oj + 1], x2 - W[oj + 2])
        b0, b1, b2 = _cross(W[zj], W[zj + 1], W[zj + 2], v0 - od0, v1 - od1, v2 - od2)
        W[odJ + j], W[odJ + n + j], W[odJ + 2 * n + j] = a0 + b0, a1 + b1, a2 + b2
    return v0, v1, v2


@njit
def _psi(S, s0, x0, x1, x2, W, ig):
    """ψ(x) of the surface S[s0:s0+6] (a plane: S[s0] = 0, ∇ψ, ψ(0); a sphere: 1, c, ρ, sign);
    ∇ψ into W[ig:ig+3], ∇²ψ into W[ig+3:ig+12] (row-major)."""
    if S[s0] == 0.0:
        for k in range(3):
            W[ig + k] = S[s0 + 1 + k]
        for k in range(9):
            W[ig + 3 + k] = 0.0
        return S[s0 + 1] * x0 + S[s0 + 2] * x1 + S[s0 + 3] * x2 + S[s0 + 4]
    d0, d1, d2 = x0 - S[s0 + 1], x1 - S[s0 + 2], x2 - S[s0 + 3]
    r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    s = S[s0 + 5]
    u0, u1, u2 = d0 / r, d1 / r, d2 / r
    W[ig], W[ig + 1], W[ig + 2] = s * u0, s * u1, s * u2
    for i in range(3):
        ui = u0 if i == 0 else (u1 if i == 1 else u2)
        for k in range(3):
            uk = u0 if k == 0 else (u1 if k == 1 else u2)
            W[ig + 3 + 3 * i + k] = s * ((1.0 if i == k else 0.0) - ui * uk) / r
    return s * (r - S[s0 + 4])


@njit
def _cholesky(W, oH, oL, n):
    for i in range(n):
        for k in range(i + 1):
            s = W[oH + n * i + k]
            for p in range(k):
                s -= W[oL + n * i + p] * W[oL + n * k + p]
            W[oL + n * i + k] = math.sqrt(s) if i == k else s / W[oL + n * k + k]
        for k in range(i + 1, n):
            W[oL + n * i + k] = 0.0


@njit
def _chol_solve(W, oL, n, ib, iout):
    """W[iout:] = H⁻¹ W[ib:] with H = LLᵀ (iout may be ib)."""
    for i in range(n):
        s = W[ib + i]
        for p in range(i):
            s -= W[oL + n * i + p] * W[iout + p]
        W[iout + i] = s / W[oL + n * i + i]
    for i in range(n - 1, -1, -1):
        s = W[iout + i]
        for p in range(i + 1, n):
            s -= W[oL + n * p + i] * W[iout + p]
        W[iout + i] = s / W[oL + n * i + i]


# plant parameters P: h, v_ε, α, has Coulomb (0/1), the surface (6), D (n), F_c (n)
_P_SURF = 4


def plant_params(h: float, veps: float, alpha: float, sp: np.ndarray, D: np.ndarray, Fc: np.ndarray | None) -> np.ndarray:
    """The packed parameters of :func:`plant_rk4` (``Fc`` None: no Coulomb friction)."""
    n = D.size
    return np.concatenate([[h, veps, alpha, 0.0 if Fc is None else 1.0], sp, D, np.zeros(n) if Fc is None else Fc])


@njit
def _plant_accel(C, n, P, W, iq, iv, itau, iqdd):
    """W[iqdd:] = q̈ of the rigid plant's constrained dynamics (m = 1) at (q, q̇) = (W[iq:], W[iv:])
    with torque W[itau:]; returns λ. As ``RigidContactPlant._accel``: λ = −(γ_p + j·a₀)/(j H⁻¹ jᵀ),
    q̈ = a₀ + H⁻¹jᵀλ, a₀ = H⁻¹(τ − Dq̇ − τ_c − Cq̇ − g), γ_p = ∇ψᵀ(J̇_x q̇ + 2αẋ) + ẋᵀ∇²ψẋ + α²ψ."""
    _, _, _, _, ox, _, _, oH, oL, oJ, odJ, osc, ov = _lay(n)
    ib, ia0, iHj, ij, izero = ov + 3 * n, ov + 4 * n, ov + 5 * n, ov + 6 * n, ov + 7 * n
    ig = osc + 18
    _kinematics(C, n, W, iq)
    _mass_matrix(C, n, W)
    for i in range(n):
        W[izero + i] = 0.0
    _rnea(C, n, W, iv, izero, ib, 1.0)  # C q̇ + g
    xd0, xd1, xd2 = _jacobians(C, n, W, iv)
    alpha = P[2]
    psi = _psi(P, _P_SURF, W[ox], W[ox + 1], W[ox + 2], W, ig)
    gamma = alpha * alpha * psi
    for k in range(3):
        dJv = 0.0
        for i in range(n):
            dJv += W[odJ + n * k + i] * W[iv + i]
        xk = xd0 if k == 0 else (xd1 if k == 1 else xd2)
        h = ig + 3 + 3 * k
        gamma += W[ig + k] * (dJv + 2.0 * alpha * xk) + xk * (W[h] * xd0 + W[h + 1] * xd1 + W[h + 2] * xd2)
    coul = P[3] != 0.0
    veps = P[1]
    oD, oF = _P_SURF + 6, _P_SURF + 6 + n
    for i in range(n):
        ji = W[ig] * W[oJ + i] + W[ig + 1] * W[oJ + n + i] + W[ig + 2] * W[oJ + 2 * n + i]
        W[ij + i] = ji
        vi = W[iv + i]
        t = W[itau + i] - P[oD + i] * vi
        if coul:
            t -= P[oF + i] * math.tanh(vi / veps)
        W[ia0 + i] = t - W[ib + i]
        W[iHj + i] = ji
    _cholesky(W, oH, oL, n)
    _chol_solve(W, oL, n, ia0, ia0)
    _chol_solve(W, oL, n, iHj, iHj)
    ja0 = 0.0
    jHj = 0.0
    for i in range(n):
        ja0 += W[ij + i] * W[ia0 + i]
        jHj += W[ij + i] * W[iHj + i]
    lam = -(gamma + ja0) / jHj
    for i in range(n):
        W[iqdd + i] = W[ia0 + i] + W[iHj + i] * lam
    return lam


@njit
def plant_rk4(q, v, tau, nsteps, P, C, W, O):
    """``nsteps`` RK4 steps of h = P[0] with τ held, as ``RigidContactPlant.step`` (the same stage
    algebra), then λ, x, ψ, ∇ψ at the new state. O (2n + 8): q, q̇, λ, x (3), ψ, ∇ψ (3)."""
    n = q.shape[0]
    _, _, _, _, ox, _, _, _, _, _, _, osc, ov = _lay(n)
    iq, iv, it, iqs, ivs = ov + 8 * n, ov + 9 * n, ov + 10 * n, ov + 11 * n, ov + 12 * n
    i1, i2, i3, i4 = ov + 13 * n, ov + 14 * n, ov + 15 * n, ov + 16 * n
    for i in range(n):
        W[iq + i] = q[i]
        W[iv + i] = v[i]
        W[it + i] = tau[i]
    h = P[0]
    h2 = 0.5 * h
    w1, w2, wq = h / 6.0, h / 3.0, h * h / 6.0
    for _ in range(nsteps):
        _plant_accel(C, n, P, W, iq, iv, it, i1)
        for i in range(n):
            W[ivs + i] = W[iv + i] + h2 * W[i1 + i]
            W[iqs + i] = W[iq + i] + h2 * W[iv + i]
        _plant_accel(C, n, P, W, iqs, ivs, it, i2)  # stage 2 at (q + h/2 v, v2)
        for i in range(n):
            W[iqs + i] = W[iq + i] + h2 * W[ivs + i]  # q + h/2 v2
            W[ivs + i] = W[iv + i] + h2 * W[i2 + i]  # v3
        _plant_accel(C, n, P, W, iqs, ivs, it, i3)
        for i in range(n):
            W[iqs + i] = W[iq + i] + h * W[ivs + i]  # q + h v3
            W[ivs + i] = W[iv + i] + h * W[i3 + i]  # v4
        _plant_accel(C, n, P, W, iqs, ivs, it, i4)
        for i in range(n):
            a1, a2, a3 = W[i1 + i], W[i2 + i], W[i3 + i]
            dv = w1 * a1 + w2 * a2 + w2 * a3 + w1 * W[i4 + i]
            dq = wq * a1 + wq * a2 + wq * a3
            W[iq + i] = W[iq + i] + h * W[iv + i] + dq
            W[iv + i] = W[iv + i] + dv
    lam = _plant_accel(C, n, P, W, iq, iv, it, i1)
    for i in range(n):
        O[i] = W[iq + i]
        O[n + i] = W[iv + i]
    O[2 * n] = lam
    ig = osc + 18
    for k in range(3):
        O[2 * n + 1 + k] = W[ox + k]
        O[2 * n + 5 + k] = W[ig + k]
    O[2 * n + 4] = _psi(P, _P_SURF, W[ox], W[ox + 1], W[ox + 2], W, ig)


@njit
def plant_accel(q, v, tau, P, C, W):
    """(q̈, λ, x) of the rigid plant's constrained dynamics (m = 1) at (q, q̇) with torque τ."""
    n = q.shape[0]
    ov = _lay(n)[12]
    for i in range(n):
        W[ov + 8 * n + i] = q[i]
        W[ov + 9 * n + i] = v[i]
        W[ov + 10 * n + i] = tau[i]
    lam = _plant_accel(C, n, P, W, ov + 8 * n, ov + 9 * n, ov + 10 * n, ov + 13 * n)
    ox = _lay(n)[4]
    return W[ov + 13 * n:ov + 14 * n].copy(), lam, W[ox:ox + 3].copy()


@njit
def chain_terms(q, v, a, C):
    """(x, RNEA τ = H a + C v + g, H, J_x, J̇_x[v]) of the chain at q: the kernels' building blocks,
    for the tests against Pinocchio."""
    n = q.shape[0]
    W = np.zeros(33 * n + 3 + 2 * n * n + 6 * n + 40 + _NVEC * n)
    _, _, _, _, ox, _, _, oH, _, oJ, odJ, _, ov = _lay(n)
    iq, iv, ia, it = ov + 8 * n, ov + 9 * n, ov + 10 * n, ov + 11 * n
    for i in range(n):
        W[iq + i] = q[i]
        W[iv + i] = v[i]
        W[ia + i] = a[i]
    _kinematics(C, n, W, iq)
    _rnea(C, n, W, iv, ia, it, 1.0)
    tau = W[it:it + n].copy()
    _mass_matrix(C, n, W)
    _jacobians(C, n, W, iv)
    return (W[ox:ox + 3].copy(), tau, W[oH:oH + n * n].copy().reshape(n, n),
            W[oJ:oJ + 3 * n].copy().reshape(3, n), W[odJ:odJ + 3 * n].copy().reshape(3, n))


# controller parameters P: T, k_d, k_f, β, ξ, the surface (6), Λ, Λ + k_d, k_dΛ, K_R, D + K_R (n each)
_Q_SURF = 5


def observer_params(T: float, k_d: float, k_f: float, beta: float, xi: float, sp: np.ndarray, Lam: np.ndarray,
                    Lkd: np.ndarray, kdLam: np.ndarray, KR: np.ndarray, DKR: np.ndarray) -> np.ndarray:
    """The packed parameters of :func:`observer_step_m1`."""
    return np.concatenate([[T, k_d, k_f, beta, xi], sp, Lam, Lkd, kdLam, KR, DKR]).astype(float)


@njit
def observer_step_m1(q, qh, vo, q_d, qdot_d, qddot_d, f_meas, lam_d, dF0, P, C, W, O):
    """One whole m = 1 sample of the paper's controller, (6)–(26), as the m = 1 branch of
    ``HybridObserverController.update``, term by term; returns Δλ = λ_meas − λ_d.

    Rows of O (8×n): z = q − q̂ (6), q̇̂ = v_o + (Λ + k_d)z (25), q̇_o = v_o + k_d z (16), q̇_r (9),
    q̈̂_r (19), τ (22), q̂ and v_o of the next sample (explicit Euler over T of (25)–(26)). With
    a = q̇_d − Λ(q̂ − q_d), u = q̈_d − Λ(q̇̂ − q̇_d), e = b − J_φa and A = j·j (J_φ = j, one row):
    q̇_r = a + (e/A) j, q̈̂_r = u + (e/A) j̇ + A⁻¹(ξΔλ − βj·q̇_o − j·u − j̇·a − 2(j̇·j)(e/A)) j.
    """
    n = q.shape[0]
    T, kd, kf, beta, xi = P[0], P[1], P[2], P[3], P[4]
    oL_, oLkd, okdL, oKR, oDKR = _Q_SURF + 6, _Q_SURF + 6 + n, _Q_SURF + 6 + 2 * n, _Q_SURF + 6 + 3 * n, _Q_SURF + 6 + 4 * n
    _, _, _, _, ox, _, _, oH, oL, oJ, odJ, osc, ov = _lay(n)
    iq, iqo, ia, iu, ij, ijd = ov + 8 * n, ov + 9 * n, ov + 10 * n, ov + 11 * n, ov + 12 * n, ov + 13 * n
    iqr, iqdr, itau, iHj = ov + 14 * n, ov + 15 * n, ov + 16 * n, ov + 17 * n
    for i in range(n):
        z = q[i] - qh[i]
        qdh = vo[i] + P[oLkd + i] * z
        qdo = vo[i] + kd * z
        O[0, i] = z
        O[1, i] = qdh
        O[2, i] = qdo
        W[iq + i] = q[i]
        W[iqo + i] = qdo
        W[ia + i] = qdot_d[i] - P[oL_ + i] * (qh[i] - q_d[i])
        W[iu + i] = qddot_d[i] - P[oL_ + i] * (qdh - qdot_d[i])
    _kinematics(C, n, W, iq)
    xd0, xd1, xd2 = _jacobians(C, n, W, iqo)  # ẋ = J_x q̇_o
    ig = osc + 18
    psi = _psi(P, _Q_SURF, W[ox], W[ox + 1], W[ox + 2], W, ig)
    h = ig + 3
    Hx0 = W[h] * xd0 + W[h + 1] * xd1 + W[h + 2] * xd2
    Hx1 = W[h + 3] * xd0 + W[h + 4] * xd1 + W[h + 5] * xd2
    Hx2 = W[h + 6] * xd0 + W[h + 7] * xd1 + W[h + 8] * xd2
    G0, G1, G2 = W[ig], W[ig + 1], W[ig + 2]
    for i in range(n):
        J0, J1, J2 = W[oJ + i], W[oJ + n + i], W[oJ + 2 * n + i]
        W[ij + i] = G0 * J0 + G1 * J1 + G2 * J2
        W[ijd + i] = (G0 * W[odJ + i] + G1 * W[odJ + n + i] + G2 * W[odJ + 2 * n + i]) + (Hx0 * J0 + Hx1 * J1
                                                                                          + Hx2 * J2)
    jj = ja = jqo = ju = jda = jdj = 0.0
    for i in range(n):
        j, jd = W[ij + i], W[ijd + i]
        jj += j * j
        ja += j * W[ia + i]
        jqo += j * W[iqo + i]
        ju += j * W[iu + i]
        jda += jd * W[ia + i]
        jdj += jd * j
    iA = 1.0 / jj
    dl0 = f_meas - lam_d
    Ae = iA * (xi * dF0 - beta * psi - ja)
    c2 = iA * (xi * dl0 - beta * jqo - ju - jda - 2.0 * jdj * Ae)
    for i in range(n):
        W[iqr + i] = W[ia + i] + Ae * W[ij + i]
        W[iqdr + i] = W[iu + i] + Ae * W[ijd + i] + c2 * W[ij + i]
    _rnea(C, n, W, iqr, iqdr, itau, 1.0)
    fj = lam_d - kf * dF0
    for i in range(n):
        qr = W[iqr + i]
        O[3, i] = qr
        O[4, i] = W[iqdr + i]
        O[5, i] = W[itau + i] + P[oDKR + i] * qr - P[oKR + i] * W[iqo + i] - fj * W[ij + i]
    _mass_matrix(C, n, W)
    _cholesky(W, oH, oL, n)
    _chol_solve(W, oL, n, ij, iHj)
    kk = dl0 + kf * dF0
    for i in range(n):
        vo_dot = W[iqdr + i] + P[okdL + i] * O[0, i] + kk * W[iHj + i]
        O[6, i] = qh[i] + T * O[1, i]
        O[7, i] = vo[i] + T * vo_dot
    return dl0


@njit
def observer_step_m0(q, qh, vo, q_d, qdot_d, qddot_d, P, C, W, O):
    """One free-motion (m = 0) sample of the paper's controller, as the m = 0 branch of
    ``HybridObserverController.update``: q̇_r = a = q̇_d − Λ(q̂ − q_d), q̈̂_r = u = q̈_d − Λ(q̇̂ − q̇_d),
    τ = H u + C(q, a)a + g + D a − K_R(q̇_o − a), d/dt v_o = u + k_dΛz. P as :func:`observer_params`
    with D in the D + K_R slot; rows of O as :func:`observer_step_m1`."""
    n = q.shape[0]
    T, kd = P[0], P[1]
    oL_, oLkd, okdL, oKR, oD = _Q_SURF + 6, _Q_SURF + 6 + n, _Q_SURF + 6 + 2 * n, _Q_SURF + 6 + 3 * n, _Q_SURF + 6 + 4 * n
    ov = _lay(n)[12]
    iq, ia, iu, itau = ov + 8 * n, ov + 10 * n, ov + 11 * n, ov + 16 * n
    for i in range(n):
        z = q[i] - qh[i]
        qdh = vo[i] + P[oLkd + i] * z
        qdo = vo[i] + kd * z
        O[0, i] = z
        O[1, i] = qdh
        O[2, i] = qdo
        W[iq + i] = q[i]
        a = qdot_d[i] - P[oL_ + i] * (qh[i] - q_d[i])
        W[ia + i] = a
        W[iu + i] = qddot_d[i] - P[oL_ + i] * (qdh - qdot_d[i])
    _kinematics(C, n, W, iq)
    _rnea(C, n, W, ia, iu, itau, 1.0)
    for i in range(n):
        a = W[ia + i]
        u = W[iu + i]
        O[3, i] = a
        O[4, i] = u
        O[5, i] = W[itau + i] + P[oD + i] * a - P[oKR + i] * (O[2, i] - a)
        O[6, i] = qh[i] + T * O[1, i]
        O[7, i] = vo[i] + T * (u + P[okdL + i] * O[0, i])


@njit
def kinetic_energies(q, qdot, qdot_r, qdot_o, C, W):
    """(½sᵀH(q)s, ½rᵀH(q)r, sᵀs + rᵀr) with s = q̇ − q̇_r, r = q̇ − q̇_o, H with the armature: the
    terms of the Lyapunov function (37) and of ‖x‖ (32) of ``HybridObserverController.lyapunov`` in one
    call (on the Pinocchio path: ``computeKineticEnergy`` twice)."""
    n = q.shape[0]
    oH, ov = _lay(n)[7], _lay(n)[12]
    iq, i_s, i_r = ov + 8 * n, ov + 9 * n, ov + 10 * n
    ss = 0.0
    for i in range(n):
        W[iq + i] = q[i]
        si = qdot[i] - qdot_r[i]
        ri = qdot[i] - qdot_o[i]
        W[i_s + i] = si
        W[i_r + i] = ri
        ss += si * si + ri * ri
    _kinematics(C, n, W, iq)
    _mass_matrix(C, n, W)
    es = er = 0.0
    for i in range(n):
        hs = hr = 0.0
        for k in range(n):
            h = W[oH + n * i + k]
            hs += h * W[i_s + k]
            hr += h * W[i_r + k]
        es += W[i_s + i] * hs
        er += W[i_r + i] * hr
    return 0.5 * es, 0.5 * er, ss


# ----------------------------------------------------------------------------- whole samples of the loop
#: layout of the sample state S of :func:`loop_samples` (n joints): q̂, v_o (n each), then ΔF, the plant's
#: time, its separation flag (0/1), Δλ, the ΔF and λ_d used at the last sample, the events recorded, the
#: row J_φ, the applied τ (n each), F_meas, its tangential part (3 each), λ_meas of the last sample
def sample_state_size(n: int) -> int:
    return 4 * n + 14


@njit
def _slay(n):
    idF = 2 * n
    return idF, idF + 1, idF + 2, idF + 3, idF + 4, idF + 5, idF + 6, idF + 7, idF + 7 + n, idF + 7 + 2 * n, \
        idF + 10 + 2 * n, idF + 13 + 2 * n


@njit
def loop_samples(k0, count, row0, t_start, T, nsteps, h, xi, lyap, R, EN, FN, SP, S, PS, Oc, Pc, Cc, Wc, Pp, Cp,
                 Wp, Op, inv, EV, Lt, Lq, Lqd, Lqhat, Lqdot, Lqdoto, Lx, Lxd, Llam, Llamd, Lphi, Ltau, Llamm, LF,
                 Lqm, LV, Lnx, pk, cm, ACT, SAT, PH, vm, alpha):
    """Samples k0 … k0 + count − 1 of :func:`forcectl.sim.loop.simulate` for the standard case and the
    test bed: the paper's controller with m = 1 (:func:`observer_step_m1`) or in free motion, m = 0
    (``cm``, :func:`observer_step_m0`), on the compiled path; the rigid plant (``pk`` 0,
    :func:`plant_rk4`) or the compliant one (``pk`` 1, :func:`compliant_rk4`) on the compiled path;
    the encoders and the force sensor without filter or delay on a flat surface (or ideal
    measurements); the actuators' saturation (limits ACT, none when empty). Per sample, in the loop's
    order: the measurement of the plant's state PS (the encoders' and the force sensor's operations
    of ``forcectl.plants.sensors``, with the noise rows EN, FN drawn by their generators), the
    controller update, the actuators (``ActuatorModel.apply``: SAT row i flags the saturated joints),
    the Lyapunov terms (``HybridObserverController.lyapunov``), the log row (buffer row row0 + i),
    the divergence screen (``loop._Screen``: |value|·inv ≤ 1 for the commanded τ, q̇, λ, the drift
    (φ, or the penetration max(0, −φ) on the compliant plant), q̇_o, z) and the plant's hold interval
    with the applied τ (its events in EV: the rigid plant's λ sign changes (t, λ, negative), the
    compliant plant's contact changes (t_b, φ_a, φ_b, in contact) as ``_log_contact`` sees them).

    PS: q, q̇, λ, x (3), φ, then ∇ψ (rigid) or F_s (compliant) (3). R rows: q_d, q̇_d, q̈_d (the
    controller's), λ_d (the controller's), q_d, x_d, λ_d (the log's).
    Returns (samples done, failed): failed means the screen failed at sample k0 + done, whose log row
    is written and whose plant step is not taken (the caller names the quantity, or continues).

    ``vm`` selects the controller: 0 the paper's (S holds q̂, v_o); otherwise a hybrid-law baseline
    (``GivenVelocityHybridController``: the same kernels with q̂ = q_meas, v_o = v, k_d = 0, so z = 0 and
    q̇_o = q̇̂ = v) whose velocity v is the plant's true q̇ (1, ``full_state``), (q_k − q_{k−1})/T (2,
    ``backward_difference``) or α v_{k−1} + (1 − α)(q_k − q_{k−1})/T (3, ``dirty_derivative``), with
    q_{k−1} and v_{k−1} in S's q̂ and v_o slots; their Lyapunov terms are ½sᵀHs and sᵀs (r = 0).
    """
    n = Oc.shape[1]
    idF, itp, isep, idl, idFu, ilamd, inev, iJ, itau, iFm, iFt, ifm = _slay(n)
    ij = _lay(n)[12] + 12 * n
    enc_mode, enc_noisy, f_mode, f_noisy, f_every = SP[0], SP[1] != 0.0, SP[2], SP[3] != 0.0, SP[4] != 0.0
    f_sig, gg = SP[5], SP[6]
    ob, og, ofr, oer, oes = 7, 10, 13, 16, 16 + n
    compliant = pk == 1
    sat_model = ACT.shape[0] > 0
    qm = np.empty(n)
    qh0 = np.empty(n)
    vv = np.empty(n)
    Fm = np.empty(3)
    Ft = np.empty(3)
    ta = np.empty(n)
    cap = EV.shape[0]
    for i in range(count):
        k = k0 + i
        b = row0 + i
        t = t_start + k * T
        lam = PS[2 * n]
        if compliant:  # the truth's force on the surface, −F_s
            for c in range(3):
                Ft[c] = -PS[2 * n + 5 + c]
        else:
            for c in range(3):
                Ft[c] = -(PS[2 * n + 5 + c] * lam)
        # the measurement (SensorSuite.measure, or the plant's own)
        for a in range(n):
            x = PS[a]
            if enc_mode == 0.0:
                qm[a] = x
            else:
                if enc_noisy:
                    x = x + SP[oes + a] * EN[i, a]
                r = SP[oer + a]
                if enc_mode == 1.0 or r > 0.0:
                    qm[a] = r * np.rint(x / r)
                else:
                    qm[a] = x
        if f_mode == 0.0:
            fm = lam
        else:
            for c in range(3):
                o = Ft[c] + SP[ob + c]  # truth.force + bias
                if f_noisy:
                    o = o + f_sig * FN[i, c]
                if f_every:
                    r = SP[ofr + c]
                    o = r * np.rint(o / r)
                Fm[c] = o
            gF = 0.0
            for c in range(3):
                gF += SP[og + c] * Fm[c]
            fm = -gF / gg
            for c in range(3):
                S[iFm + c] = Fm[c]
                S[iFt + c] = Fm[c] + SP[og + c] * fm
        # the controller update (HybridObserverController._update_compiled / _update_compiled_m0)
        # (GivenVelocityHybridController.update: the estimator's v, then the law with q̂ = q_meas)
        if vm == 0:
            for a in range(n):
                qh0[a] = S[a]
                vv[a] = S[n + a]
        else:
            for a in range(n):
                qh0[a] = qm[a]
                if vm == 1:
                    vv[a] = PS[n + a]
                elif vm == 2:
                    vv[a] = (qm[a] - S[a]) / T
                else:
                    vv[a] = alpha * S[n + a] + (1.0 - alpha) * (qm[a] - S[a]) / T
        if cm == 1:
            dF0 = S[idF]
            lam_d = R[i, 3 * n]
            dl0 = observer_step_m1(qm, qh0, vv, R[i, 0:n], R[i, n:2 * n], R[i, 2 * n:3 * n], fm, lam_d,
                                   dF0, Pc, Cc, Wc, Oc)
            for a in range(n):
                S[iJ + a] = Wc[ij + a]
            S[idF] = dF0 + T * dl0
            S[idl], S[idFu], S[ilamd] = dl0, dF0, lam_d
        else:
            dF0 = 0.0
            observer_step_m0(qm, qh0, vv, R[i, 0:n], R[i, n:2 * n], R[i, 2 * n:3 * n], Pc, Cc, Wc, Oc)
        S[ifm] = fm
        if vm == 0:
            for a in range(n):
                S[a] = Oc[6, a]
                S[n + a] = Oc[7, a]
        else:
            for a in range(n):
                S[a] = qm[a]
                S[n + a] = vv[a]
        # the actuators (ActuatorModel.apply): τ clipped to ±τ_max when a joint saturates
        for a in range(n):
            ta[a] = Oc[5, a]
        if sat_model:
            for a in range(n):
                lim = ACT[a]
                v = ta[a]
                if abs(v) > lim:
                    SAT[i, a] = 1.0
                    ta[a] = lim if v > lim else -lim
                else:
                    SAT[i, a] = 0.0
        # Lyapunov terms with the plant's true q̇ (HybridObserverController.lyapunov)
        if lyap:
            Es, Er, ss = kinetic_energies(PS[0:n], PS[n:2 * n], Oc[3], Oc[2] if vm == 0 else PS[n:2 * n], Cc, Wc)
            V = Es + Er + 0.5 * (dF0 * (xi * dF0))
            nx = math.sqrt(ss + dF0 * dF0)
        else:
            V = nx = math.nan
        # the log row (loop._Log.write)
        Lt[b] = t
        for a in range(n):
            Lq[b, a] = PS[a]
            Lqd[b, a] = R[i, 3 * n + 1 + a]
            Lqhat[b, a] = qh0[a]
            Lqdot[b, a] = PS[n + a]
            Lqdoto[b, a] = Oc[2, a]
            Ltau[b, a] = ta[a]
            Lqm[b, a] = qm[a]
        for c in range(3):
            Lx[b, c] = PS[2 * n + 1 + c]
            Lxd[b, c] = R[i, 4 * n + 1 + c]
            LF[b, c] = Ft[c]
        Llam[b, 0] = lam
        Llamd[b, 0] = R[i, 4 * n + 4]
        Lphi[b, 0] = PS[2 * n + 4]
        Llamm[b, 0] = fm
        LV[b] = V
        Lnx[b] = nx
        # the divergence screen (loop._Screen.passes): τ, q̇, λ, the drift, q̇_o, z
        if compliant:
            drift = -PS[2 * n + 4]
            if not drift > 0.0:  # max(0.0, −φ)
                drift = 0.0
        else:
            drift = PS[2 * n + 4]
        ok = True
        for a in range(n):
            if not (abs(Oc[5, a]) * inv[a] <= 1.0 and abs(PS[n + a]) * inv[n + a] <= 1.0
                    and abs(Oc[2, a]) * inv[2 * n + 2 + a] <= 1.0 and abs(Oc[0, a]) * inv[3 * n + 2 + a] <= 1.0):
                ok = False
        if not (abs(lam) * inv[2 * n] <= 1.0 and abs(drift) * inv[2 * n + 1] <= 1.0):
            ok = False
        if not ok:
            return i, True
        # the plant's hold interval with the applied τ
        for a in range(n):
            S[itau + a] = ta[a]
        t0 = S[itp]
        if compliant:
            phi_prev = PS[2 * n + 4]
            compliant_rk4(PS[0:n], PS[n:2 * n], ta, nsteps, S[isep] != 0.0, Pp, Cp, Wp, Op, PH)
            for a in range(2 * n + 8):
                PS[a] = Op[a]
            S[itp] = t0 + nsteps * h
            # CompliantContactPlant.step's contact checks on ψ at the start of each step and at the end
            e = int(S[inev])
            contact = S[isep] != 0.0
            for s in range(1, nsteps + 1):
                pn = PH[s]
                now = pn < 0.0
                if now != contact:
                    EV[e, 0] = S[itp] if s == nsteps else t0 + s * h
                    EV[e, 1] = phi_prev
                    EV[e, 2] = pn
                    EV[e, 3] = 1.0 if now else 0.0
                    e += 1
                    contact = now
                phi_prev = pn
            S[inev] = e
            S[isep] = 1.0 if contact else 0.0
            if cap - e < nsteps + 1:  # the event buffer could fill in the next sample: hand back
                return i + 1, False
        else:
            plant_rk4(PS[0:n], PS[n:2 * n], ta, nsteps, Pp, Cp, Wp, Op)
            for a in range(2 * n + 8):
                PS[a] = Op[a]
            S[itp] = t0 + nsteps * h
            neg = PS[2 * n] < 0.0
            sep = S[isep] != 0.0
            if neg != sep:
                e = int(S[inev])
                EV[e, 0] = S[itp]
                EV[e, 1] = PS[2 * n]
                EV[e, 2] = 1.0 if neg else 0.0
                S[inev] = e + 1
                S[isep] = 1.0 if neg else 0.0
                if e + 1 == cap:  # the event buffer is full: hand back
                    return i + 1, False
    return count, False


# ----------------------------------------------------------------------------- the compliant plant
# compliant plant parameters P: h, v_c, k, c, μ, v_ε², has Coulomb (0/1), the surface (6), D (n), F_c (n)
_K_SURF = 7


def compliant_params(h: float, vc: float, k: float, c: float, mu: float, v_eps2: float, sp: np.ndarray,
                     D: np.ndarray, Fc: np.ndarray | None) -> np.ndarray:
    """The packed parameters of :func:`compliant_rk4` (``Fc`` None: no joint Coulomb friction)."""
    n = D.size
    return np.concatenate([[h, vc, k, c, mu, v_eps2, 0.0 if Fc is None else 1.0], sp, D,
                           np.zeros(n) if Fc is None else Fc]).astype(float)


@njit
def _contact(P, x0, x1, x2, xd0, xd1, xd2, W, ig):
    """The compliant contact law of ``CompliantContactPlant.contact_force`` (m = 1) at x moving at ẋ:
    returns (λ, ψ, F_s) with ∇ψ left in W[ig:ig+3]. λ = max(0, −kψ − cψ̇) while ψ < 0, else 0;
    F_s = ∇ψ λ − μλ v_t/√(‖v_t‖² + v_ε²), v_t = ẋ − ∇ψ ψ̇/‖∇ψ‖²."""
    psi = _psi(P, _K_SURF, x0, x1, x2, W, ig)
    if not psi < 0.0:
        return 0.0, psi, 0.0, 0.0, 0.0
    g0, g1, g2 = W[ig], W[ig + 1], W[ig + 2]
    pd = g0 * xd0 + g1 * xd1 + g2 * xd2
    lam = -P[2] * psi - P[3] * pd
    if not lam > 0.0:
        lam = 0.0
    F0, F1, F2 = g0 * lam, g1 * lam, g2 * lam
    mu = P[4]
    if mu > 0.0:
        r = pd / (g0 * g0 + g1 * g1 + g2 * g2)
        v0, v1, v2 = xd0 - g0 * r, xd1 - g1 * r, xd2 - g2 * r
        gam = mu * lam / math.sqrt(v0 * v0 + v1 * v1 + v2 * v2 + P[5])
        F0, F1, F2 = F0 - gam * v0, F1 - gam * v1, F2 - gam * v2
    return lam, psi, F0, F1, F2


@njit
def _compliant_accel(C, n, P, W, iq, iv, itau, iqdd):
    """W[iqdd:] = q̈ of the compliant plant at (q, q̇) = (W[iq:], W[iv:]) with torque W[itau:]:
    H q̈ = τ − Dq̇ − τ_c(q̇) + J_xᵀF_s − (Cq̇ + g) (one Cholesky solve; Pinocchio's path: ABA); returns ψ."""
    _, _, _, _, ox, _, _, oH, oL, oJ, _, osc, ov = _lay(n)
    ib, izero = ov + 3 * n, ov + 7 * n
    ig = osc + 18
    _kinematics(C, n, W, iq)
    _mass_matrix(C, n, W)
    for i in range(n):
        W[izero + i] = 0.0
    _rnea(C, n, W, iv, izero, ib, 1.0)  # C q̇ + g
    xd0, xd1, xd2 = _jacobians(C, n, W, iv)
    lam, psi, F0, F1, F2 = _contact(P, W[ox], W[ox + 1], W[ox + 2], xd0, xd1, xd2, W, ig)
    coul = P[6] != 0.0
    ivc = 1.0 / P[1]
    oD, oF = _K_SURF + 6, _K_SURF + 6 + n
    for i in range(n):
        vi = W[iv + i]
        t = W[itau + i] - P[oD + i] * vi
        if coul:
            t -= P[oF + i] * math.tanh(vi * ivc)
        if lam > 0.0:
            t += W[oJ + i] * F0 + W[oJ + n + i] * F1 + W[oJ + 2 * n + i] * F2
        W[iqdd + i] = t - W[ib + i]
    _cholesky(W, oH, oL, n)
    _chol_solve(W, oL, n, iqdd, iqdd)
    return psi


@njit
def compliant_rk4(q, v, tau, nsteps, contact, P, C, W, O, PH):
    """``nsteps`` RK4 steps of h = P[0] with τ held, as ``CompliantContactPlant.step`` (the same stage
    algebra), then λ, x, ψ, F_s at the new state. O (2n + 9): q, q̇, λ, x (3), ψ, F_s (3), and the
    contact flag (ψ < 0) after the last step. PH (nsteps + 1): ψ at the start of each step (stage 1)
    and at the end, for the contact events (``contact`` the flag before the first step).
    Returns the number of contact changes seen (0 for a hold interval without events)."""
    n = q.shape[0]
    _, _, _, _, ox, _, _, _, _, _, _, osc, ov = _lay(n)
    iq, iv, it, iqs, ivs = ov + 8 * n, ov + 9 * n, ov + 10 * n, ov + 11 * n, ov + 12 * n
    i1, i2, i3, i4 = ov + 13 * n, ov + 14 * n, ov + 15 * n, ov + 16 * n
    iv2 = ov + 17 * n
    for i in range(n):
        W[iq + i] = q[i]
        W[iv + i] = v[i]
        W[it + i] = tau[i]
    h = P[0]
    h2, h6 = 0.5 * h, h / 6.0
    changes = 0
    for s in range(nsteps):
        psi = _compliant_accel(C, n, P, W, iq, iv, it, i1)
        PH[s] = psi
        if s and (psi < 0.0) != contact:
            contact = psi < 0.0
            changes += 1
        for i in range(n):
            W[ivs + i] = W[iv + i] + h2 * W[i1 + i]  # v2
            W[iv2 + i] = W[ivs + i]
            W[iqs + i] = W[iq + i] + h2 * W[iv + i]
        _compliant_accel(C, n, P, W, iqs, ivs, it, i2)
        for i in range(n):
            W[iqs + i] = W[iq + i] + h2 * W[iv2 + i]  # q + h/2 v2
            W[ivs + i] = W[iv + i] + h2 * W[i2 + i]  # v3
        _compliant_accel(C, n, P, W, iqs, ivs, it, i3)
        for i in range(n):
            v3 = W[ivs + i]
            W[iqs + i] = W[iq + i] + h * v3  # q + h v3
            W[ivs + i] = W[iv + i] + h * W[i3 + i]  # v4
            W[i4 + i] = v3  # v3 kept for the q update (i4 is written by the stage below after use)
        for i in range(n):  # q ← q + h/6 (v + v4 + 2(v2 + v3)) needs v3: fold it in before stage 4 overwrites
            W[iq + i] = W[iq + i] + h6 * (W[iv + i] + W[ivs + i] + 2.0 * (W[iv2 + i] + W[i4 + i]))
        _compliant_accel(C, n, P, W, iqs, ivs, it, i4)
        for i in range(n):
            W[iv + i] = W[iv + i] + h6 * (W[i1 + i] + W[i4 + i] + 2.0 * (W[i2 + i] + W[i3 + i]))
    # the state after the steps: λ, ψ, F_s (CompliantContactPlant._evaluate)
    _kinematics(C, n, W, iq)
    xd0, xd1, xd2 = _jacobians(C, n, W, iv)
    ig = osc + 18
    lam, psi, F0, F1, F2 = _contact(P, W[ox], W[ox + 1], W[ox + 2], xd0, xd1, xd2, W, ig)
    PH[nsteps] = psi
    if (psi < 0.0) != contact:
        changes += 1
    for i in range(n):
        O[i] = W[iq + i]
        O[n + i] = W[iv + i]
    O[2 * n] = lam
    for k in range(3):
        O[2 * n + 1 + k] = W[ox + k]
    O[2 * n + 4] = psi
    O[2 * n + 5], O[2 * n + 6], O[2 * n + 7] = F0, F1, F2
    O[2 * n + 8] = 1.0 if psi < 0.0 else 0.0
    return changes


# ============================================================================= m ≥ 2 constraints
# (issue 25) The rigid plant and the paper's controller with m constraint rows ψ_1 … ψ_m — a
# PlaneSet: a groove or an edge (m = 2), a corner (m = 3) — and whole samples of the loop for them.
# Everything above is m = 1 (or m = 0) and stays as it is; this section only adds. The rows of the
# surface are packed 6 floats each as in :func:`surface_params` (each row a plane, kind 0, or a
# sphere, kind 1, evaluated by :func:`_psi`); the m-sized intermediates live in a tail of the
# workspace after the n-vector slots (:func:`_mlay`), so the m = 1 layout is untouched.
#
# The algebra is that of the general (any m) branch of the Python path, operation for operation where
# it can be: the controller as :meth:`forcectl.control.hybrid_law.HybridLaw.evaluate` with the observer
# update (26) of ``HybridObserverController.update`` — Q and Q̇ never formed: with e = b − J_φa,
# q̇_r = a + J⁺e (9) and q̈̂_r = u + J̇⁺[q̇_o]e + J⁺(c − J_φu − J̇_φa) (19) expanded with Q = I − J⁺J_φ,
# Q̇ = −(J̇⁺J_φ + J⁺J̇_φ), J⁺ = J_φᵀA⁻¹, J̇⁺e = J̇_φᵀA⁻¹e − J⁺ȦA⁻¹e, A = J_φJ_φᵀ, Ȧ = J̇_φJ_φᵀ + J_φJ̇_φᵀ;
# τ (22) with the force term −J_φᵀ(λ_d − k_fΔF) summed over the rows (one λ_i per row) — and the plant
# as ``RigidContactPlant._accel``'s KKT system with m multipliers. A⁻¹ and (J_φH⁻¹J_φᵀ)⁻¹ are applied
# by Cholesky solves (NumPy's ``inv`` and Pinocchio's KKT solve on the Python path): the compiled
# numbers equal the Python path's to round-off, not bit for bit (tests/test_compiled_m2.py).

__all__ += ["surface_params_m", "workspace_m", "plant_params_m", "plant_rk4_m", "plant_accel_m",
            "observer_params_m", "observer_step_m", "force_terms", "loop_samples_m", "sample_state_size_m",
            "plant_output_size_m"]


def surface_params_m(surface: Any) -> np.ndarray | None:
    """The rows of a :class:`~forcectl.task.surfaces.PlaneSet`, 6 floats each as :func:`surface_params`
    packs a plane (0, ∇ψ_i, ψ_i(0), 0), m rows in one flat array; None for any other surface."""
    from forcectl.task.surfaces import PlaneSet

    if not isinstance(surface, PlaneSet):
        return None
    m = int(surface.m)
    G = np.asarray(surface.gradient(np.zeros(3)), dtype=float).reshape(m, 3)
    psi0 = np.asarray(surface.value(np.zeros(3)), dtype=float).reshape(m)
    out = np.zeros(6 * m)
    for i in range(m):
        out[6 * i:6 * i + 6] = (0.0, G[i, 0], G[i, 1], G[i, 2], psi0[i], 0.0)
    return out


def workspace_m(n: int, m: int) -> np.ndarray:
    """A workspace for the m-row kernels of an n-joint chain: :func:`workspace`'s and the tail of :func:`_mlay`."""
    return np.zeros(33 * n + 3 + 2 * n * n + 6 * n + 40 + _NVEC * n + 21 * m + 3 * m * n + 3 * m * m)


@njit
def _mlay(n, m):
    """Offsets of the m-row tail of the workspace (after the n-vector slots of :func:`_lay`): per row its
    ∇ψ_i (3) and ∇²ψ_i (9) (12 floats a row), ψ (m), J_φ, J̇_φ and H⁻¹J_φᵀ (m×n, row-major: row i is
    J_φ's row i, resp. H⁻¹ times it), an m×m matrix, its Cholesky factor, a second m×m matrix, then
    eight m-vectors."""
    o = _lay(n)[12] + _NVEC * n
    iGH = o
    ipsi = iGH + 12 * m
    iJ = ipsi + m
    iJd = iJ + m * n
    iHJ = iJd + m * n
    iA = iHJ + m * n
    iLA = iA + m * m
    iAd = iLA + m * m
    ivm = iAd + m * m
    return iGH, ipsi, iJ, iJd, iHJ, iA, iLA, iAd, ivm


@njit
def _rows(S, s0, m, n, W, x0, x1, x2, xd0, xd1, xd2, iGH, ipsi, iJ, iJd, curv):
    """ψ_i, ∇ψ_i, ∇²ψ_i of the m rows S[s0 + 6i:] at x, and J_φ = ∇ψᵀJ_x (row i: ∇ψ_iᵀJ_x); with
    ``curv`` also J̇_φ[w] (row i: ∇ψ_iᵀJ̇_x[w] + (∇²ψ_i ẋ)ᵀJ_x, ẋ = J_x w), J_x and J̇_x as
    :func:`_jacobians` left them."""
    oJ, odJ = _lay(n)[9], _lay(n)[10]
    for r in range(m):
        g = iGH + 12 * r
        W[ipsi + r] = _psi(S, s0 + 6 * r, x0, x1, x2, W, g)
        G0, G1, G2 = W[g], W[g + 1], W[g + 2]
        h = g + 3
        Hx0 = W[h] * xd0 + W[h + 1] * xd1 + W[h + 2] * xd2
        Hx1 = W[h + 3] * xd0 + W[h + 4] * xd1 + W[h + 5] * xd2
        Hx2 = W[h + 6] * xd0 + W[h + 7] * xd1 + W[h + 8] * xd2
        for i in range(n):
            J0, J1, J2 = W[oJ + i], W[oJ + n + i], W[oJ + 2 * n + i]
            W[iJ + n * r + i] = G0 * J0 + G1 * J1 + G2 * J2
            if curv:
                W[iJd + n * r + i] = ((G0 * W[odJ + i] + G1 * W[odJ + n + i] + G2 * W[odJ + 2 * n + i])
                                      + (Hx0 * J0 + Hx1 * J1 + Hx2 * J2))


# plant parameters P (m rows): h, v_ε, α, has Coulomb (0/1), m, the rows (6m), D (n), F_c (n)
_PM_SURF = 5


def plant_params_m(h: float, veps: float, alpha: float, sp: np.ndarray, D: np.ndarray,
                   Fc: np.ndarray | None) -> np.ndarray:
    """The packed parameters of :func:`plant_rk4_m` (``sp`` of :func:`surface_params_m`; ``Fc`` None: no
    Coulomb friction)."""
    n, m = D.size, sp.size // 6
    return np.concatenate([[h, veps, alpha, 0.0 if Fc is None else 1.0, float(m)], sp, D,
                           np.zeros(n) if Fc is None else Fc]).astype(float)


def plant_output_size_m(n: int, m: int) -> int:
    """Size of :func:`plant_rk4_m`'s output: q, q̇ (n each), λ (m), x (3), ψ (m), ∇ψ (m×3), F (3)."""
    return 2 * n + 5 * m + 6


@njit
def _plant_accel_m(C, n, m, P, W, iq, iv, itau, iqdd):
    """W[iqdd:] = q̈ of the rigid plant's constrained dynamics with m rows at (q, q̇) = (W[iq:], W[iv:])
    and torque W[itau:], λ (m) left in the fifth m-vector of :func:`_mlay` (returned as its offset).
    As ``RigidContactPlant._accel`` (Pinocchio's KKT solve): a₀ = H⁻¹(τ − Dq̇ − τ_c − Cq̇ − g),
    λ = −(J_φH⁻¹J_φᵀ)⁻¹(γ_p + J_φa₀), q̈ = a₀ + H⁻¹J_φᵀλ, γ_p,i = ∇ψ_iᵀ(J̇_x q̇ + 2αẋ) + ẋᵀ∇²ψ_iẋ + α²ψ_i."""
    _, _, _, _, ox, _, _, oH, oL, oJ, odJ, _, ov = _lay(n)
    ib, ia0, izero = ov + 3 * n, ov + 4 * n, ov + 7 * n
    iGH, ipsi, iJ, iJd, iHJ, iA, iLA, _, ivm = _mlay(n, m)
    igam, ilam = ivm, ivm + 4 * m
    _kinematics(C, n, W, iq)
    _mass_matrix(C, n, W)
    for i in range(n):
        W[izero + i] = 0.0
    _rnea(C, n, W, iv, izero, ib, 1.0)  # C q̇ + g
    xd0, xd1, xd2 = _jacobians(C, n, W, iv)
    _rows(P, _PM_SURF, m, n, W, W[ox], W[ox + 1], W[ox + 2], xd0, xd1, xd2, iGH, ipsi, iJ, iJd, False)
    alpha = P[2]
    dJv0 = dJv1 = dJv2 = 0.0
    for i in range(n):
        dJv0 += W[odJ + i] * W[iv + i]
        dJv1 += W[odJ + n + i] * W[iv + i]
        dJv2 += W[odJ + 2 * n + i] * W[iv + i]
    for r in range(m):
        g = iGH + 12 * r
        gamma = alpha * alpha * W[ipsi + r]
        for k in range(3):
            dJv = dJv0 if k == 0 else (dJv1 if k == 1 else dJv2)
            xk = xd0 if k == 0 else (xd1 if k == 1 else xd2)
            h = g + 3 + 3 * k
            gamma += W[g + k] * (dJv + 2.0 * alpha * xk) + xk * (W[h] * xd0 + W[h + 1] * xd1 + W[h + 2] * xd2)
        W[igam + r] = gamma
        for i in range(n):
            W[iHJ + n * r + i] = W[iJ + n * r + i]
    coul = P[3] != 0.0
    veps = P[1]
    oD = _PM_SURF + 6 * m
    oF = oD + n
    for i in range(n):
        vi = W[iv + i]
        t = W[itau + i] - P[oD + i] * vi
        if coul:
            t -= P[oF + i] * math.tanh(vi / veps)
        W[ia0 + i] = t - W[ib + i]
    _cholesky(W, oH, oL, n)
    _chol_solve(W, oL, n, ia0, ia0)  # a₀
    for r in range(m):
        _chol_solve(W, oL, n, iHJ + n * r, iHJ + n * r)  # H⁻¹J_φᵀ, column r
    for r in range(m):
        s = 0.0
        for i in range(n):
            s += W[iJ + n * r + i] * W[ia0 + i]
        W[ilam + r] = -(W[igam + r] + s)
        for c in range(m):
            s = 0.0
            for i in range(n):
                s += W[iJ + n * r + i] * W[iHJ + n * c + i]
            W[iA + m * r + c] = s  # J_φH⁻¹J_φᵀ
    _cholesky(W, iA, iLA, m)
    _chol_solve(W, iLA, m, ilam, ilam)  # λ
    for i in range(n):
        s = W[ia0 + i]
        for r in range(m):
            s += W[iHJ + n * r + i] * W[ilam + r]
        W[iqdd + i] = s
    return ilam


@njit
def plant_rk4_m(q, v, tau, nsteps, P, C, W, O):
    """``nsteps`` RK4 steps of h = P[0] with τ held, as ``RigidContactPlant.step`` (the stage algebra
    of :func:`plant_rk4`), with m = P[4] constraint rows; then at the new state O (2n + 5m + 6): q, q̇,
    λ (m), x (3), ψ (m), ∇ψ (m rows of 3), and F = −∇ψᵀλ, the force the robot exerts on the surface."""
    n = q.shape[0]
    m = int(P[4])
    ox, ov = _lay(n)[4], _lay(n)[12]
    iGH, ipsi = _mlay(n, m)[0], _mlay(n, m)[1]
    iq, iv, it, iqs, ivs = ov + 8 * n, ov + 9 * n, ov + 10 * n, ov + 11 * n, ov + 12 * n
    i1, i2, i3, i4 = ov + 13 * n, ov + 14 * n, ov + 15 * n, ov + 16 * n
    for i in range(n):
        W[iq + i] = q[i]
        W[iv + i] = v[i]
        W[it + i] = tau[i]
    h = P[0]
    h2 = 0.5 * h
    w1, w2, wq = h / 6.0, h / 3.0, h * h / 6.0
    for _ in range(nsteps):
        _plant_accel_m(C, n, m, P, W, iq, iv, it, i1)
        for i in range(n):
            W[ivs + i] = W[iv + i] + h2 * W[i1 + i]
            W[iqs + i] = W[iq + i] + h2 * W[iv + i]
        _plant_accel_m(C, n, m, P, W, iqs, ivs, it, i2)
        for i in range(n):
            W[iqs + i] = W[iq + i] + h2 * W[ivs + i]
            W[ivs + i] = W[iv + i] + h2 * W[i2 + i]
        _plant_accel_m(C, n, m, P, W, iqs, ivs, it, i3)
        for i in range(n):
            W[iqs + i] = W[iq + i] + h * W[ivs + i]
            W[ivs + i] = W[iv + i] + h * W[i3 + i]
        _plant_accel_m(C, n, m, P, W, iqs, ivs, it, i4)
        for i in range(n):
            a1, a2, a3 = W[i1 + i], W[i2 + i], W[i3 + i]
            dv = w1 * a1 + w2 * a2 + w2 * a3 + w1 * W[i4 + i]
            dq = wq * a1 + wq * a2 + wq * a3
            W[iq + i] = W[iq + i] + h * W[iv + i] + dq
            W[iv + i] = W[iv + i] + dv
    ilam = _plant_accel_m(C, n, m, P, W, iq, iv, it, i1)
    for i in range(n):
        O[i] = W[iq + i]
        O[n + i] = W[iv + i]
    ox3, opsi, oG, oF = 2 * n + m, 2 * n + m + 3, 2 * n + 2 * m + 3, 2 * n + 5 * m + 3
    for r in range(m):
        O[2 * n + r] = W[ilam + r]
        O[opsi + r] = W[ipsi + r]
        for k in range(3):
            O[oG + 3 * r + k] = W[iGH + 12 * r + k]
    for k in range(3):
        O[ox3 + k] = W[ox + k]
        s = 0.0
        for r in range(m):
            s += W[iGH + 12 * r + k] * W[ilam + r]
        O[oF + k] = -s


@njit
def plant_accel_m(q, v, tau, P, C, W):
    """(q̈, λ, x) of the rigid plant's constrained dynamics with m = P[4] rows at (q, q̇) with torque τ."""
    n = q.shape[0]
    m = int(P[4])
    ov = _lay(n)[12]
    for i in range(n):
        W[ov + 8 * n + i] = q[i]
        W[ov + 9 * n + i] = v[i]
        W[ov + 10 * n + i] = tau[i]
    ilam = _plant_accel_m(C, n, m, P, W, ov + 8 * n, ov + 9 * n, ov + 10 * n, ov + 13 * n)
    ox = _lay(n)[4]
    return W[ov + 13 * n:ov + 14 * n].copy(), W[ilam:ilam + m].copy(), W[ox:ox + 3].copy()


# controller parameters P (m rows): T, k_d, k_f, β, m, the rows (6m), ξ (m), Λ, Λ + k_d, k_dΛ, K_R, D (n each)
_QM_SURF = 5


def observer_params_m(T: float, k_d: float, k_f: float, beta: float, sp: np.ndarray, xi: np.ndarray,
                      Lam: np.ndarray, Lkd: np.ndarray, kdLam: np.ndarray, KR: np.ndarray,
                      D: np.ndarray) -> np.ndarray:
    """The packed parameters of :func:`observer_step_m` (``sp`` of :func:`surface_params_m`, ξ of size m)."""
    m = sp.size // 6
    return np.concatenate([[T, k_d, k_f, beta, float(m)], sp, xi, Lam, Lkd, kdLam, KR, D]).astype(float)


@njit
def observer_step_m(q, qh, vo, q_d, qdot_d, qddot_d, f_meas, lam_d, dF, P, C, W, O, M):
    """One whole sample of the paper's controller with m = P[4] constraint rows, (6)–(26), as the
    general branch of ``HybridObserverController.update`` (``HybridLaw.evaluate`` and (26)).

    Rows of O (8×n) as :func:`observer_step_m1`: z, q̇̂, q̇_o, q̇_r, q̈̂_r, τ, and q̂, v_o of the next sample.
    M (2m + mn): Δλ = λ_meas − λ_d, ΔF + TΔλ (the next ΔF, (11)), J_φ (m×n, row-major). With
    a = q̇_d − Λ(q̂ − q_d), u = q̈_d − Λ(q̇̂ − q̇_d), b = ξΔF − βφ, e = b − J_φa, c = ξΔλ − βJ_φq̇_o:
    q̇_r = a + J_φᵀA⁻¹e, q̈̂_r = u + J̇_φᵀA⁻¹e + J_φᵀA⁻¹(c − J_φu − J̇_φa − ȦA⁻¹e),
    τ = H q̈̂_r + C(q, q̇_r)q̇_r + g + Dq̇_r − K_R(q̇_o − q̇_r) − Σ_i J_φ,iᵀ(λ_d,i − k_fΔF_i),
    d/dt v_o = q̈̂_r + k_dΛz + H⁻¹J_φᵀ(Δλ + k_fΔF).
    """
    n = q.shape[0]
    m = int(P[4])
    T, kd, kf, beta = P[0], P[1], P[2], P[3]
    oxi = _QM_SURF + 6 * m
    oL_, oLkd, okdL, oKR, oD = oxi + m, oxi + m + n, oxi + m + 2 * n, oxi + m + 3 * n, oxi + m + 4 * n
    _, _, _, _, ox, _, _, oH, oL, _, _, _, ov = _lay(n)
    iq, iqo, ia, iu = ov + 8 * n, ov + 9 * n, ov + 10 * n, ov + 11 * n
    iqr, iqdr, itau, irhs = ov + 14 * n, ov + 15 * n, ov + 16 * n, ov + 17 * n
    iGH, ipsi, iJ, iJd, _, iA, iLA, iAd, ivm = _mlay(n, m)
    iAe, iw = ivm, ivm + m
    for i in range(n):
        z = q[i] - qh[i]
        qdh = vo[i] + P[oLkd + i] * z
        qdo = vo[i] + kd * z
        O[0, i] = z
        O[1, i] = qdh
        O[2, i] = qdo
        W[iq + i] = q[i]
        W[iqo + i] = qdo
        W[ia + i] = qdot_d[i] - P[oL_ + i] * (qh[i] - q_d[i])
        W[iu + i] = qddot_d[i] - P[oL_ + i] * (qdh - qdot_d[i])
    _kinematics(C, n, W, iq)
    xd0, xd1, xd2 = _jacobians(C, n, W, iqo)  # ẋ = J_x q̇_o
    _rows(P, _QM_SURF, m, n, W, W[ox], W[ox + 1], W[ox + 2], xd0, xd1, xd2, iGH, ipsi, iJ, iJd, True)
    for r in range(m):  # A = J_φJ_φᵀ, Ȧ = J̇_φJ_φᵀ + J_φJ̇_φᵀ
        for c in range(m):
            s = 0.0
            d1 = 0.0
            d2 = 0.0
            for i in range(n):
                s += W[iJ + n * r + i] * W[iJ + n * c + i]
                d1 += W[iJd + n * r + i] * W[iJ + n * c + i]
                d2 += W[iJ + n * r + i] * W[iJd + n * c + i]
            W[iA + m * r + c] = s
            W[iAd + m * r + c] = d1 + d2
    for r in range(m):
        dl = f_meas[r] - lam_d[r]
        M[r] = dl
        ja = 0.0
        for i in range(n):
            ja += W[iJ + n * r + i] * W[ia + i]
        W[iAe + r] = (P[oxi + r] * dF[r] - beta * W[ipsi + r]) - ja  # e = b − J_φa
    _cholesky(W, iA, iLA, m)
    _chol_solve(W, iLA, m, iAe, iAe)  # A⁻¹e
    for r in range(m):
        jqo = ju = jda = ade = 0.0
        for i in range(n):
            j = W[iJ + n * r + i]
            jqo += j * W[iqo + i]
            ju += j * W[iu + i]
            jda += W[iJd + n * r + i] * W[ia + i]
        for c in range(m):
            ade += W[iAd + m * r + c] * W[iAe + c]
        W[iw + r] = (P[oxi + r] * M[r] - beta * jqo) - ju - jda - ade  # c − J_φu − J̇_φa − ȦA⁻¹e
    _chol_solve(W, iLA, m, iw, iw)
    for i in range(n):
        qr = W[ia + i]
        qdr = W[iu + i]
        for r in range(m):
            qr += W[iJ + n * r + i] * W[iAe + r]
            qdr += W[iJd + n * r + i] * W[iAe + r] + W[iJ + n * r + i] * W[iw + r]
        W[iqr + i] = qr
        W[iqdr + i] = qdr
    _rnea(C, n, W, iqr, iqdr, itau, 1.0)
    for i in range(n):
        qr = W[iqr + i]
        fj = 0.0
        ff = 0.0
        for r in range(m):
            j = W[iJ + n * r + i]
            fj += j * (lam_d[r] - kf * dF[r])
            ff += j * (M[r] + kf * dF[r])
        O[3, i] = qr
        O[4, i] = W[iqdr + i]
        O[5, i] = W[itau + i] + P[oD + i] * qr - P[oKR + i] * (W[iqo + i] - qr) - fj  # (22)
        W[irhs + i] = ff  # J_φᵀ(Δλ + k_fΔF)
    _mass_matrix(C, n, W)
    _cholesky(W, oH, oL, n)
    _chol_solve(W, oL, n, irhs, irhs)
    for i in range(n):
        vo_dot = W[iqdr + i] + P[okdL + i] * O[0, i] + W[irhs + i]  # (26)
        O[6, i] = qh[i] + T * O[1, i]
        O[7, i] = vo[i] + T * vo_dot
    for r in range(m):
        M[m + r] = dF[r] + T * M[r]  # ΔF ← ΔF + TΔλ (11)
        for i in range(n):
            M[2 * m + n * r + i] = W[iJ + n * r + i]


@njit
def force_terms(dF, xi):
    """(ΔFᵀξΔF, ΔFᵀΔF), summed row by row: the force terms of V (37) and ‖x‖ (32) for m rows."""
    a = 0.0
    b = 0.0
    for r in range(dF.shape[0]):
        a += dF[r] * (xi[r] * dF[r])
        b += dF[r] * dF[r]
    return a, b


# ----------------------------------------------------------------------------- whole samples, m rows
#: layout of the sample state S of :func:`loop_samples_m` (n joints, m rows): q̂, v_o (n each), ΔF (m), the
#: plant's time, its separation flag (0/1), the events recorded, the applied τ (n), Δλ, the ΔF and λ_d used
#: at the last sample (m each), J_φ (m×n)
def sample_state_size_m(n: int, m: int) -> int:
    return 3 * n + 4 * m + 3 + m * n


@njit
def _smlay(n, m):
    idF = 2 * n
    itp = idF + m
    itau = itp + 3
    idl = itau + n
    return idF, itp, itp + 1, itp + 2, itau, idl, idl + m, idl + 2 * m, idl + 3 * m


@njit
def loop_samples_m(k0, count, row0, t_start, T, nsteps, h, lyap, R, S, PS, Oc, Mc, Pc, Cc, Wc, Pp, Cp, Wp, Op,
                   inv, EV, xi, Lt, Lq, Lqd, Lqhat, Lqdot, Lqdoto, Lx, Lxd, Llam, Llamd, Lphi, Ltau, Llamm, LF,
                   Lqm, LV, Lnx, cm, ACT, SAT):
    """Samples k0 … k0 + count − 1 of :func:`forcectl.sim.loop.simulate` with m = Pp[4] ≥ 2 constraint
    rows: the paper's controller with the m rows (``cm`` = m, :func:`observer_step_m`) or in free motion
    (``cm`` 0, :func:`observer_step_m0`), the rigid plant (:func:`plant_rk4_m`), ideal measurements
    (q and λ of the plant), the actuators' saturation (limits ACT, none when empty). Per sample, in the
    sample loop's order and with its operations: the update, the actuators (``ActuatorModel.apply``, SAT
    row i flags the saturated joints), the Lyapunov terms (``HybridObserverController.lyapunov``), the log
    row (buffer row row0 + i), the divergence screen (``loop._Screen``: |value|·inv ≤ 1 for the commanded
    τ, q̇, λ, φ, q̇_o, z) and the plant's hold interval with the applied τ (its λ sign changes in EV:
    t, any λ_i < 0, λ).

    PS (the plant's state, as :func:`plant_rk4_m` leaves it): q, q̇, λ, x, ψ, ∇ψ, F. R rows: q_d, q̇_d, q̈_d,
    λ_d (the controller's), q_d, x_d, λ_d (the log's). Returns (samples done, failed) as :func:`loop_samples`.
    """
    n = Oc.shape[1]
    m = int(Pp[4])
    idF, itp, isep, inev, itau, idl, idFu, ilamd, iJ = _smlay(n, m)
    ox, opsi, oF = 2 * n + m, 2 * n + m + 3, 2 * n + 5 * m + 3
    rl, rq, rx, rld = 3 * n, 3 * n + m, 4 * n + m, 4 * n + m + 3
    sat_model = ACT.shape[0] > 0
    qm = np.empty(n)
    qh0 = np.empty(n)
    vv = np.empty(n)
    ta = np.empty(n)
    fm = np.empty(m)
    dFu = np.empty(m)
    cap = EV.shape[0]
    for i in range(count):
        k = k0 + i
        b = row0 + i
        t = t_start + k * T
        # the measurement (the plant's own: q and λ)
        for a in range(n):
            qm[a] = PS[a]
            qh0[a] = S[a]
            vv[a] = S[n + a]
        for r in range(m):
            fm[r] = PS[2 * n + r]
        # the controller update (HybridObserverController._update_compiled_m / _update_compiled_m0)
        if cm > 0:
            for r in range(m):
                dFu[r] = S[idF + r]
            observer_step_m(qm, qh0, vv, R[i, 0:n], R[i, n:2 * n], R[i, 2 * n:3 * n], fm, R[i, rl:rl + m], dFu,
                            Pc, Cc, Wc, Oc, Mc)
            for r in range(m):
                S[idl + r] = Mc[r]
                S[idFu + r] = dFu[r]
                S[ilamd + r] = R[i, rl + r]
                S[idF + r] = Mc[m + r]
            for a in range(m * n):
                S[iJ + a] = Mc[2 * m + a]
        else:
            observer_step_m0(qm, qh0, vv, R[i, 0:n], R[i, n:2 * n], R[i, 2 * n:3 * n], Pc, Cc, Wc, Oc)
        for a in range(n):
            S[a] = Oc[6, a]
            S[n + a] = Oc[7, a]
        # the actuators (ActuatorModel.apply): τ clipped to ±τ_max when a joint saturates
        for a in range(n):
            ta[a] = Oc[5, a]
        if sat_model:
            for a in range(n):
                lim = ACT[a]
                v = ta[a]
                if abs(v) > lim:
                    SAT[i, a] = 1.0
                    ta[a] = lim if v > lim else -lim
                else:
                    SAT[i, a] = 0.0
        # Lyapunov terms with the plant's true q̇ (HybridObserverController.lyapunov)
        if lyap:
            Es, Er, ss = kinetic_energies(PS[0:n], PS[n:2 * n], Oc[3], Oc[2], Cc, Wc)
            if cm > 0:
                fx, ff = force_terms(dFu, xi)
            else:
                fx = ff = 0.0
            V = Es + Er + 0.5 * fx
            nx = math.sqrt(ss + ff)
        else:
            V = nx = math.nan
        # the log row (loop._Log.write)
        Lt[b] = t
        for a in range(n):
            Lq[b, a] = PS[a]
            Lqd[b, a] = R[i, rq + a]
            Lqhat[b, a] = qh0[a]
            Lqdot[b, a] = PS[n + a]
            Lqdoto[b, a] = Oc[2, a]
            Ltau[b, a] = ta[a]
            Lqm[b, a] = qm[a]
        for c in range(3):
            Lx[b, c] = PS[ox + c]
            Lxd[b, c] = R[i, rx + c]
            LF[b, c] = PS[oF + c]
        for r in range(m):
            Llam[b, r] = PS[2 * n + r]
            Llamd[b, r] = R[i, rld + r]
            Lphi[b, r] = PS[opsi + r]
            Llamm[b, r] = fm[r]
        LV[b] = V
        Lnx[b] = nx
        # the divergence screen (loop._Screen.passes): τ, q̇, λ, φ, q̇_o, z
        ok = True
        for a in range(n):
            if not (abs(Oc[5, a]) * inv[a] <= 1.0 and abs(PS[n + a]) * inv[n + a] <= 1.0
                    and abs(Oc[2, a]) * inv[2 * n + 2 * m + a] <= 1.0 and abs(Oc[0, a]) * inv[3 * n + 2 * m + a] <= 1.0):
                ok = False
        for r in range(m):
            if not (abs(PS[2 * n + r]) * inv[2 * n + r] <= 1.0 and abs(PS[opsi + r]) * inv[2 * n + m + r] <= 1.0):
                ok = False
        if not ok:
            return i, True
        # the plant's hold interval with the applied τ
        for a in range(n):
            S[itau + a] = ta[a]
        t0 = S[itp]
        plant_rk4_m(PS[0:n], PS[n:2 * n], ta, nsteps, Pp, Cp, Wp, Op)
        for a in range(2 * n + 5 * m + 6):
            PS[a] = Op[a]
        S[itp] = t0 + nsteps * h
        neg = False
        for r in range(m):
            if PS[2 * n + r] < 0.0:
                neg = True
        sep = S[isep] != 0.0
        if neg != sep:
            e = int(S[inev])
            EV[e, 0] = S[itp]
            EV[e, 1] = 1.0 if neg else 0.0
            for r in range(m):
                EV[e, 2 + r] = PS[2 * n + r]
            S[inev] = e + 1
            S[isep] = 1.0 if neg else 0.0
            if e + 1 == cap:  # the event buffer is full: hand back
                return i + 1, False
    return count, False
# ============================================================================= end of the m ≥ 2 section


# ============================================================================= the adaptive controller's update
# (issue 25: :meth:`forcectl.control.adaptive.AdaptiveHybridObserverController.update` after the inner law: the
# friction and learnt-model correction, the force-free map P, the contact-friction column, the adaptation
# signal Qŝ with its dead zone, the μ̂ and θ̂ steps, the projection Π and the inertias of θ̂ for the inner
# kernel.) Pinocchio's regressor, H⁻¹(q), J_x and x, NumPy's tanh (its own SIMD implementation, not libm's)
# and the surface's gradient stay in Python and come in as arrays. Every other operation is the NumPy
# path's, in the order NumPy's kernels evaluate it, so that for n ≤ 3 joints the numbers are the same bit
# for bit (tests/test_compiled_adaptive.py), as measured of the BLAS and einsum NumPy calls:
#
# * a dot product of fewer than 16 terms (``ddot``; ``A @ x`` with one row, ``Aᵀ @ x`` of a C-ordered A,
#   ``(n, 1) @ (1,)``): a plain left-to-right sum from 0 (:func:`_ad_dot`);
# * ``A @ x`` of a C-ordered A with 2 or 3 rows (``dgemv_t`` of OpenBLAS's Haswell/Zen kernels): the first
#   k − k mod 4 terms in two SSE2 lanes (even and odd terms, two rows at a time) or in four partial sums
#   (one row), then the last k mod 4 terms with fused multiply-adds (:func:`_ad_gemv_rows`); with 4 or
#   more rows (and ``Yᵀŝ`` for n ≥ 4) OpenBLAS uses AVX2 kernels whose order is not reproduced here: a
#   plain sum, equal to round-off;
# * ``einsum("nij,nj->ni")`` (SSE2, two lanes, four vectors per step taken last to first, no FMA) and
#   ``einsum("nij,nj,nkj->nik")`` (a left-to-right sum of (a·b)·c), :func:`_ad_einsum2`;
# * ``np.linalg.solve`` of a 1 × 1 system: b / a; ``np.linalg.eigh``: the same LAPACK routine (Numba's);
# * ``pin.Inertia.FromDynamicParameters`` (for the inner kernel's packed chain): :func:`_ad_inertia`.

if _AVAILABLE:  # pragma: no cover - exercised by whichever environment runs the tests
    from llvmlite import ir as _ir
    from numba.core import types as _nbt
    from numba.extending import intrinsic as _intrinsic

    @_intrinsic
    def _fma(typingctx, a, b, c):
        """a·b + c rounded once (LLVM's ``llvm.fma.f64``): what the FMA instructions of a BLAS kernel compute."""
        sig = _nbt.float64(_nbt.float64, _nbt.float64, _nbt.float64)

        def codegen(context, builder, signature, args):
            d = _ir.DoubleType()
            f = builder.module.declare_intrinsic("llvm.fma", [d], _ir.FunctionType(d, [d, d, d]))
            return builder.call(f, args)

        return sig, codegen
else:
    def _fma(a, b, c):  # type: ignore[no-redef]  # never called: without Numba the adaptive path is NumPy's
        return a * b + c

__all__ += ["ADAPTIVE_FORCE_COMPONENT", "adaptive_params", "adaptive_update"]

#: force_component codes of :func:`adaptive_params`
ADAPTIVE_FORCE_COMPONENT = {"removed": 0, "friction_removed": 1, "inertial_removed": 2, "kept": 3}


def adaptive_params(T: float, dead_zone: float, gamma_contact: float, contact_max: float, contact_velocity: float,
                    force_component: str, tangential: bool, learns_model: bool, n_rigid: int, theta0: np.ndarray,
                    G_inertial: np.ndarray, G_joint: np.ndarray, D0: np.ndarray, eig_lo: np.ndarray,
                    eig_hi: np.ndarray, joint_max: np.ndarray) -> np.ndarray:
    """The constants of :func:`adaptive_update` in one array (one argument to unbox per call): T, δ, γ_μ, μ_max,
    v_ε², the force_component code, Q on (1/0), θ̂ adapts (1/0), the number of rigid-body entries of θ; then
    θ₀ (13n), Γ's inertial blocks (n × 10 × 10), its joint gains (3), D₀, e_lo, e_hi (n each) and the boxes'
    upper bounds (n × 3), offsets in :func:`_ad_lay`."""
    head = [T, dead_zone, gamma_contact, contact_max, contact_velocity ** 2, float(ADAPTIVE_FORCE_COMPONENT[force_component]),
            float(tangential), float(learns_model), float(n_rigid)]
    return np.concatenate([np.array(head), theta0, np.ascontiguousarray(G_inertial).reshape(-1), G_joint, D0, eig_lo,
                           eig_hi, np.ascontiguousarray(joint_max).reshape(-1)]).astype(float)


@njit
def _ad_lay(n):
    """Offsets in the constants of :func:`adaptive_params`: θ₀, Γ_inertial, Γ_joint, D₀, e_lo, e_hi, the boxes."""
    o0 = 9
    og = o0 + 13 * n
    oj = og + 100 * n
    od = oj + 3
    return o0, og, oj, od, od + n, od + 2 * n, od + 3 * n


@njit
def _ad_dot(a, oa, b, ob, k):
    """Σ a[oa+i] b[ob+i], i < k, left to right from 0 (OpenBLAS's ``ddot`` below 16 terms)."""
    s = 0.0
    for i in range(k):
        s += a[oa + i] * b[ob + i]
    return s


@njit
def _ad_gemv_rows(A, oa, lda, nr, x, ox, k, y, oy):
    """y[oy+r] = Σ_j A[oa + r lda + j] x[ox+j] (r < nr, j < k): ``A @ x`` of a C-ordered A, in the order of
    OpenBLAS's ``dgemv_t`` when nr ≤ 3 (module comment above); a plain sum for nr ≥ 4."""
    if nr > 3:
        for r in range(nr):
            y[oy + r] = _ad_dot(A, oa + r * lda, x, ox, k)
        return
    m3 = k & 3
    m2 = k - m3
    r0 = 0
    if nr & 2:  # dgemv_kernel_4x2: two rows, lanes of the even and odd terms
        for r in range(2):
            a = oa + r * lda
            l0 = 0.0
            l1 = 0.0
            for i in range(0, m2, 4):
                l0 += A[a + i] * x[ox + i]
                l1 += A[a + i + 1] * x[ox + i + 1]
                l0 += A[a + i + 2] * x[ox + i + 2]
                l1 += A[a + i + 3] * x[ox + i + 3]
            y[oy + r] = l0 + l1
        r0 = 2
    if nr & 1:  # dgemv_kernel_4x1: one row, four partial sums
        a = oa + r0 * lda
        a0 = 0.0
        a1 = 0.0
        b0 = 0.0
        b1 = 0.0
        for i in range(0, m2, 4):
            a0 += A[a + i] * x[ox + i]
            a1 += A[a + i + 1] * x[ox + i + 1]
            b0 += A[a + i + 2] * x[ox + i + 2]
            b1 += A[a + i + 3] * x[ox + i + 3]
        y[oy + r0] = (a0 + b0) + (a1 + b1)
    for r in range(nr):  # the last k mod 4 terms (compiled C with FMA contraction)
        a = oa + r * lda + m2
        xo = ox + m2
        if m3 == 3:
            y[oy + r] += _fma(A[a + 2], x[xo + 2], _fma(A[a], x[xo], A[a + 1] * x[xo + 1]))
        elif m3 == 2:
            y[oy + r] += _fma(A[a], x[xo], A[a + 1] * x[xo + 1])
        elif m3 == 1:
            y[oy + r] = _fma(A[a], x[xo], y[oy + r])


@njit
def _ad_einsum2(G, og, g, ogv, k):
    """Σ_j G[og + j] g[ogv + j], j < k, as NumPy's ``einsum`` sums a contiguous pair into a scalar output:
    two lanes (even, odd terms), four pairs of terms per step added last to first, then lane 0 + lane 1."""
    l0 = 0.0
    l1 = 0.0
    c = k
    p = 0
    while c >= 8:
        for blk in range(3, -1, -1):
            l0 = G[og + p + 2 * blk] * g[ogv + p + 2 * blk] + l0
            l1 = G[og + p + 2 * blk + 1] * g[ogv + p + 2 * blk + 1] + l1
        c -= 8
        p += 8
    while c > 0:
        l0 = G[og + p] * g[ogv + p] + l0
        if c > 1:
            l1 = G[og + p + 1] * g[ogv + p + 1] + l1
        else:
            l1 = 0.0 * 0.0 + l1
        c -= 2
        p += 2
    return 0.0 + (l0 + l1)


@njit
def _ad_force_free(Minv, J, n, A, HJ, x, out):
    """out = x − J_φᵀ (HJᵀx) / A with HJ = H⁻¹J_φᵀ, A = J_φH⁻¹J_φᵀ (m = 1): ``force_free_map``'s map."""
    s = _ad_dot(HJ, 0, x, 0, n) / A
    for i in range(n):
        out[i] = x[i] - J[i] * s


@njit
def _ad_inertia(th, o, C, cm, ccom, cIc, i):
    """``pin.Inertia.FromDynamicParameters(th[o:o+10])`` (mass, lever c = h/m, I_c = I_o − m(‖c‖²1 − ccᵀ)) into
    body i of the packed chain C, in Pinocchio's operation order."""
    m = th[o]
    x = th[o + 1] / m
    y = th[o + 2] / m
    z = th[o + 3] / m
    ixx = th[o + 4] - m * (y * y + z * z)
    ixy = th[o + 5] + m * x * y
    iyy = th[o + 6] - m * (x * x + z * z)
    ixz = th[o + 7] + m * x * z
    iyz = th[o + 8] + m * y * z
    izz = th[o + 9] - m * (x * x + y * y)
    C[cm + i] = m
    C[ccom + 3 * i] = x
    C[ccom + 3 * i + 1] = y
    C[ccom + 3 * i + 2] = z
    b = cIc + 9 * i
    C[b], C[b + 1], C[b + 2] = ixx, ixy, ixz
    C[b + 3], C[b + 4], C[b + 5] = ixy, iyy, iyz
    C[b + 6], C[b + 7], C[b + 8] = ixz, iyz, izz


@njit
def _ad_inside(J, a, b):
    """True when every eigenvalue of the symmetric 4 × 4 J lies in (a, b): J − a1 and b1 − J both have a Cholesky
    factorisation with positive pivots (no eigen-decomposition needed then)."""
    L = np.empty((4, 4))
    for sgn in (1.0, -1.0):
        c = a if sgn > 0 else b
        for i in range(4):
            for j in range(i + 1):
                s = sgn * (J[i, j] - (c if i == j else 0.0))
                for k in range(j):
                    s -= L[i, k] * L[j, k]
                if i == j:
                    if not s > 0.0:
                        return False
                    L[i, i] = math.sqrt(s)
                else:
                    L[i, j] = s / L[j, j]
    return True


@njit
def _ad_project(th, n, K, olo, ohi, omax):
    """Π of :meth:`forcectl.control.adaptive.ParameterModel.project`, in place: each body's pseudo-inertia
    eigenvalues clipped into [e_lo, e_hi] (J ← V diag(w_c) Vᵀ when one moved), the joint coefficients into
    their boxes [0, max]."""
    J = np.empty((4, 4))
    for b in range(n):
        o = 10 * b
        ixx, ixy, iyy, ixz, iyz, izz = th[o + 4], th[o + 5], th[o + 6], th[o + 7], th[o + 8], th[o + 9]
        h = 0.5 * ((ixx + iyy) + izz)
        J[0, 0] = h * 1.0 - ixx
        J[1, 1] = h * 1.0 - iyy
        J[2, 2] = h * 1.0 - izz
        J[0, 1] = J[1, 0] = h * 0.0 - ixy
        J[0, 2] = J[2, 0] = h * 0.0 - ixz
        J[1, 2] = J[2, 1] = h * 0.0 - iyz
        for a in range(3):
            J[a, 3] = J[3, a] = th[o + 1 + a]
        J[3, 3] = th[o]
        # a body well inside its bounds is not moved (LAPACK's eigenvalues are within ~1e-15 ‖J‖ of the exact
        # ones, the margin is 1e-9 e_hi): skip its eigen-decomposition, the one costly step here
        lo, hi = K[olo + b], K[ohi + b]
        eps = 1e-9 * hi
        if _ad_inside(J, lo + eps, hi - eps):
            continue
        w, V = np.linalg.eigh(J)
        moved = False
        wc = np.empty(4)
        for j in range(4):
            v = w[j]
            if v < lo:  # noqa: PLR1730  (np.clip's max-then-min, NaN kept)
                v = lo
            if v > hi:  # noqa: PLR1730  (np.clip's max-then-min, NaN kept)
                v = hi
            wc[j] = v
            if v != w[j]:
                moved = True
        if moved:  # J_c = V diag(w_c) Vᵀ (einsum "nij,nj,nkj->nik"), then from_pseudo_inertia
            Jc = np.empty((4, 4))
            for i in range(4):
                for k in range(4):
                    s = 0.0
                    for j in range(4):
                        s += V[i, j] * wc[j] * V[k, j]
                    Jc[i, k] = s + 0.0
            trS = (Jc[0, 0] + Jc[1, 1]) + Jc[2, 2]
            th[o] = Jc[3, 3]
            for a in range(3):
                th[o + 1 + a] = Jc[a, 3]
            th[o + 4] = trS * 1.0 - Jc[0, 0]
            th[o + 5] = trS * 0.0 - Jc[0, 1]
            th[o + 6] = trS * 1.0 - Jc[1, 1]
            th[o + 7] = trS * 0.0 - Jc[0, 2]
            th[o + 8] = trS * 0.0 - Jc[1, 2]
            th[o + 9] = trS * 1.0 - Jc[2, 2]
    k = 10 * n
    for c in range(3):
        for i in range(n):
            v = th[k + c * n + i]
            if v < 0.0:  # noqa: PLR1730  (np.clip's max-then-min, NaN kept)
                v = 0.0
            if v > K[omax + 3 * i + c]:  # noqa: PLR1730  (np.clip's max-then-min, NaN kept)
                v = K[omax + 3 * i + c]
            th[k + c * n + i] = v


@njit
def adaptive_update(tau, Yi, Minv, J6, G, thc, qr, qa, qo, J, lam, m, adapting, contact, mu, P, th, thn, C, O):
    """The adaptive update after the inner law (:meth:`AdaptiveHybridObserverController._update_compiled`).

    Inputs: the inner law's τ, Pinocchio's regressor ``Yi`` (n × 10n), H⁻¹(q) ``Minv``, the frame Jacobian
    ``J6`` (rows 0–2: J_x), the surface's gradient ``G`` (3) at x, tanh(q̇_c/v_c) ``thc``, q̇_r, q̈̂_r, q̇_o,
    J_φ (n, m = 1), λ_d ``lam``; ``m`` (0 or 1), ``adapting``, ``contact`` (the μ̂ column is used), μ̂; the
    constants ``P`` (:func:`adaptive_params`), θ̂. Writes τ + the correction into O, θ̂_{k+1} into ``thn``
    (when θ̂ adapts) and the inertias and armature of θ̂_{k+1} into the packed chain C; returns μ̂_{k+1}."""
    n = qr.shape[0]
    T, delta, gc, cmax, ve2 = P[0], P[1], P[2], P[3], P[4]
    fc = int(P[5])
    tangential = P[6] != 0.0
    learns = P[7] != 0.0
    nrig = int(P[8])
    o0, og, oj, od, olo, ohi, omax = _ad_lay(n)
    k10 = 10 * n
    N = 13 * n
    ov, oc = k10 + n, k10 + 2 * n  # viscous, Coulomb entries of θ
    fr = np.empty(n)
    for i in range(n):  # friction_torque − D₀q̇_r
        fr[i] = (th[ov + i] * qr[i] + th[oc + i] * thc[i]) - P[od + i] * qr[i]
    need_Y = adapting or m > 0
    Y = np.zeros(n * N)
    if need_Y:  # [Y_inertial, diag(q̈̂_r), diag(q̇_r), diag(tanh(q̇_c/v_c))]
        for i in range(n):
            for j in range(k10):
                Y[i * N + j] = Yi[i, j]
            Y[i * N + k10 + i] = qa[i]
            Y[i * N + k10 + n + i] = qr[i]
            Y[i * N + k10 + 2 * n + i] = thc[i]
    use_ff = m > 0 and fc != 3
    HJ = np.empty(n)
    A = 1.0
    tmp = np.empty(n)
    if use_ff:
        _ad_gemv_rows(Minv.ravel(), 0, n, n, J, 0, n, HJ, 0)  # H⁻¹J_φᵀ
        A = _ad_dot(J, 0, HJ, 0, n)
        if fc == 0 or fc == 2:
            kk = nrig if fc == 2 else N
            d = np.empty(kk)
            for j in range(kk):
                d[j] = th[j] - P[o0 + j]
            dtau = np.empty(n)
            _ad_gemv_rows(Y, 0, N, n, d, 0, kk, dtau, 0)
            _ad_force_free(Minv, J, n, A, HJ, dtau, tmp)
            for i in range(n):
                fr[i] = fr[i] - (dtau[i] - tmp[i])
        else:
            _ad_force_free(Minv, J, n, A, HJ, fr, tmp)
            for i in range(n):
                fr[i] = tmp[i]
    ymu = np.zeros(n)
    if contact:  # λ_d J_xᵀ t̂ (ParameterModel.contact_column)
        Jx = J6.ravel()
        v = np.empty(3)
        _ad_gemv_rows(Jx, 0, n, 3, qr, 0, n, v, 0)
        s = _ad_dot(G, 0, v, 0, 3) / _ad_dot(G, 0, G, 0, 3)
        vt = np.empty(3)
        for a in range(3):
            vt[a] = v[a] - G[a] * s
        nrm = math.sqrt(_ad_dot(vt, 0, vt, 0, 3) + ve2)
        for a in range(3):
            vt[a] = vt[a] / nrm
        for i in range(n):
            acc = 0.0
            for a in range(3):
                acc += Jx[a * n + i] * vt[a]
            ymu[i] = lam * acc
        cmu = np.empty(n)
        for i in range(n):
            cmu[i] = mu * ymu[i]
        if use_ff and mu != 0.0:
            _ad_force_free(Minv, J, n, A, HJ, cmu, tmp)
            for i in range(n):
                cmu[i] = tmp[i]
        for i in range(n):
            fr[i] = fr[i] + cmu[i]
    nonzero = False
    for i in range(n):
        if fr[i] != 0.0:
            nonzero = True
    for i in range(n):
        O[i] = tau[i] + fr[i] if nonzero else tau[i]
    if not adapting:
        return mu
    sh = np.empty(n)
    for i in range(n):
        sh[i] = qo[i] - qr[i]
    if m > 0 and tangential:  # Q ŝ
        s = _ad_dot(J, 0, sh, 0, n) / _ad_dot(J, 0, J, 0, n)
        for i in range(n):
            sh[i] = sh[i] - J[i] * s
    if delta > 0.0:  # D_δ
        ns = math.sqrt(_ad_dot(sh, 0, sh, 0, n))
        f = (ns - delta) / ns if ns > delta else 0.0
        for i in range(n):
            sh[i] = sh[i] * f if ns > delta else 0.0
    if contact and gc > 0.0:
        mu = mu - T * gc * _ad_dot(ymu, 0, sh, 0, n)
        if mu < 0.0:  # noqa: PLR1730  (np.clip's max-then-min, NaN kept)
            mu = 0.0
        if mu > cmax:  # noqa: PLR1730  (np.clip's max-then-min, NaN kept)
            mu = cmax
    if not learns:
        return mu
    grad = np.empty(N)  # Yᵀŝ
    for j in range(N):
        acc = 0.0
        for i in range(n):
            acc += Y[i * N + j] * sh[i]
        grad[j] = acc
    for b in range(n):
        for i in range(10):
            e = _ad_einsum2(P, og + 100 * b + 10 * i, grad, 10 * b, 10)
            thn[10 * b + i] = th[10 * b + i] - T * e
    for c in range(3):
        for i in range(n):
            j = k10 + c * n + i
            thn[j] = th[j] - T * (P[oj + c] * grad[j])
    _ad_project(thn, n, P, olo, ohi, omax)
    _, _, _, cm, ccom, cIc, carm, _, _, _ = _clay(n)
    for b in range(n):
        _ad_inertia(thn, 10 * b, C, cm, ccom, cIc, b)
    for i in range(n):
        C[carm + i] = thn[k10 + i]
    return mu
# ============================================================================= end of the adaptive controller's update
